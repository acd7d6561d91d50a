"""Small process helpers shared by the node entry points (plant and zone): logging, signals, memory."""

from __future__ import annotations

import logging
import resource
import signal
import sys
from pathlib import Path

__all__ = ["cpu_s", "peak_rss_mb", "setup_logging", "signals_to_interrupt", "usage"]


def setup_logging(name: str, level: str = "INFO") -> None:
    """Log to stderr with the node's name and pid in every line."""
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {name}[%(process)d] %(levelname)s %(message)s",
        stream=sys.stderr,
    )


def peak_rss_mb() -> float | None:
    """This process's peak resident set size (VmHWM) [MB], or None off Linux."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def cpu_s() -> float:
    """CPU time used so far by this process, all threads (Zenoh's included), user + system [s]."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def usage() -> tuple[float, int]:
    """``(cpu_s(), context switches so far)`` of this process (voluntary + involuntary, all threads)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime, ru.ru_nvcsw + ru.ru_nivcsw


def signals_to_interrupt() -> None:
    """SIGTERM (docker stop) and SIGINT both raise KeyboardInterrupt in the main thread, once: the
    first one ignores both from then on, so that a second signal cannot cut the node's clean-up short
    (its results, its statistics) wherever the first one caught it — the nodes' ``finally`` blocks
    ignore them too, but only from their first line on. Seen in CI after a SIGKILLed orchestrator
    (the parent-death SIGTERM): a zone interrupted a second time, in ``threading._shutdown``; most
    likely also the one plant that exited without writing plant.json."""

    def handler(signum: int, frame: object) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)
    # a process started in the background by a non-interactive shell inherits SIGINT ignored
    signal.signal(signal.SIGINT, handler)
