"""Helpers shared by the ``zonempc`` sub-commands: the one-line error exit, run directories, progress."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from building.scenario import Scenario

__all__ = ["Progress", "default_out", "fail"]


def fail(msg: str, code: int = 1) -> typer.Exit:
    """Print ``error: msg`` on stderr and return the Exit to raise (never a traceback)."""
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(code=code)


def default_out(scn: Scenario, command: str) -> Path:
    return Path("runs") / f"{scn.name}-{command}-{time.strftime('%Y%m%d-%H%M%S')}"


class Progress:
    """A progress line on stderr (a bar when interactive, a few lines otherwise)."""

    def __init__(self, total: int, label: str) -> None:
        self.total = max(total, 1)
        self.label = label
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.last_pct = -1

    def __call__(self, done: int) -> None:
        if self.last_pct >= 100:  # the final line is printed once
            return
        pct = int(100 * done / self.total)
        if not self.tty and pct // 25 == self.last_pct // 25 and done < self.total:
            return
        if pct == self.last_pct and done < self.total:
            return
        self.last_pct = pct
        el = time.perf_counter() - self.t0
        rate = done / el if el > 0 else 0.0
        bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
        end = "\n" if (done >= self.total or not self.tty) else "\r"
        sys.stderr.write(
            f"{self.label} [{bar}] {pct:3d}% {done}/{self.total} steps, {rate:,.0f} steps/s{end}"
        )
        sys.stderr.flush()
