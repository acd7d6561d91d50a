"""Helpers shared by the ``zonempc`` sub-commands: the one-line error exit, run directories, progress."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from building.scenario import Scenario
from plant_sim.rundir import RunDirError, claim_dir, new_dir

__all__ = ["RUNS", "Progress", "claim_out", "fail"]

RUNS = Path("runs")
"""Where the default run directories go (relative to the working directory)."""


def fail(msg: str, code: int = 1) -> typer.Exit:
    """Print ``error: msg`` on stderr and return the Exit to raise (never a traceback)."""
    typer.echo(f"error: {msg}", err=True)
    return typer.Exit(code=code)


def claim_out(out: Path | None, scn: Scenario, command: str) -> Path:
    """This run's directory, created now: ``out`` if given (refused when it exists with files in it,
    or cannot be created or written), else a new ``runs/<scenario>-<command>-<time>[-n]``
    (plant_sim.rundir). Raises the one-line error exit."""
    try:
        if out is not None:
            return claim_dir(out)
        return new_dir(RUNS, f"{scn.name}-{command}-{time.strftime('%Y%m%d-%H%M%S')}")
    except RunDirError as exc:
        raise fail(str(exc)) from None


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
