"""Run directories: a run writes only into a directory of its own, never into an old run's.

``claim_dir`` takes an explicit ``--out``: a directory that does not exist is created (parents too),
an existing *empty* directory is taken, anything else (a directory with files in it, a file) is
refused with ``RunDirError`` naming it, and so is a directory that cannot be created or written.
``new_dir`` makes a default one: ``base/name``, or ``base/name-2``, ``-3``, … when that exists, each
created with ``mkdir(exist_ok=False)`` so that two runs started in the same second (even at the same
instant) get two directories.

Used by ``zonempc run``, ``simulate`` and ``compare`` (orchestrator.cli_common) and the plant's own
``--out`` (plant_sim.node). Raises ``RunDirError`` (a ``ValueError``: one line, no traceback).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["RunDirError", "claim_dir", "new_dir"]


class RunDirError(ValueError):
    """A run directory cannot be used (exists with files in it, cannot be created or written)."""


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def claim_dir(path: Path, what: str = "--out") -> Path:
    """Make ``path`` this run's directory (see the module docstring); return it."""
    try:
        path.mkdir(parents=True)
    except FileExistsError:
        if not path.is_dir():
            raise RunDirError(f"{what} {path} exists and is not a directory") from None
        try:
            with os.scandir(path) as it:
                first = next(it, None)
        except OSError as exc:
            raise RunDirError(f"{what} {path}: cannot read the directory: {_why(exc)}") from None
        if first is not None:
            raise RunDirError(
                f"{what} {path} exists and is not empty: a run never writes into an existing run "
                "directory (give a new or an empty one)"
            ) from None
    except OSError as exc:
        raise RunDirError(f"{what} {path}: cannot create the directory: {_why(exc)}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise RunDirError(f"{what} {path}: the directory is not writable")
    return path


def new_dir(base: Path, name: str) -> Path:
    """Create and return ``base/name``, or ``base/name-<n>`` (n = 2, 3, …) for the first that is free."""
    try:
        base.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"{base}: cannot create the directory: {_why(exc)}") from None
    for n in range(1, 10_000):
        path = base / (name if n == 1 else f"{name}-{n}")
        try:
            path.mkdir()
        except FileExistsError:
            continue
        except OSError as exc:
            raise RunDirError(f"{path}: cannot create the directory: {_why(exc)}") from None
        return path
    raise RunDirError(f"{base}: no free name for {name!r} after 9,999 tries")
