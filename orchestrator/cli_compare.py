"""``zonempc compare`` and ``zonempc report``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from building.errors import ScenarioError
from building.scenario import DEFAULT_SCENARIO, load_scenario
from orchestrator.cli_common import Progress, claim_out, fail

__all__ = ["register", "report_or_warn"]


def report_or_warn(run_dir: Path, *, comparison: bool = False) -> Path | None:
    """Write the HTML report of a run (or comparison); a report failure is a warning, not a failed run."""
    from orchestrator.report import ReportError, make_comparison_report, make_report

    try:
        return make_comparison_report(run_dir) if comparison else make_report(run_dir)
    except ReportError as exc:
        typer.echo(f"warning: no report: {exc}", err=True)
        return None


def compare(
    scenario: Annotated[str, typer.Argument(help="Built-in name or TOML file.")] = DEFAULT_SCENARIO,
    controllers: Annotated[
        str,
        typer.Option(
            help="Comma-separated: gpc, gpc-physical, gpc-nodecoupling, gpc-nodist, gpc-noswitch, "
            "gpc-noshift, pid, pid-ff, pid-os, central, thermostat (EnergyPlus's own)."
        ),
    ] = "gpc,gpc-nodecoupling,pid,pid-os,central",
    out: Annotated[Path | None, typer.Option("--out", help="Output directory.")] = None,
    report: Annotated[bool, typer.Option(help="Write the PNG/HTML report.")] = True,
    models: Annotated[
        Path | None,
        typer.Option(
            "--models",
            help="Identified zone models for the GPC controllers and the centralised MPC (gpc-physical "
            "and PID ignore them).",
        ),
    ] = None,
) -> None:
    """Run several controllers on the same scenario; write a comparison table (terminal and CSV) and plots."""
    from orchestrator.compare import check_controllers, gap_lines, parse_controllers
    from orchestrator.compare import compare as run_compare
    from orchestrator.kpi import compare_table

    try:
        names = parse_controllers(controllers)
        scn = load_scenario(scenario)
        if models is not None:
            from orchestrator.identify import apply_models

            scn = apply_models(scn, models)
        check_controllers(scn, names)
    except (ScenarioError, ValueError) as exc:
        raise fail(str(exc)) from None
    out = claim_out(out, scn, "compare")
    bars = {n: Progress(scn.n_steps, f"{n:16s}") for n in names}
    t0 = time.perf_counter()
    try:
        results = run_compare(scn, names, out, progress=lambda n, k: bars[n](k))
    except KeyboardInterrupt:
        typer.echo(f"\ninterrupted: the runs done so far are in {out}", err=True)
        raise typer.Exit(code=130) from None
    typer.echo(compare_table(results))
    for line in gap_lines(results):
        typer.echo(line)
    if report:
        html = report_or_warn(out, comparison=True)
        if html is not None:
            typer.echo(f"report: {html}")
    wall = time.perf_counter() - t0
    typer.echo(
        f"{len(names)} controllers x {scn.n_steps} steps in {wall:.1f} s (with report); results in {out}"
    )


def report(
    run_dir: Annotated[Path, typer.Argument(help="A run directory (simulate/run) or a compare directory.")],
) -> None:
    """Write PNG plots and report.html for a run or comparison directory."""
    from orchestrator.report import ReportError, make_comparison_report, make_report

    if not run_dir.is_dir():
        raise fail(f"{run_dir}: not a directory")
    try:
        if (run_dir / "comparison.json").exists():
            html = make_comparison_report(run_dir)
        else:
            if not (run_dir / "kpis.json").exists():
                _complete_plant_dir(run_dir)
            html = make_report(run_dir)
    except ReportError as exc:
        raise fail(str(exc)) from None
    typer.echo(f"report: {html}")


def _complete_plant_dir(run_dir: Path) -> None:
    """A directory with a time series but no KPIs: a plant's own (timeseries.csv, scenario.toml), or a
    run that never finished (its orchestrator or plant killed: the rows on disk, the run.json of its
    start). Add kpis.json and run.json (keeping what the old run.json says)."""
    from building.scenario import parse_scenario
    from orchestrator.report.load import ReportError, read_json
    from orchestrator.results import finish_run

    csv_path, toml_path = run_dir / "timeseries.csv", run_dir / "scenario.toml"
    if not (csv_path.exists() and toml_path.exists()):
        return  # make_report names what is missing
    try:
        scn = parse_scenario(toml_path.read_text(), str(toml_path), weather=False)  # KPIs need no weather
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    meta: dict[str, Any] = {"command": "report", "controller": "unknown (a plant's own run)"}
    if (run_dir / "run.json").is_file():
        try:
            meta = {k: v for k, v in read_json(run_dir / "run.json").items() if k != "steps_done"}
        except ReportError as exc:
            raise fail(str(exc)) from None
        meta["kpis_by"] = "zonempc report"
    try:
        finish_run(run_dir, scn, meta)
    except (OSError, ValueError, KeyError, IndexError) as exc:
        raise fail(f"{csv_path}: cannot compute the KPIs: {exc}") from None
    typer.echo(f"computed {run_dir / 'kpis.json'} from the time series")


def register(app: typer.Typer) -> None:
    app.command()(compare)
    app.command()(report)
