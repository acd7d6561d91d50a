"""Tests of the run and comparison reports (orchestrator/report/) on real in-process runs."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from building.scenario import load_scenario
from orchestrator.report import ReportError, load_run, make_comparison_report, make_report
from orchestrator.report.figures import _decimate_idx
from orchestrator.results import write_run
from orchestrator.simulate import simulate

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
RUN_PNGS = ("temperatures.png", "supply_air.png", "v_limits.png", "modes.png")


def _assert_png(path: Path, min_bytes: int = 10_000) -> None:
    assert path.is_file(), f"{path.name} not written"
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert len(data) > min_bytes, f"{path.name} is only {len(data)} bytes"


@pytest.fixture(scope="module")
def base_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory of paper-constrained (173 steps, six zones, supply air into its max)."""
    out = tmp_path_factory.mktemp("base") / "run"
    res = simulate(load_scenario("paper-constrained"))
    write_run(out, res.scenario, res.recorder, {"command": "simulate", "controller": "gpc"})
    return out


@pytest.fixture
def run_dir(base_run: Path, tmp_path: Path) -> Path:
    """A fresh copy of the run directory, free to modify."""
    return Path(shutil.copytree(base_run, tmp_path / "run"))


def _rewrite_csv(path: Path, values: dict[str, str]) -> None:
    """Set every row's column ``name`` to ``values[name]``."""
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    col = {h: i for i, h in enumerate(rows[0])}
    for row in rows[1:]:
        for name, v in values.items():
            row[col[name]] = v
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)


def test_report_writes_pngs_and_html(run_dir: Path) -> None:
    html_path = make_report(run_dir)
    assert html_path == run_dir / "report.html"
    for name in RUN_PNGS:
        _assert_png(run_dir / name)
    assert not (run_dir / "predictions.png").exists()  # no plans.npz
    page = html_path.read_text(encoding="utf-8")
    for name in RUN_PNGS:
        assert f'<img src="{name}"' in page
    assert "paper-constrained" in page
    assert "no plans.npz" in page
    assert "http://" not in page  # self-contained
    assert "https://" not in page

    total = json.loads((run_dir / "kpis.json").read_text())["total"]
    row = next(line for line in page.splitlines() if line.startswith('<tr class="total">'))
    for key in ("discomfort_kh", "iae_occupied_kh", "heating_kwh", "cooling_kwh"):
        assert f">{total[key]:.3f}<" in row, key
    assert f">{total['actuator_travel_k']:.2f}<" in row
    assert ">total<" in row
    # the supply air reaches its 24 degC max in central and west: the caption says so
    assert "A supply-air limit was active in central" in page


_BACKEND_PROBE = """
import sys
import matplotlib
matplotlib.rcParams["backend"] = "svg"  # a non-Agg backend the process chose before the report
import orchestrator.report
after_import = matplotlib.get_backend()
orchestrator.report.make_report(sys.argv[1])
print(after_import, matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules)
"""


def test_report_leaves_the_matplotlib_backend_alone(run_dir: Path) -> None:
    """Importing orchestrator.report and writing a report keep the process's backend (no
    matplotlib.use, no pyplot): the figures are drawn on their own Agg canvases."""
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    proc = subprocess.run(
        [sys.executable, "-c", _BACKEND_PROBE, str(run_dir)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    after_import, after_report, pyplot_loaded = proc.stdout.split()
    assert after_import == "svg", "importing orchestrator.report changed the matplotlib backend"
    assert after_report == "svg", "make_report changed the matplotlib backend"
    assert pyplot_loaded == "False", "the report imported matplotlib.pyplot"
    _assert_png(run_dir / "temperatures.png")


def test_report_title_is_escaped(run_dir: Path) -> None:
    page = make_report(run_dir, title="<script>x</script> & co").read_text(encoding="utf-8")
    assert "<script>" not in page
    assert "&lt;script&gt;x&lt;/script&gt; &amp; co" in page


@pytest.mark.parametrize("missing", ["timeseries.csv", "kpis.json", "run.json"])
def test_missing_file_raises_report_error(run_dir: Path, missing: str) -> None:
    (run_dir / missing).unlink()
    with pytest.raises(ReportError, match=missing.replace(".", r"\.")):
        make_report(run_dir)


def test_missing_directory_raises(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="does not exist"):
        make_report(tmp_path / "nope")


def test_without_scenario_toml_limits_are_dropped(run_dir: Path) -> None:
    (run_dir / "scenario.toml").unlink()
    page = make_report(run_dir).read_text(encoding="utf-8")
    _assert_png(run_dir / "supply_air.png")
    assert "no scenario.toml" in page


def test_nan_columns_are_handled(run_dir: Path) -> None:
    """A zone without v-limits (NaN) and NaN integer fields (written as -1) plot without warnings."""
    _rewrite_csv(
        run_dir / "timeseries.csv",
        {
            "central.v": "nan",
            "central.v_min": "nan",
            "central.v_max": "nan",
            "central.active": "-1",
            "central.shift": "-1",
            "central.compute_s": "nan",
            "west.t_supply_c": "nan",
        },
    )
    run = load_run(run_dir)
    assert np.isnan(run.num["active"][:, 0]).all()  # -1 read back as "unknown"
    page = make_report(run_dir).read_text(encoding="utf-8")
    for name in RUN_PNGS:
        _assert_png(run_dir / name)
    assert "Zones without v-limits (not shown): central." in page


def test_no_v_limits_anywhere_skips_the_figure(run_dir: Path) -> None:
    zones = load_run(run_dir).zones
    _rewrite_csv(
        run_dir / "timeseries.csv",
        {f"{z}.{f}": "nan" for z in zones for f in ("v", "v_min", "v_max")},
    )
    (run_dir / "v_limits.png").write_bytes(b"stale")  # from an earlier report
    page = make_report(run_dir).read_text(encoding="utf-8")
    assert not (run_dir / "v_limits.png").exists()
    assert "v_limits.png" not in page
    assert "v-limits not plotted" in page


def _write_plans(run_dir: Path, *, candidates: bool) -> None:
    run = load_run(run_dir)
    n_pred, n_cand = 20, 5
    ks = np.array([10, 20, 30, 10])
    zones = np.array(["west", "west", "west", "central"])
    t_pred = np.empty((ks.size, n_pred))
    for i, (k, z) in enumerate(zip(ks, zones, strict=True)):
        zi = run.zones.index(z)
        t_pred[i] = run.num["t_room_c"][k + 1 : k + 1 + n_pred, zi]
    arrays = {"k": ks, "zone": zones, "t_pred_c": t_pred}
    if candidates:
        arrays["t_pred_cand_c"] = t_pred[:, :, None] + 0.2 * np.arange(n_cand)[None, None, :]
        arrays["shift"] = np.array([0, 2, 1, 0])
    np.savez(run_dir / "plans.npz", **arrays)


@pytest.mark.parametrize("candidates", [True, False])
def test_predictions_plot_from_plans(run_dir: Path, candidates: bool) -> None:
    _write_plans(run_dir, candidates=candidates)
    page = make_report(run_dir).read_text(encoding="utf-8")
    _assert_png(run_dir / "predictions.png")
    assert '<img src="predictions.png"' in page
    assert "no plans.npz" not in page


def test_malformed_plans_raise(run_dir: Path) -> None:
    np.savez(run_dir / "plans.npz", k=np.array([1, 2]), zone=np.array(["west"]), t_pred_c=np.zeros((2, 5)))
    with pytest.raises(ReportError, match=r"plans\.npz"):
        make_report(run_dir)


def test_plans_with_unknown_zone_raise(run_dir: Path) -> None:
    np.savez(run_dir / "plans.npz", k=np.array([1]), zone=np.array(["attic"]), t_pred_c=np.zeros((1, 5)))
    with pytest.raises(ReportError, match="attic"):
        make_report(run_dir)


def test_decimation_keeps_steps_and_peaks() -> None:
    n = 63_072
    step = np.where(np.arange(n) % 172 < 60, 22.0, 19.0)  # a daily schedule: exact change points
    idx = _decimate_idx(step, 5000)
    assert idx.size <= 5000
    assert idx[0] == 0
    assert idx[-1] == n - 1
    change = np.flatnonzero(np.diff(step)) + 1
    assert set(change) <= set(idx)
    assert set(change - 1) <= set(idx)

    rng = np.random.default_rng(1)
    noise = rng.normal(size=n)
    noise[12_345] = 50.0
    noise[40_000] = -50.0
    noise[100:200] = np.nan
    idx = _decimate_idx(noise, 5000)
    assert idx.size <= 5002
    assert {12_345, 40_000} <= set(idx)
    assert np.all(np.diff(idx) > 0)
    assert np.array_equal(_decimate_idx(noise[:100], 5000), np.arange(100))


# --------------------------------------------------------------------------------------- comparison


@pytest.fixture(scope="module")
def cmp_base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A compare directory: paper-constrained with and without decoupling."""
    out = tmp_path_factory.mktemp("cmp") / "cmp"
    scn = load_scenario("paper-constrained")
    nodec = {z.name: dataclasses.replace(z.controller, decoupling=False) for z in scn.zones}
    results = {}
    for name, settings in (("gpc", None), ("gpc-nodec", nodec)):
        res = simulate(scn, settings=settings)
        meta = {"command": "compare", "controller": name}
        results[name] = write_run(out / name, res.scenario, res.recorder, meta)
    (out / "comparison.json").write_text(json.dumps(results, indent=2) + "\n")
    keys = list(results["gpc"]["total"])
    with (out / "comparison.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["controller", *keys])
        for name, k in results.items():
            w.writerow([name, *(k["total"][key] for key in keys)])
    return out


@pytest.fixture
def cmp_dir(cmp_base: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(cmp_base, tmp_path / "cmp"))


def test_comparison_report(cmp_dir: Path) -> None:
    html_path = make_comparison_report(cmp_dir)
    assert html_path == cmp_dir / "report.html"
    page = html_path.read_text(encoding="utf-8")
    zones = load_run(cmp_dir / "gpc").zones
    _assert_png(cmp_dir / "kpi_bars.png")
    assert '<img src="kpi_bars.png"' in page
    for z in zones:
        _assert_png(cmp_dir / f"cmp_{z}.png")
        assert f'<img src="cmp_{z}.png"' in page
    results = json.loads((cmp_dir / "comparison.json").read_text())
    for name, k in results.items():
        row = next(line for line in page.splitlines() if f'<td class="key">{name}</td>' in line)
        assert f">{k['total']['heating_kwh']:.3f}<" in row
        assert f">{k['total']['actuator_travel_k']:.2f}<" in row
        assert (cmp_dir / name / "report.html").is_file()  # each controller's own report, linked
        assert f'href="{name}/report.html"' in page
    assert "comparison.csv" in page


def test_comparison_without_sub_reports(cmp_dir: Path) -> None:
    make_comparison_report(cmp_dir, sub_reports=False)
    assert not (cmp_dir / "gpc" / "report.html").exists()


def test_comparison_missing_files_raise(cmp_dir: Path) -> None:
    shutil.rmtree(cmp_dir / "gpc-nodec")
    with pytest.raises(ReportError, match="gpc-nodec"):
        make_comparison_report(cmp_dir)
    (cmp_dir / "comparison.json").unlink()
    with pytest.raises(ReportError, match=r"comparison\.json"):
        make_comparison_report(cmp_dir)


def test_run_table_is_readable(run_dir: Path) -> None:
    """run.json of a distributed run holds per-node statistics (dicts of dicts): the Run table shows
    them as sub-tables (a row per zone, a column per field), never as raw JSON."""
    meta = json.loads((run_dir / "run.json").read_text())
    meta.update(
        {
            "wall_s": 12.3456789,
            "finished": True,
            "plant": {"steps": 173, "failsafe_steps": {"west": 0, "east": 2}},
            "zones": {"west": {"steps": 173, "drops": {"plan": 0}}, "east": {"steps": 171, "drops": {}}},
        }
    )
    (run_dir / "run.json").write_text(json.dumps(meta))
    page = make_report(run_dir).read_text()
    run_table = page[page.index("<h2>Run</h2>") : page.index("<h2>", page.index("<h2>Run</h2>") + 5)]
    assert "{" not in run_table
    assert "<th>steps</th><th>drops</th>" in page
    assert "<td class='key'>east</td><td>171</td>" in page
    assert "12.35" in run_table
    assert "yes" in run_table
