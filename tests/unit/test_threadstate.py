"""The thread-state keeper's guard and opt-out (building.transport.threadstate)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from building.transport import threadstate


def _enabled_in_child(**env: str) -> bool:
    code = "from building.transport import threadstate; print(threadstate.enabled())"
    out = subprocess.run(
        [sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True, check=True
    )
    return out.stdout.strip() == "True"


def test_on_by_default_where_checked_and_off_with_the_opt_out() -> None:
    # this project's CI runs CPython 3.11 with zenoh-python 1.x: the checked combination
    assert _enabled_in_child(ZONEMPC_KEEP_THREAD_STATE="1")
    for off in ("0", "false", "no", "OFF"):
        assert not _enabled_in_child(ZONEMPC_KEEP_THREAD_STATE=off), off


@pytest.mark.parametrize(
    ("python", "zenoh_major", "expected"),
    [((3, 11), 1, True), ((3, 13), 1, True), ((3, 10), 1, False), ((3, 14), 1, False), ((3, 12), 2, False)],
)
def test_the_guard_takes_only_checked_versions(
    monkeypatch: pytest.MonkeyPatch, python: tuple[int, int], zenoh_major: int, expected: bool
) -> None:
    monkeypatch.delenv(threadstate.ENV_KEEP_THREAD_STATE, raising=False)
    monkeypatch.setattr(threadstate, "_zenoh_major", lambda: zenoh_major)

    class _Version(tuple):  # type: ignore[type-arg]
        pass

    monkeypatch.setattr(threadstate.sys, "version_info", _Version((*python, 0, "final", 0)))
    assert threadstate._decide() is expected


def test_a_thread_is_kept_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(threadstate, "_ENABLED", False)  # a Python thread: no extra PyGILState_Ensure
    # a fresh book: a new thread may reuse the ident of one kept earlier in this process (CI saw it)
    monkeypatch.setattr(threadstate, "KEPT", set())
    seen: list[bool] = []

    def work() -> None:
        tid = threading.get_ident()
        seen.append(tid in threadstate.KEPT)
        threadstate.keep_thread_state()
        threadstate.keep_thread_state()  # a second call on the same thread does nothing
        seen.append(tid in threadstate.KEPT)

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert seen == [False, True]
