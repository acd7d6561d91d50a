"""Drop accounting: every node's rule for a bad or foreign message is drop, count, log once, never crash."""

from __future__ import annotations

import logging
import threading

__all__ = ["DropCounter"]

_log = logging.getLogger(__name__)


class DropCounter:
    """Thread-safe count of dropped messages by reason; logs the first drop of each reason once.

    The rule for every node: a bad or foreign message is dropped, counted and logged once, never
    a crash. Callback threads and the main loop may call it concurrently.

    Parameters
    ----------
    logger : logging.Logger, optional
        Where the first drop of each reason is logged (WARNING). Defaults to this module's logger.

    Examples
    --------
    >>> drops = DropCounter()
    >>> drops.drop("bad plan", "Plan.k: must be >= 0, got -1")   # logs once, counts every time
    1
    >>> drops.counts()
    {'bad plan': 1}
    """

    def __init__(self, logger: logging.Logger | None = None) -> None:
        self._logger = logger or _log
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._logged: set[str] = set()

    def drop(self, reason: str, detail: str = "") -> int:
        """Count one dropped message for ``reason``; return the new count for that reason."""
        with self._lock:
            n = self._counts.get(reason, 0) + 1
            self._counts[reason] = n
        self.log_once(reason, f"dropped message ({reason}){': ' + detail if detail else ''}")
        return n

    def log_once(self, reason: str, msg: str) -> bool:
        """Log ``msg`` at WARNING the first time ``reason`` is seen; return whether it logged."""
        with self._lock:
            if reason in self._logged:
                return False
            self._logged.add(reason)
        self._logger.warning("%s (further '%s' drops are only counted)", msg, reason)
        return True

    def count(self, reason: str) -> int:
        """Number of drops recorded for ``reason``."""
        with self._lock:
            return self._counts.get(reason, 0)

    def counts(self) -> dict[str, int]:
        """Snapshot of all counts, by reason."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        """Total number of dropped messages."""
        with self._lock:
            return sum(self._counts.values())

    def __repr__(self) -> str:
        return f"DropCounter({self.counts()!r})"
