"""Zone hosts over real Zenoh: ``zonempc run --zones-per-process 3`` (secure by default: one
certificate per host, whose access-control rules let it speak for its own zones only) equals
``simulate``; a zone host killed mid-run leaves its zones to the plant's failsafe while the other
host's zones run on, and a restarted host resyncs its zones."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh
from integration_helpers import assert_healthy, wait_for_state

from building.scenario import builtin_text, load_scenario, parse_scenario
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
    simulate. The plant once crashed here (SIGSEGV in OpenBLAS on Zenoh's thread, its 2 MiB stack
    overflowed): Zenoh's threads now get the nodes' stack (bus.use_node_stack)."""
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


@pytest.mark.slow
@pytest.mark.timeout(1200)
@pytest.mark.skipif(
    os.environ.get("ZONEMPC_CAMPUS_1000") != "1", reason="minutes on two cores: set ZONEMPC_CAMPUS_1000=1"
)
def test_campus_1000_in_four_secure_zone_hosts_equals_simulate(tmp_path: Path) -> None:
    """1,000 generated offices in 4 secure zone hosts of 250, three steps (the scenario's duration cut):
    every step commanded, no plan stale, equal to simulate to 1e-9. A long deadline: a loaded
    machine must measure the lockstep, not the failsafe (the steps close as soon as all are in)."""
    text = re.sub(r"(?m)^duration_s\s*=.*$", "duration_s = 1800.0", builtin_text("campus-1000"), count=1)
    scn_file = tmp_path / "campus-1000-3.toml"
    scn_file.write_text(text)
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--zones-per-process", "250"]
    argv += ["--deadline-s", "120", "--out", str(out), "--no-report"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=900, check=False)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    ref = simulate(parse_scenario(text, str(scn_file))).recorder
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    assert num["t_room_c"].shape == (3, 1000)
    assert not num["failsafe"].any()
    for f in ("t_room_c", "t_supply_c", "v"):
        np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    stale = sum(json.loads(f.read_text())["stale_plans"] for f in (out / "logs").glob("zone-*.json"))
    assert stale == 0
