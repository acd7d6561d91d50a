"""Helpers shared by the integration tests (imported by name: tests/ has no packages)."""

from __future__ import annotations

import queue
import subprocess
import sys
from pathlib import Path

import numpy as np
import zenoh

from building.transport.bus import QueueItem, subscribe_queue
from building.wire import keys
from building.wire.messages import State


def print_logs(paths: list[Path]) -> None:
    for path in paths:
        text = path.read_text(errors="replace") if path.is_file() else "(missing)"
        sys.stderr.write(f"\n===== {path} =====\n{text[-4000:]}\n")


def wait_for_state(session: zenoh.Session, building: str, k_min: int, timeout_s: float) -> int:
    """Block until a State with k >= k_min is seen on the bus; return its k (TimeoutError otherwise)."""
    q: queue.Queue[QueueItem] = queue.Queue()
    sub = subscribe_queue(session, keys.plant_state(building), q, "state")
    try:
        import time

        t_end = time.monotonic() + timeout_s
        while True:
            rem = t_end - time.monotonic()
            if rem <= 0:
                raise TimeoutError(f"no State with k >= {k_min} within {timeout_s} s")
            try:
                _, _, payload = q.get(timeout=rem)
            except queue.Empty:
                continue
            k = State.from_bytes(payload).k
            if k >= k_min:
                return k
    finally:
        sub.undeclare()


def run_cli(module: str, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    """``python -m <module> <args>`` to completion, its output captured (a CLI expected to exit)."""
    return subprocess.run(
        [sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=timeout_s, check=False
    )


def children_of(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of every process whose parent is ``pid``."""
    out = subprocess.run(["ps", "-eo", "pid,ppid,args"], capture_output=True, text=True, check=True).stdout
    rows = []
    for line in out.splitlines()[1:]:
        a, b, *cmd = line.split(None, 2)
        if int(b) == pid:
            rows.append((int(a), cmd[0] if cmd else ""))
    return rows


def alive(pid: int) -> bool:
    """Is ``pid`` a running (not zombie) process?"""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


# In real-time mode a step's commands must arrive within its period (100 ms in the fault tests): a
# whole-machine stall on a loaded 2-core machine makes a healthy zone miss one now and then (CI saw
# central held once, at step 7 of 173, with the load at 10). A healthy zone is held in at most this
# share of the steps, never for more than two steps in a row; a dead zone is held every step.
SPORADIC_HELD = 0.05


def assert_healthy(failsafe: np.ndarray, what: str) -> None:
    """``failsafe`` ``(n_steps,)`` of a zone that ran throughout: held only sporadically."""
    fs = np.asarray(failsafe, dtype=bool)
    n_held = int(fs.sum())
    assert n_held <= max(2, SPORADIC_HELD * fs.size), f"{what}: held in {n_held} of {fs.size} steps"
    run = longest = 0
    for held in fs:
        run = run + 1 if held else 0
        longest = max(longest, run)
    assert longest <= 2, f"{what}: held {longest} steps in a row"
