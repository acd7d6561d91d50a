"""`zonempc run` of the default scenario, one OS process per node over Zenoh on loopback: it exits 0,
prints the KPI table, writes the run directory, and its lockstep trajectory equals the in-process
`simulate` to 1e-9 in every temperature and supply-air value at every step."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh
from integration_helpers import alive, children_of, print_logs, wait_for_state

from building.scenario import DEFAULT_SCENARIO, load_scenario
from orchestrator.launch import stop_group
from orchestrator.simulate import simulate
from plant_sim.timeseries import INT_FIELDS, NUM_FIELDS, STR_FIELDS, read_csv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    base = tmp_path_factory.mktemp("run")
    out = base / "out"
    log = base / "orchestrator.log"
    with log.open("wb") as fh:
        p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "orchestrator",
                "run",  # no scenario: the default one
                "--out",
                str(out),
                "--wait",
                "40",
            ],
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        rc = p.wait(timeout=80)
    finally:
        stop_group(p, grace_s=2.0)
    text = log.read_text()
    if rc != 0:
        print_logs([log, *sorted((out / "logs").glob("*.log"))])
    return out, rc, text


def test_run_exits_zero_prints_kpis_and_writes_files(run_dir: tuple[Path, int, str]) -> None:
    out, rc, text = run_dir
    assert rc == 0, text
    assert "discomf K·h" in text
    assert "total" in text
    # the default scenario shows what the controller is for: every (occupied) office has non-zero
    # discomfort, IAE and peak deviation in the printed table
    scn = load_scenario(DEFAULT_SCENARIO)
    rows = {
        ln.split()[0]: ln.split()[1:]
        for ln in text.splitlines()
        if ln.split()[:1] in ([z] for z in scn.zone_names)
    }
    assert set(rows) == set(scn.zone_names)
    for z, cols in rows.items():
        assert min(float(cols[0]), float(cols[1]), float(cols[-1])) > 0, (z, cols)  # discomfort, IAE, peak
    for name in ("timeseries.csv", "kpis.json", "run.json", "scenario.toml", "drops.json", "plant.json"):
        assert (out / name).is_file(), name
    meta = json.loads((out / "run.json").read_text())
    assert meta["command"] == "run"
    assert meta["distributed"] is True
    assert meta["controller"] == "gpc"  # every zone of the default scenario runs GPC
    assert meta["steps_done"] == load_scenario(DEFAULT_SCENARIO).n_steps
    drops = json.loads((out / "drops.json").read_text())
    assert drops["plant"] == {}
    assert all(d == {} for d in drops["zones"].values())
    # secure by default: every node counted what its access control refused, and that is nothing
    nodes = ["router", "plant", *(f"zone-{z}" for z in scn.zone_names)]
    assert drops["access_denied"] == {n: {} for n in nodes}
    assert "access control refused" not in text
    assert sum(json.loads((out / "plant.json").read_text())["failsafe_steps"].values()) == 0


def test_leaf_zones_run_at_a_lower_cpu_priority(run_dir: tuple[Path, int, str]) -> None:
    """The hub (central) keeps its priority; the five leaves run at nice +5 (zone_niceness)."""
    out, rc, _ = run_dir
    assert rc == 0
    logs = {
        z: (out / "logs" / f"zone-{z}.log").read_text() for z in load_scenario(DEFAULT_SCENARIO).zone_names
    }
    assert "CPU priority lowered" not in logs.pop("central")
    for z, text in logs.items():
        assert "CPU priority lowered by 5 (nice)" in text, z


def test_distributed_lockstep_equals_simulate(run_dir: tuple[Path, int, str]) -> None:
    out, rc, text = run_dir
    assert rc == 0, text
    ref = simulate(load_scenario(DEFAULT_SCENARIO)).recorder
    zones, _, t_out, num, txt = read_csv(out / "timeseries.csv")
    assert zones == ref.zones
    assert num["t_room_c"].shape == (ref.n_steps, len(zones))
    np.testing.assert_allclose(t_out, ref.t_out_c, rtol=0, atol=1e-9)
    for f in NUM_FIELDS:  # every column the time series has, but the timing
        if f == "compute_s":
            continue
        if f in INT_FIELDS:
            np.testing.assert_array_equal(num[f], ref.num[f], err_msg=f)
        else:
            np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    for f in STR_FIELDS:
        assert txt[f] == ref.text[f], f


def test_sigint_stops_every_process(tmp_path: Path, router: zenoh.Session, endpoint: str) -> None:
    """Ctrl-C (SIGINT to the orchestrator) mid-run: exit 130 and no node process left behind."""
    out = tmp_path / "out"
    log = tmp_path / "orchestrator.log"
    argv = [
        sys.executable,
        "-m",
        "orchestrator",
        "run",
        "--out",
        str(out),
        "--connect",
        endpoint,
        "--insecure",
    ]
    argv += ["--building", "sigint", "--realtime", "--speed", "500"]  # 1 s per step
    with log.open("wb") as fh:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for_state(router, "sigint", 1, timeout_s=40)  # under way
        pids = [pid for pid, _ in children_of(p.pid)]
        assert len(pids) == 7, pids  # the plant and six zones
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=20) == 130, log.read_text()
        left = [pid for pid in pids if alive(pid)]
        assert left == [], f"left behind: {left}"
        assert "interrupted" in log.read_text()
        # the steps done are kept, with their KPIs
        assert (out / "timeseries.csv").exists()
        assert json.loads((out / "kpis.json").read_text())["total"]["heating_kwh"] >= 0.0
    finally:
        stop_group(p, grace_s=2.0)


def test_standalone_plant_serves_client_zones(spawn_node, endpoint: str, tmp_path: Path) -> None:
    """The deployment without an orchestrator: the plant embeds the router (``--listen``) and each
    zone connects to it as a client, so the plant forwards every plan. The plant keeps Zenoh's
    thread pools (a router on one worker thread missed every deadline here), and the run equals
    ``simulate`` with no failsafe or stale step."""
    b = "standalone"
    out = tmp_path / "out"
    plant = spawn_node(
        "plant", "plant_sim", DEFAULT_SCENARIO, "--listen", endpoint, "--building", b, "--out", str(out)
    )
    zones = [
        spawn_node(f"zone {z}", "zone_controller", z, "--connect", endpoint, "--building", b)
        for z in ("central", "west", "east", "north", "above", "below")
    ]
    assert plant.proc.wait(timeout=80) == 0
    assert all(z.proc.poll() is None for z in zones), "a zone died"
    assert "Zenoh's defaults (router)" in plant.log_path.read_text()
    ref = simulate(load_scenario(DEFAULT_SCENARIO)).recorder
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    for f in ("t_room_c", "t_supply_c"):
        np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    assert int(num["failsafe"].sum()) == 0
    assert int(num["stale"].sum()) == 0
