"""The plant's errors, apart so that an engine and the engine interface need not import each other."""

from __future__ import annotations

__all__ = ["EngineError"]


class EngineError(RuntimeError):
    """The engine cannot run or stopped (EnergyPlus missing, failed, hung): one line, then details."""
