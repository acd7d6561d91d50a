"""``zonempc run`` with EnergyPlus as the plant: the built-in eplus-small-office over two January days,
the unchanged zone processes over Zenoh on loopback. A command every step from every zone, no failsafe
step, and the same trajectory as ``simulate`` (in-process, the same engine) to 1e-6 K: EnergyPlus is
deterministic given the same inputs. Skipped without ``zonempc[energyplus]``."""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyenergyplus")

from building.scenario import builtin_text, load_scenario
from orchestrator.simulate import simulate
from plant_sim.timeseries import read_csv

pytestmark = pytest.mark.integration

DAYS = 2


def _two_days(tmp_path: Path) -> Path:
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {DAYS * 86400.0}", builtin_text("eplus-small-office")
    )
    path = tmp_path / "eplus-2d.toml"
    path.write_text(text)
    return path


def test_distributed_equals_in_process(tmp_path: Path) -> None:
    scn_file = _two_days(tmp_path)
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--out", str(out), "--no-report"],
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    scn = load_scenario(scn_file)
    n = DAYS * 144
    assert scn.n_steps == n
    zones, _, t_out, num, text = read_csv(out / "timeseries.csv")
    assert zones == scn.zone_names
    assert len(t_out) == n
    # every zone commanded every step: nothing held, every mode a controller's
    assert not num["failsafe"].any()
    assert all(m != "failsafe" for row in text["mode"] for m in row)
    plant = json.loads((out / "plant.json").read_text())
    assert plant["failsafe_steps"] == dict.fromkeys(scn.zone_names, 0)
    assert plant["messages_in"] == n * len(zones)  # one command per zone and step, none dropped
    assert plant["drops"] == {}
    fallbacks = sum(s == "fallback" for row in text["qp_status"] for s in row)
    assert fallbacks == 0
    # the same run in one process
    ref = simulate(scn)
    np.testing.assert_allclose(t_out, ref.recorder.t_out_c, atol=1e-9)
    for f in ("t_room_c", "t_supply_c", "v"):
        np.testing.assert_allclose(num[f], ref.recorder.num[f], atol=1e-6, err_msg=f)
    assert text["mode"] == ref.recorder.text["mode"]
    # the closed loop did its job in the real building: occupied steps not below 21 °C, none below 17 - 0.5
    occ = num["setpoint_c"] == 21.0
    settled = occ[12:] & occ[:-12]  # occupied now and two hours earlier (the working day's 8-18 h)
    assert settled.sum() == DAYS * 8 * 6 * len(zones)  # Monday and Tuesday, 10-18 h
    # heating only (hvac_mode): the sunny afternoons float above 21 °C; below it the rooms stay close
    assert np.maximum(0.0, 21.0 - num["t_room_c"][12:][settled]).mean() < 0.3
    assert np.min(num["t_supply_c"] - num["t_room_c"]) >= -1e-9  # never cooled
    assert num["t_room_c"].min() > 16.5
    # the KPIs' heat is the ideal loads' own (the same as in-process); the supply-air estimate is kept
    kpis = json.loads((out / "kpis.json").read_text())
    assert kpis["settings"]["heat_source"] == "ideal loads"
    assert ref.engine is not None
    for z in scn.zone_names:
        assert kpis["zones"][z]["heating_kwh"] == pytest.approx(
            ref.engine["ideal_loads_heating_kwh"][z], abs=1e-6
        )
        assert kpis["zones"][z]["cooling_kwh"] == pytest.approx(
            ref.engine["ideal_loads_cooling_kwh"][z], abs=1e-6
        )
    est = kpis["supply_air_estimate"]
    g = 1.2 * 1005.0 * np.array([zn.airflow_m3_per_h for zn in scn.zones]) / 3600.0
    q = g * (num["t_supply_c"] - num["t_room_c"])  # (n, nz) [W]
    assert est["heating_kwh"] == pytest.approx(float(np.maximum(q, 0).sum() * 600.0 / 3.6e6), rel=1e-9)
    assert kpis["total"]["heating_kwh"] == pytest.approx(est["heating_kwh"], rel=0.1)  # two estimates


def test_a_zone_not_in_the_building_ends_the_run_naming_the_buildings_zones(tmp_path: Path) -> None:
    scn_file = tmp_path / "odd.toml"
    scn_file.write_text(_two_days(tmp_path).read_text().replace("Perimeter_ZN_4", "Perimeter_ZN_5"))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "orchestrator",
            "run",
            str(scn_file),
            "--out",
            str(tmp_path / "run"),
            "--no-report",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        cwd=tmp_path,
    )
    assert r.returncode == 1
    assert "a node died: plant" in r.stderr
    assert (
        "zone 'Perimeter_ZN_5' is not in the building (its zones: Core_ZN, Perimeter_ZN_1, Perimeter_ZN_2,"
        " Perimeter_ZN_3, Perimeter_ZN_4)"
    ) in r.stderr


def _children(pid: int) -> list[int]:
    """The child processes of ``pid`` (Linux /proc)."""
    kids: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            kids += [int(c) for c in (task / "children").read_text().split()]
    return kids


def test_energyplus_dying_mid_run_ends_the_run_with_its_cause(tmp_path: Path) -> None:
    """The plant's EnergyPlus worker killed mid-run (as a crash would): the plant ends with one line
    naming the signal and the step, the orchestrator stops every node and keeps the steps done."""
    scn_file = _two_days(tmp_path)
    out = tmp_path / "run"
    log = tmp_path / "orchestrator.log"
    with log.open("wb") as fh:
        orch = subprocess.Popen(
            [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--out", str(out), "--no-report"],
            stdout=fh,
            stderr=subprocess.STDOUT,
            cwd=tmp_path,
            start_new_session=True,
            env={**os.environ, "TMPDIR": str(tmp_path)},  # the failed run's EnergyPlus files stay here
        )
    try:
        t_end = time.monotonic() + 120
        worker = None
        while worker is None:  # the worker: a child of the plant whose command line names it
            assert time.monotonic() < t_end, log.read_text()
            assert orch.poll() is None, log.read_text()
            ts = out / "timeseries.csv"
            if ts.is_file() and ts.read_text().count("\n") > 20:
                for child in _children(orch.pid):
                    for grandchild in _children(child):
                        cmd = Path(f"/proc/{grandchild}/cmdline").read_bytes()
                        if b"plant_sim.energyplus.worker" in cmd:
                            worker = grandchild
            time.sleep(0.05)
        os.kill(worker, signal.SIGKILL)
        assert orch.wait(timeout=60) == 1
    finally:
        if orch.poll() is None:
            os.killpg(orch.pid, signal.SIGKILL)
            orch.wait()
    text = log.read_text()
    assert "a node died: plant" in text or "the plant failed" in text, text
    assert re.search(r"EnergyPlus crashed \(signal 9\) before step \d+", text), text
    m = re.search(r"the (\d+) steps done are in", text)
    assert m is not None, text
    assert 20 <= int(m.group(1)) < DAYS * 144
