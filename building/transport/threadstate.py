"""Keep the Python thread state of Zenoh's callback threads from one callback to the next.

A Zenoh thread is not a Python thread: for each callback, zenoh-python (PyO3) takes the GIL with
``PyGILState_Ensure``, which creates a new thread state (and maps a fresh 16 KiB frame stack), and
``PyGILState_Release`` destroys it again. On a small machine that was about 8 % of all the lockstep's
CPU (``perf record``: an ``mmap``/``munmap`` pair per sample, with TLB shoot-downs and cold memory;
docs/performance.md). One extra ``PyGILState_Ensure``, never released, keeps the thread state alive,
so every later callback on that thread reuses it.

What it changes: per-thread Python state now lasts from one callback to the next
(``threading.local``, context variables, ``np.seterr``: use ``with np.errstate(...)`` in a callback,
never a bare ``seterr``). Close the session before the interpreter exits (``with open_session(...)``),
as always: a callback arriving during finalisation is unsupported either way.

Guard and opt-out. It is applied only where it was checked: CPython 3.11–3.13 and zenoh-python 1.x
(PyO3 0.25 in 1.10). Elsewhere, or with ``ZONEMPC_KEEP_THREAD_STATE=0`` in the environment, it is a
no-op and every callback pays the thread state again (correct, only slower). ``enabled()`` tells which.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import os
import platform
import sys
import threading
from typing import Final

__all__ = ["ENV_KEEP_THREAD_STATE", "KEPT", "enabled", "keep_thread_state"]

ENV_KEEP_THREAD_STATE: Final = "ZONEMPC_KEEP_THREAD_STATE"
"""Set to ``0`` (or ``false``/``no``/``off``) to leave Zenoh's thread states alone."""

_CHECKED_PYTHON: Final = ((3, 11), (3, 13))  # inclusive range of (major, minor)
_CHECKED_ZENOH_MAJOR: Final = 1

get_ident: Final = threading.get_ident
KEPT: Final[set[int]] = set()
"""Threads already seen by ``keep_thread_state`` (a callback tests ``get_ident() not in KEPT``: one
set lookup per sample on the hot path)."""


def _zenoh_major() -> int | None:
    try:
        return int(importlib.metadata.version("eclipse-zenoh").split(".")[0])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return None


def _decide() -> bool:
    if os.environ.get(ENV_KEEP_THREAD_STATE, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    if platform.python_implementation() != "CPython":
        return False
    lo, hi = _CHECKED_PYTHON
    if not lo <= sys.version_info[:2] <= hi:
        return False
    return _zenoh_major() == _CHECKED_ZENOH_MAJOR


_ENABLED: Final = _decide()


def enabled() -> bool:
    """Whether ``keep_thread_state`` does anything in this process (the guard and the opt-out)."""
    return _ENABLED


def keep_thread_state() -> None:
    """Keep this (Zenoh) thread's Python thread state from one callback to the next (see the module).

    Call it on the thread itself, with the GIL held (in a callback); further calls on the same
    thread do nothing. A no-op where the guard or the opt-out says so (``enabled()``).
    """
    tid = get_ident()
    if tid not in KEPT:
        KEPT.add(tid)
        if _ENABLED:
            ctypes.pythonapi.PyGILState_Ensure()
