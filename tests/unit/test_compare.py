"""The comparison claims, measured: decoupled GPC against PID, PID with optimum start and the
centralised MPC.

In the winter week (EPW weather, night setback, a window, a cold front; the project's extensions on)
decoupled GPC has at most half the discomfort of PID and less than PID with optimum start. On
`paper-compare` (the paper's objective, extensions off) GPC rejects the outdoor step better than PID
but PID with optimum start has less discomfort; the two extensions turn that around. The gaps to the
centralised MPC are printed, not asserted (its per-step bound is tests/unit/test_central.py).
`zonempc compare` writes the table, the CSV and the report.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from building.scenario import Scenario, load_scenario
from orchestrator.cli import app
from orchestrator.compare import compare, gap_lines, parse_controllers
from plant_sim.timeseries import Recorder


def _peak_after_step(kpis: dict, t_step_s: float, zones: list[str]) -> float:
    (ev,) = [e for e in kpis["events"] if e["t_s"] == t_step_s]
    return max(ev["zones"][z]["peak_dev_k"] for z in zones)


def test_decoupled_gpc_beats_pid_on_winter_week(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """winter-week (the project's extensions on: gains feed-forward, shift delays): decoupled GPC has at
    most half the discomfort of PID and less than PID with optimum start, and a lower peak after the
    cold front in the offices with a facade."""
    scn = load_scenario("winter-week")
    res = compare(scn, ["gpc", "pid", "pid-os", "central"], tmp_path)
    d_gpc = res["gpc"]["total"]["discomfort_kh"]
    d_pid = res["pid"]["total"]["discomfort_kh"]
    d_os = res["pid-os"]["total"]["discomfort_kh"]
    assert d_pid > 1.0  # the scenario is demanding enough for PID to show discomfort
    assert d_gpc <= 0.5 * d_pid
    # optimum start removes the late recoveries of plain PID, and GPC still has less discomfort
    assert d_os < 0.8 * d_pid
    assert d_gpc < d_os
    facade = sorted({f.zone for f in scn.facades})
    steps = [e.t_s for e in scn.outdoor_steps]
    assert steps, "the scenario has an outdoor step"
    for t in steps:
        p_gpc = _peak_after_step(res["gpc"], t, facade)
        p_pid = _peak_after_step(res["pid"], t, facade)
        assert p_pid > 0.05
        assert p_gpc < p_pid
    with capsys.disabled():
        for line in gap_lines(res):
            print(f"\n[winter-week] {line}", end="")
        print()


def test_paper_compare_honest_ranking(tmp_path: Path) -> None:
    """paper-compare runs the paper's objective. There decoupled GPC rejects the outdoor step better
    than PID, but PID with optimum start has *less* discomfort (measured 1.62 vs 4.89 K·h): GPC's
    discomfort is the unmeasured occupant gains arriving at 8 h (overshoot) and the falling setpoint at
    18 h anticipated while still occupied — over 90 % of it in 8–9 h and 16–18 h. The two extensions
    that address exactly these (``gains_feedforward``, ``shift_delays``) bring it to at most half of
    pid-os (measured 0.0000 K·h)."""
    import dataclasses as dc

    from orchestrator.simulate import simulate

    scn = load_scenario("paper-compare")
    c = scn.zones[0].controller
    assert (c.delta_y_unocc, c.shift_delays, c.gains_feedforward) == (0.0, 0, False)  # the paper's J
    res = compare(scn, ["gpc", "pid", "pid-os"], tmp_path)
    d_gpc = res["gpc"]["total"]["discomfort_kh"]
    d_os = res["pid-os"]["total"]["discomfort_kh"]
    assert d_os < d_gpc
    facade = sorted({f.zone for f in scn.facades})
    (t_step,) = [e.t_s for e in scn.outdoor_steps]
    assert _peak_after_step(res["gpc"], t_step, facade) < _peak_after_step(res["pid"], t_step, facade)
    rec = simulate(scn).recorder
    t, w, occ = rec.num["t_room_c"], rec.num["setpoint_c"], rec.num["occupancy"]
    exc = np.maximum(np.abs(t - w) - 0.5, 0.0) * occ * scn.dt_s / 3600.0
    hour = (np.arange(len(t)) * scn.dt_s / 3600.0) % 24.0
    edges = ((hour >= 8) & (hour < 9)) | (hour >= 16)
    assert exc.sum() == pytest.approx(d_gpc, rel=1e-6)  # the same K·h as the KPI
    assert exc[edges].sum() > 0.9 * exc.sum()
    ext = {z.name: dc.replace(z.controller, gains_feedforward=True, shift_delays=15) for z in scn.zones}
    d_ext = compute_discomfort(scn, simulate(scn, settings=ext).recorder)
    assert d_ext <= 0.5 * d_os


def compute_discomfort(scn: Scenario, rec: Recorder) -> float:
    from orchestrator.results import kpis_of

    return float(kpis_of(scn, rec)["total"]["discomfort_kh"])


def test_compare_command_writes_table_csv_and_report(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    r = CliRunner().invoke(
        app, ["compare", "paper-six-offices", "--controllers", "gpc,pid,central", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert "gap to central MPC" in r.output
    with (out / "comparison.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [row["controller"] for row in rows] == ["gpc", "pid", "central"]
    data = json.loads((out / "comparison.json").read_text())
    for c in ("gpc", "pid", "central"):
        assert (out / c / "timeseries.csv").exists()
        # the CSV total equals the JSON total
        row = next(r_ for r_ in rows if r_["controller"] == c)
        assert float(row["heating_kwh"]) == pytest.approx(data[c]["total"]["heating_kwh"], rel=1e-5)
    assert (out / "report.html").exists()
    assert (out / "kpi_bars.png").stat().st_size > 5000


def test_bad_controller_list_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="unknown controller 'pdi'"):
        parse_controllers("gpc,pdi")
    r = CliRunner().invoke(app, ["compare", "--controllers", "gpc,pdi"])
    assert r.exit_code == 1
    assert "unknown controller 'pdi'" in r.output


def test_report_of_a_plants_own_directory(tmp_path: Path) -> None:
    """A plant started by hand writes only timeseries.csv and scenario.toml: `report` adds the KPIs."""
    from orchestrator.results import write_run
    from orchestrator.simulate import simulate

    scn = load_scenario("paper-six-offices")
    write_run(tmp_path, scn, simulate(scn).recorder, {"command": "simulate"})
    expected = json.loads((tmp_path / "kpis.json").read_text())
    (tmp_path / "kpis.json").unlink()
    (tmp_path / "run.json").unlink()
    r = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert r.exit_code == 0, r.output
    got = json.loads((tmp_path / "kpis.json").read_text())
    assert got["total"]["heating_kwh"] == pytest.approx(expected["total"]["heating_kwh"], rel=1e-9)
    assert (tmp_path / "report.html").exists()
