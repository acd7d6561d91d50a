"""Fixtures for the integration tests that spawn real node processes on loopback.

Children run ``python -m <module>`` in their own process group with output to files in
``tmp_path`` (never a PIPE); every group is stopped at teardown (SIGINT, then SIGKILL), and the
logs of a failed test are printed. Tests wait on liveliness tokens, never on sleeps.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from integration_helpers import print_logs

from building.transport.bus import free_tcp_port, make_config, open_session
from orchestrator.launch import Child, spawn, stop_group

B = "itest"
ZONES = ("central", "west", "east", "north", "above", "below")


# Real processes on a shared 2-core machine: a test that fails is run once more before it counts as
# failed, and pytest's summary lists every rerun ("RERUN", "R" in the progress line), so a flake is
# seen, never hidden. Every flake found so far was a test's or the code's bug, fixed where it was
# (a forged State, a signal taken twice, a benchmark's sample after the run); the rerun is for a
# machine stall past a real-time period, which no test can rule out. ZONEMPC_RERUNS=0 turns it off
# (to hunt flakes). A rerun does not repeat a module-scoped run that returned (test_run.py,
# test_results_survive.py, test_identify_run.py share one): it re-checks the same results, so for
# those files the rerun only helps when the fixture itself raised.
INTEGRATION_RERUNS = int(os.environ.get("ZONEMPC_RERUNS", "1"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if INTEGRATION_RERUNS <= 0:
            return
        if item.get_closest_marker("integration") is not None and item.get_closest_marker("flaky") is None:
            item.add_marker(pytest.mark.flaky(reruns=INTEGRATION_RERUNS, reruns_delay=1))


@pytest.hookimpl(wrapper=True, tryfirst=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    rep = yield
    if rep.when == "call":
        item.stash.setdefault(_FAILED, False)
        item.stash[_FAILED] = item.stash[_FAILED] or rep.failed
    return rep


_FAILED = pytest.StashKey[bool]()


@pytest.fixture
def endpoint() -> str:
    """A free loopback endpoint, one per test."""
    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def router(endpoint: str) -> Iterator[zenoh.Session]:
    """A router session in the test process, listening on ``endpoint`` (multicast off)."""
    with open_session(make_config(mode="router", listen=[endpoint])) as session:
        yield session


@pytest.fixture
def spawn_node(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[object]:
    """``spawn_node(name, module, *args) -> Child``; stops every group at teardown, prints logs on failure."""
    children: list[Child] = []

    def _spawn(name: str, module: str, *args: str) -> Child:
        log = tmp_path / "logs" / f"{name.replace(' ', '-')}-{len(children)}.log"
        c = spawn(name, module, list(args), log)
        children.append(c)
        return c

    yield _spawn
    for c in children:
        stop_group(c.proc, first=signal.SIGINT, grace_s=5.0)
    if request.node.stash.get(_FAILED, False):
        print_logs([c.log_path for c in children])
