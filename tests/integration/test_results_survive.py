"""Results survive a SIGKILL of any process of `zonempc run` (issue 13, items 4 and 5).

Each test starts `zonempc run` (lockstep, nodes connected to a router in the test process) on the
default building stretched to 60 days, kills one process mid-run with SIGKILL and checks:

* the steps on disk (``timeseries.csv``, appended by the plant as it goes) are the prefix of
  `zonempc simulate` of the same scenario (1e-9 on t_room_c and t_supply_c; up to the first failsafe
  step where a zone was killed), and no more than the last second of steps was lost;
* no process of the run is left behind (checked by pid);
* `zonempc report` makes the KPIs and the report of the partial run.

The plant killed: the orchestrator fails the run (exit 1) and stops the zones; the file holds the
rows flushed before the kill (no plant.json). A zone killed: the run fails, the plant is stopped
cleanly and writes every step (the zone's in failsafe after the kill). The orchestrator killed: the
plant and the zones get their parent-death signal (SIGTERM) and exit; the plant writes every step.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from integration_helpers import alive, children_of, print_logs, run_cli

from building.scenario import DEFAULT_SCENARIO, builtin_text, parse_scenario
from building.transport.bus import QueueItem, subscribe_queue
from building.wire import keys
from building.wire.messages import MessageError, State
from orchestrator.launch import stop_group
from orchestrator.simulate import simulate
from plant_sim.timeseries import FLUSH_EVERY_S, Recorder, read_csv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

DAYS = 60  # 10,368 steps: about 10 s of lockstep here, killed after about 1.5 s
K_MIN = 200  # kill at a State k >= K_MIN ...
AFTER_S = 1.5  # ... seen at least this long after State(0) (> 2.5 FLUSH_EVERY_S: see below)


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Recorder]:
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {DAYS * 86400.0:.1f}", builtin_text(DEFAULT_SCENARIO)
    )
    path = tmp_path_factory.mktemp("scn") / "long.toml"
    path.write_text(text)
    return path, simulate(parse_scenario(text, str(path))).recorder


class States:
    """Every State of building ``b`` seen by the test's router, with the time it arrived."""

    def __init__(self, router: zenoh.Session, b: str) -> None:
        self.q: queue.Queue[QueueItem] = queue.Queue()
        self.sub = subscribe_queue(router, keys.plant_state(b), self.q, "state")
        self.seen: list[tuple[float, int]] = []

    def wait(self, k_min: int, after_s: float, timeout_s: float = 60.0) -> int:
        """Block until a State k >= k_min, at least ``after_s`` after the first; return its k."""
        t_end = time.monotonic() + timeout_s
        while True:
            try:
                _, _, payload = self.q.get(timeout=max(0.01, t_end - time.monotonic()))
            except queue.Empty:
                msg = f"no State k >= {k_min} within {timeout_s} s (seen: {self.seen[-1:]})"
                raise TimeoutError(msg) from None
            with contextlib.suppress(MessageError):
                self.seen.append((time.monotonic(), State.from_bytes(payload).k))
            if self.seen and self.seen[-1][1] >= k_min and self.seen[-1][0] - self.seen[0][0] >= after_s:
                return self.seen[-1][1]

    def k_at(self, t: float) -> int:
        """The newest step seen by time ``t`` (the plant had recorded every step before it by then)."""
        return max((k for ts, k in self.seen if ts <= t), default=0)


def _start_run(scn: Path, out: Path, endpoint: str, b: str, log: Path) -> subprocess.Popen[bytes]:
    argv = [sys.executable, "-m", "orchestrator", "run", str(scn), "--out", str(out), "--connect", endpoint]
    argv += ["--insecure"]
    argv += ["--building", b, "--no-report"]
    with log.open("wb") as fh:
        return subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _nodes(orchestrator: int) -> dict[str, int]:
    """pid of the plant and of each zone, by name ("plant", "west", ...)."""
    kids = children_of(orchestrator)
    nodes = {}
    for pid, cmd in kids:
        argv = cmd.split()
        if "plant_sim" in argv:
            nodes["plant"] = pid
        elif "zone_controller" in argv:
            nodes[argv[argv.index("zone_controller") + 1]] = pid
    assert len(nodes) == 7, kids
    return nodes


GONE_S = 30.0  # how long the nodes may take to end after their orchestrator or plant is gone


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    t_end = time.monotonic() + timeout_s
    while (left := [p for p in pids if alive(p)]) and time.monotonic() < t_end:
        time.sleep(0.05)  # polling for exits (there is no event for another process's death)
    return left


def _kill_groups(pids: list[int]) -> None:
    for pid in pids:  # every node leads its own process group
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, signal.SIGKILL)


def _check_prefix(out: Path, ref: Recorder, killed: tuple[str, ...] = ()) -> tuple[int, int]:
    """The rows on disk equal simulate's up to the first failsafe step, where only the ``killed``
    zones may be failsafe (after it, any: the orchestrator stops the zones and the plant at once);
    returns (rows, first failsafe row or rows)."""
    zones, t_s, _, num, _ = read_csv(out / "timeseries.csv")
    n = t_s.shape[0]
    assert zones == ref.zones
    np.testing.assert_array_equal(t_s, ref.t_s[:n])
    fs = num["failsafe"]
    bad = np.flatnonzero(fs.any(axis=1))
    k_fs = int(bad[0]) if bad.size else n
    if bad.size:
        first = {z for z, f in zip(zones, fs[k_fs], strict=True) if f}
        assert first <= set(killed), f"step {k_fs}: failsafe in {first}, not killed"
    for f in ("t_room_c", "t_supply_c"):
        np.testing.assert_allclose(num[f][:k_fs], ref.num[f][:k_fs], rtol=0, atol=1e-9, err_msg=f)
    return n, k_fs


def _report(out: Path, steps: int) -> dict[str, object]:
    """`zonempc report` on the partial run: KPIs and report.html; returns the run.json it leaves."""
    assert not (out / "kpis.json").exists()
    r = run_cli("orchestrator", "report", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    kpis = json.loads((out / "kpis.json").read_text())
    assert kpis["total"]["heating_kwh"] > 0.0
    assert (out / "report.html").is_file()
    meta: dict[str, object] = json.loads((out / "run.json").read_text())
    assert meta["command"] == "run"
    assert meta["controller"] == "gpc"
    assert meta["finished"] is False
    assert meta["steps_done"] == steps
    return meta


def test_sigkill_of_the_plant_keeps_the_steps_flushed(
    scenario: tuple[Path, Recorder], router: zenoh.Session, endpoint: str, tmp_path: Path
) -> None:
    scn, ref = scenario
    b, out, log = "killplant", tmp_path / "out", tmp_path / "orchestrator.log"
    states = States(router, b)
    p = _start_run(scn, out, endpoint, b, log)
    pids: list[int] = []
    try:
        states.wait(K_MIN, AFTER_S)
        nodes = _nodes(p.pid)
        pids = list(nodes.values())
        os.kill(nodes["plant"], signal.SIGKILL)
        t_kill = time.monotonic()
        rc = p.wait(timeout=30)
        text = log.read_text()
        assert rc == 1, text
        assert "plant" in text
        assert "Traceback" not in text
        assert _wait_gone(pids, GONE_S) == [], "left behind"
        assert not (out / "plant.json").exists()  # the plant never got to its end
        n, k_fs = _check_prefix(out, ref)
        assert k_fs == n  # no failsafe: the plant died, not a zone
        # at most the last flush period lost (0.5 s; 2.5 of them for a loaded machine's stalls, which
        # stays below AFTER_S, so that steps before it were seen)
        assert n >= states.k_at(t_kill - 2.5 * FLUSH_EVERY_S) > 0
        assert n <= ref.n_steps // 2  # really mid-run
        assert f"the {n} steps done are in" in text
        _report(out, n)
    except BaseException:
        print_logs([log, *sorted((out / "logs").glob("*.log"))])
        raise
    finally:
        stop_group(p, grace_s=2.0)
        _kill_groups(pids)


def test_sigkill_of_a_zone_keeps_every_step(
    scenario: tuple[Path, Recorder], router: zenoh.Session, endpoint: str, tmp_path: Path
) -> None:
    scn, ref = scenario
    b, out, log = "killzone", tmp_path / "out", tmp_path / "orchestrator.log"
    states = States(router, b)
    p = _start_run(scn, out, endpoint, b, log)
    pids: list[int] = []
    try:
        states.wait(K_MIN, AFTER_S)
        nodes = _nodes(p.pid)
        pids = list(nodes.values())
        os.kill(nodes["west"], signal.SIGKILL)
        t_kill = time.monotonic()
        rc = p.wait(timeout=30)
        text = log.read_text()
        assert rc == 1, text
        assert "zone west" in text
        assert _wait_gone(pids, GONE_S) == [], "left behind"
        plant = json.loads((out / "plant.json").read_text())  # stopped cleanly: its end was written
        assert plant["interrupted"] is True
        n, k_fs = _check_prefix(out, ref, killed=("west",))
        assert n == plant["steps_done"]  # every step recorded is on disk
        assert k_fs < n  # west was failsafe after the kill ...
        assert k_fs >= states.k_at(t_kill) - 1  # ... not before
        assert plant["failsafe_steps"]["west"] == n - k_fs  # and from then on
        _report(out, n)
    except BaseException:
        print_logs([log, *sorted((out / "logs").glob("*.log"))])
        raise
    finally:
        stop_group(p, grace_s=2.0)
        _kill_groups(pids)


def test_sigkill_of_the_orchestrator_ends_every_node(
    scenario: tuple[Path, Recorder], router: zenoh.Session, endpoint: str, tmp_path: Path
) -> None:
    scn, ref = scenario
    b, out, log = "killorch", tmp_path / "out", tmp_path / "orchestrator.log"
    states = States(router, b)
    p = _start_run(scn, out, endpoint, b, log)
    pids: list[int] = []
    try:
        states.wait(K_MIN, AFTER_S)
        nodes = _nodes(p.pid)
        pids = list(nodes.values())
        p.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        assert p.wait(timeout=10) == -signal.SIGKILL
        # every node ends on its own (seconds when quiet; the bound leaves room for a loaded machine)
        assert _wait_gone(pids, GONE_S) == [], "left behind"
        plant = json.loads((out / "plant.json").read_text())  # SIGTERM: a clean stop
        assert plant["interrupted"] is True
        for z in ref.zones:
            assert "Traceback" not in (out / "logs" / f"zone-{z}.log").read_text(), z
        # the zones may stop before the plant: its last steps may be failsafe in any zone
        n, k_fs = _check_prefix(out, ref, killed=ref.zones)
        assert n == plant["steps_done"]
        assert k_fs >= states.k_at(t_kill) - 1
        assert n <= ref.n_steps // 2
        _report(out, n)
    except BaseException:
        print_logs([log, *sorted((out / "logs").glob("*.log"))])
        raise
    finally:
        stop_group(p, grace_s=2.0)
        _kill_groups(pids)
