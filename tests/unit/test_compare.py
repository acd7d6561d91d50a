"""The paper's claim, measured: decoupled GPC against PID (and the centralised MPC as reference).

In the paper scenario (`paper-compare`: the six offices occupied 8–18 h with a −10 K outdoor step at
11 h) and in the winter week (EPW weather, night setback, a window, a cold front), decoupled GPC has at
least 50 % less thermal discomfort (K·h) than PID and a lower peak deviation after the outdoor step in
the offices it acts on (those with a facade). The gap to the centralised MPC is measured and printed,
not asserted. `zonempc compare` writes the table, the CSV and the report.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from building.scenario import load_scenario
from orchestrator.cli import app
from orchestrator.compare import compare, gap_lines, parse_controllers


def _peak_after_step(kpis: dict, t_step_s: float, zones: list[str]) -> float:
    (ev,) = [e for e in kpis["events"] if e["t_s"] == t_step_s]
    return max(ev["zones"][z]["peak_dev_k"] for z in zones)


@pytest.mark.parametrize("name", ["paper-compare", "winter-week"])
def test_decoupled_gpc_beats_pid(name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scn = load_scenario(name)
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
            print(f"\n[{name}] {line}", end="")
        print()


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
