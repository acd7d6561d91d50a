"""``zonempc identify`` end to end (in process), its CSV path and its refusals, and ``--models``.

- a 4-day experiment on paper-six-offices-mass: the excitation stays within the supply-air limits,
  every zone gets order 2 with an n_pred-step validation RMSE at most half of first order's, the
  models file loads and the report is written;
- the same data as a trend CSV (with gains columns, and with a gap cut out) gives the same models;
- bad CSVs end with one line naming the column, the lines or the reason, exit 1, no traceback;
- ``simulate --models`` runs the identified models against the scenario's plant.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from building.scenario import load_scenario
from building.scenario.series import compile_series
from orchestrator.cli import app
from plant_sim.timeseries import read_csv

MASS = "paper-six-offices-mass"


@pytest.fixture(scope="module")
def ident(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("ident")
    r = CliRunner().invoke(
        app, ["identify", MASS, "--days", "4", "--in-process", "--seed", "5", "--out", str(d / "m.toml")]
    )
    assert r.exit_code == 0, r.output
    return d


def test_experiment_fit_and_report(ident: Path) -> None:
    zones, _, _, num, text = read_csv(ident / "m-fit" / "experiment" / "timeseries.csv")
    tu = num["t_supply_c"]
    assert {m for row in text["mode"] for m in row} == {"excite"}
    assert tu.min() >= 15.0 and tu.max() <= 35.0  # noqa: PT018 (one range)
    assert np.all(np.ptp(tu, axis=0) > 15.0)  # every zone excited over most of its range
    assert np.corrcoef(tu.T)[0, 1] < 0.3  # zones' inputs uncorrelated (seed + zone index)
    scn = load_scenario(str(ident / "m.toml"))
    assert scn.name == MASS
    assert scn.duration_s == load_scenario(MASS).duration_s  # the scenario, not the experiment
    assert scn.excitation is None
    assert [len(m.a) - 1 for m in scn.models] == [2] * 6
    fit = json.loads((ident / "m-fit" / "fit.json").read_text())
    for z, f in fit["zones"].items():
        chosen = f["orders"][str(f["chosen_order"])]
        assert f["chosen_order"] >= 2, z
        assert chosen["rmse_n_pred_k"] <= 0.5 * f["orders"]["1"]["rmse_n_pred_k"], z
        slow = max(f["orders"]["2"]["time_constants_s"])
        assert 2 * 3600 < slow < 8 * 3600, (z, slow)  # the mass mode found (4.1–4.6 h from the scenario)
    assert (ident / "m-fit" / "report.html").read_text().count("<img") == 7
    for z in zones:
        assert (ident / "m-fit" / f"fit_{z}.png").stat().st_size > 10_000


def _trend_csv(ident: Path, path: Path, drop: slice | None = None) -> list[list[str]]:
    """The experiment as a trend export: t_s, t_out_c, <zone>.t_room_c, <zone>.t_supply_c, <zone>.gains_w."""
    zones, t_s, t_out, num, _ = read_csv(ident / "m-fit" / "experiment" / "timeseries.csv")
    exp = load_scenario(str(ident / "m-fit" / "experiment" / "scenario.toml"))
    gains = compile_series(exp).gains_w[: t_s.size]
    header = ["t_s", "t_out_c"]
    header += [f"{z}.{f}" for z in zones for f in ("t_room_c", "t_supply_c")] + [
        f"{z}.gains_w" for z in zones
    ]
    rows = [header]
    for k in range(t_s.size):
        if drop is not None and drop.start <= k < drop.stop:
            continue
        row = [repr(float(t_s[k])), repr(float(t_out[k]))]
        row += [repr(float(num[f][k, i])) for i in range(len(zones)) for f in ("t_room_c", "t_supply_c")]
        row += [repr(float(gains[k, i])) for i in range(len(zones))]
        rows.append(row)
    _write(path, rows)
    return rows


def _write(path: Path, rows: list[list[str]]) -> None:
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)


def test_order_option_writes_that_order(ident: Path, tmp_path: Path) -> None:
    """``--order 1`` writes every zone's first-order fit (the fit report's order-1 coefficients'
    model), not the chosen second order; the rest of the file is the same."""
    data = tmp_path / "trend.csv"
    _trend_csv(ident, data, None)
    out = tmp_path / "o1.toml"
    args = ["identify", "--from-csv", str(data), "--scenario", MASS, "--out", str(out), "--no-report"]
    r = CliRunner().invoke(app, [*args, "--order", "1"])
    assert r.exit_code == 0, r.output
    got = load_scenario(str(out)).models
    assert [len(m.a) - 1 for m in got] == [1] * 6
    assert "order 1 given of 1, 2, 3" in out.read_text()
    r = CliRunner().invoke(app, [*args, "--order", "4"])
    assert r.exit_code != 0


def test_from_csv_gives_the_same_models(ident: Path, tmp_path: Path) -> None:
    want = load_scenario(str(ident / "m.toml")).models
    for drop, tol in ((None, 1e-6), (slice(200, 230), 2e-3)):
        data = tmp_path / "trend.csv"
        _trend_csv(ident, data, drop)
        out = tmp_path / f"c{drop is None}.toml"
        args = ["identify", "--from-csv", str(data), "--scenario", MASS, "--out", str(out), "--no-report"]
        r = CliRunner().invoke(app, args)
        assert r.exit_code == 0, r.output
        got = load_scenario(str(out)).models
        for g, w in zip(got, want, strict=True):
            assert len(g.a) == len(w.a)
            assert np.max(np.abs(np.array(g.a) - np.array(w.a))) < tol, (g.zone, drop)
            assert np.max(np.abs(np.array(g.b) - np.array(w.b))) < tol, (g.zone, drop)


def test_a_runs_own_timeseries_with_scheduled_gains(ident: Path, tmp_path: Path) -> None:
    """A run's own timeseries.csv has no gains columns: with --scheduled-gains the gains come from the
    scenario's schedules and the models equal the experiment's; without, they are unmodelled and the
    n_pred-step error grows (the occupant gains are a disturbance the fit does not see)."""
    data = ident / "m-fit" / "experiment" / "timeseries.csv"
    want = load_scenario(str(ident / "m.toml")).models
    base = ["identify", "--from-csv", str(data), "--scenario", MASS, "--no-report"]
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "g.toml"), "--scheduled-gains"])
    assert r.exit_code == 0, r.output
    for g, w in zip(load_scenario(str(tmp_path / "g.toml")).models, want, strict=True):
        assert np.max(np.abs(np.array(g.a) - np.array(w.a))) < 1e-6, g.zone
    r = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "n.toml")])
    assert r.exit_code == 0, r.output
    with_g = json.loads((tmp_path / "g-fit" / "fit.json").read_text())["zones"]
    without = json.loads((tmp_path / "n-fit" / "fit.json").read_text())["zones"]
    for z, f in without.items():
        err = f["orders"][str(f["chosen_order"])]["rmse_n_pred_k"]
        assert err > 10 * with_g[z]["orders"][str(with_g[z]["chosen_order"])]["rmse_n_pred_k"], z


def _bad(ident: Path, tmp_path: Path, edit) -> str:  # type: ignore[no-untyped-def]
    data = tmp_path / "bad.csv"
    rows = _trend_csv(ident, data)
    _write(data, edit(rows))
    args = ["identify", "--from-csv", str(data), "--scenario", MASS, "--out", str(tmp_path / "x.toml")]
    r = CliRunner().invoke(app, [*args, "--no-report"])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    return lines[0]


def _without(col: str):  # type: ignore[no-untyped-def]
    def edit(rows: list[list[str]]) -> list[list[str]]:
        j = rows[0].index(col)
        return [r[:j] + r[j + 1 :] for r in rows]

    return edit


def _set(col: str, value: str, rows_at: slice):  # type: ignore[no-untyped-def]
    def edit(rows: list[list[str]]) -> list[list[str]]:
        j = rows[0].index(col)
        for r in rows[1:][rows_at]:
            r[j] = value
        return rows

    return edit


def test_bad_csv_missing_column(ident: Path, tmp_path: Path) -> None:
    line = _bad(ident, tmp_path, _without("west.t_supply_c"))
    assert line.startswith(f"error: {tmp_path / 'bad.csv'}: missing column 'west.t_supply_c'")


def test_bad_csv_nans(ident: Path, tmp_path: Path) -> None:
    line = _bad(ident, tmp_path, _set("north.t_room_c", "nan", slice(10, 13)))
    assert line.endswith(
        "column 'north.t_room_c': 3 empty or NaN cells (lines 12-14); leave such rows out"
        " (the gap is then handled) or fill them"
    )
    line = _bad(ident, tmp_path, _set("t_out_c", "", slice(40, 41)))
    assert "column 't_out_c': 1 empty or NaN cells (line 42)" in line


def test_bad_csv_constant_input(ident: Path, tmp_path: Path) -> None:
    line = _bad(ident, tmp_path, _set("east.t_supply_c", "21.0", slice(None)))
    assert line.startswith(f"error: {tmp_path / 'bad.csv'}: column 'east.t_supply_c' is constant (21)")
    assert "rank deficient" in line


def test_bad_csv_too_few_samples(ident: Path, tmp_path: Path) -> None:
    line = _bad(ident, tmp_path, lambda rows: rows[:25])
    assert "too few samples" in line


def test_bad_csv_irregular_and_not_a_number(ident: Path, tmp_path: Path) -> None:
    line = _bad(ident, tmp_path, _set("t_s", "1234.5", slice(7, 8)))
    assert "column 't_s': 1 sample times off the 500 s grid" in line
    assert "irregular samples" in line
    line = _bad(ident, tmp_path, _set("west.t_room_c", "21,5x", slice(3, 4)))
    assert "line 5: column 'west.t_room_c': not a number" in line


def test_simulate_with_models(ident: Path, tmp_path: Path) -> None:
    r = CliRunner().invoke(
        app,
        ["simulate", MASS, "--models", str(ident / "m.toml"), "--out", str(tmp_path / "s"), "--no-report"],
    )
    assert r.exit_code == 0, r.output
    saved = load_scenario(str(tmp_path / "s" / "scenario.toml"))
    assert len(saved.models) == 6  # the run's record names the models it used
    (tmp_path / "none.toml").write_text("[scenario]\nname = 'x'\n")
    r = CliRunner().invoke(app, ["simulate", MASS, "--models", str(tmp_path / "none.toml")])
    assert r.exit_code == 1
    assert (
        r.output.strip()
        == f"error: {tmp_path / 'none.toml'}: no [models] table (write one with `zonempc identify`)"
    )


@pytest.mark.parametrize(
    ("args", "msg"),
    [
        (["--kind", "sine"], "error: --kind: unknown value 'sine' (one of: rbs, multisine)"),
        (["--clock-steps", "0"], "error: --clock-steps: must be an integer in 1 … 10000, got 0"),
        (["--amplitude", "-1"], "error: --amplitude: must be a number in (0, 70] K, got -1.0"),
        (["--days", "0.01", "--in-process"], "error: the experiment: too few samples: 2 steps"),
    ],
)
def test_bad_options_are_one_line_errors(args: list[str], msg: str, tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["identify", "paper-six-offices", "--out", str(tmp_path / "q.toml"), *args])
    assert r.exit_code == 1
    errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1
    assert errors[0].startswith(msg), errors[0]
    assert "Traceback" not in r.output
