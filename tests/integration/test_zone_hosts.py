"""Zone hosts over real Zenoh: ``zonempc run --zones-per-process 3`` (secure by default: one
certificate per host, whose access-control rules let it speak for its own zones only) equals
``simulate``; a zone host killed mid-run leaves its zones to the plant's failsafe while the other
host's zones run on, and a restarted host resyncs its zones."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh
from integration_helpers import assert_healthy, wait_for_state

from building.scenario import load_scenario
from building.transport.bus import wait_for_liveliness
from building.wire import keys
from orchestrator.launch import stop_group
from orchestrator.simulate import simulate
from plant_sim.timeseries import read_csv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(150)]

LIGHT = "paper-six-offices"


def test_run_with_zone_hosts_equals_simulate(tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "orchestrator", "run", LIGHT, "--zones-per-process", "4", "--out", str(out)]
    r = subprocess.run([*argv, "--no-report"], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stdout + r.stderr
    logs = sorted(p.name for p in (out / "logs").glob("*.log"))
    assert logs == ["plant.log", "zones-h1.log", "zones-h2.log"]  # 4 + 2 zones: two processes
    h1 = (out / "logs" / "zones-h1.log").read_text()
    assert re.search(r"ready: 4 zones \(central west east north\)", h1)
    ref = simulate(load_scenario(LIGHT)).recorder
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    assert not num["failsafe"].any()
    for f in ("t_room_c", "t_supply_c", "v"):
        np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    for z in ref.zones:  # each zone's own statistics, written by its host
        assert (out / "logs" / f"zone-{z}.json").is_file(), z


def test_a_killed_host_leaves_its_zones_to_failsafe_and_a_restarted_one_resyncs(
    spawn_node, router: zenoh.Session, endpoint: str, tmp_path: Path
) -> None:
    b = "hostkill"
    out = tmp_path / "out"
    common = ["--connect", endpoint, "--building", b, "--insecure"]
    plant = spawn_node(
        "plant", "plant_sim", LIGHT, "--connect", endpoint, "--building", b, "--out", str(out),
        "--realtime", "--speed", "5000",
    )  # fmt: skip  # 100 ms per step, 173 steps
    host_args = {i: ["--part", f"{i}/2", *common, "--deadline-s", "0.02"] for i in (1, 2)}
    hosts = {i: spawn_node(f"zones {i}", "zone_controller.zones", *host_args[i]) for i in (1, 2)}
    wait_for_liveliness(router, keys.all_alive(b), 7, timeout_s=30)
    k_kill = wait_for_state(router, b, 20, timeout_s=30)
    stop_group(hosts[2].proc, first=signal.SIGKILL, grace_s=1.0)  # north, above, below
    k_back = wait_for_state(router, b, k_kill + 10, timeout_s=10)
    again = spawn_node("zones 2 restarted", "zone_controller.zones", *host_args[2])
    assert plant.proc.wait(timeout=60) == 0
    assert again.proc.poll() is None, "the restarted host died"
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    scn = load_scenario(LIGHT)
    fs = num["failsafe"]
    for z in ("central", "west", "east"):  # host 1 ran throughout
        assert_healthy(fs[:, scn.zone_index(z)], z)
    for z in ("north", "above", "below"):  # host 2: held after the kill, commanded again later
        col = fs[:, scn.zone_index(z)]
        assert_healthy(col[:k_kill], f"{z} before the kill")
        assert col[k_kill + 2 : k_back].all(), z
        assert_healthy(col[-20:], f"{z} at the end")
    log = again.log_path.read_text()
    assert "resync" in log


def test_campus_100_in_four_secure_zone_hosts_equals_simulate(tmp_path: Path) -> None:
    """100 generated offices in 4 zone hosts, secure (the default): every step commanded, equal to
    simulate. Secure, on Zenoh's single-worker runtime, the plant once crashed here (SIGSEGV in
    OpenBLAS on the worker thread, most likely its stack): nodes with access control this large keep
    Zenoh's pools (bus.use_node_runtime)."""
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "orchestrator", "run", "campus-100", "--zones-per-process", "25"]
    r = subprocess.run(
        [*argv, "--out", str(out), "--no-report"], capture_output=True, text=True, timeout=140, check=False
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    ref = simulate(load_scenario("campus-100")).recorder
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    assert num["t_room_c"].shape == (144, 100)
    assert not num["failsafe"].any()
    for f in ("t_room_c", "t_supply_c"):
        np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
