"""The ``zonempc`` command line (typer).

Sub-commands: ``scenarios`` (list / show built-ins), ``simulate`` (whole building in one process).
Bad input (a broken scenario file, an unknown name) ends with a one-line message on stderr and exit
code 1, never a traceback.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from building.errors import ScenarioError
from building.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from orchestrator.cli_common import Progress, claim_out, fail
from orchestrator.cli_compare import register as register_compare_commands
from orchestrator.cli_compare import report_or_warn
from orchestrator.cli_identify import register as register_identify_commands
from orchestrator.cli_keys import keys_app
from orchestrator.cli_run import register as register_run_commands
from orchestrator.cli_scenarios import scenarios_app

app = typer.Typer(
    help="Decoupled GPC room-temperature control of an office building over Eclipse Zenoh.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
app.add_typer(scenarios_app, name="scenarios", help="List the built-in scenarios, or print one as TOML.")
app.add_typer(keys_app, name="keys", help="Credentials: a building's CA and one certificate per node.")
register_run_commands(app)  # run, plant, zone, router (orchestrator/cli_run.py)

ScenarioArg = Annotated[
    str,
    typer.Argument(help="Scenario: a built-in name (see `zonempc scenarios`) or a path to a TOML file."),
]
ReportOpt = Annotated[bool, typer.Option(help="Write the PNG/HTML report into the run directory.")]
OutOpt = Annotated[Path | None, typer.Option("--out", help="Run directory (default runs/<scenario>-<time>).")]
ModelsOpt = Annotated[
    Path | None,
    typer.Option(
        "--models", help="Identified zone models (a file `zonempc identify` wrote) for the controllers."
    ),
]


def load_or_exit(scenario: str, models: Path | None = None) -> Scenario:
    """The scenario, with the controllers' models of ``models`` if given; one-line exit on an error."""
    try:
        scn = load_scenario(scenario)
        if models is not None:
            from orchestrator.identify import apply_models

            scn = apply_models(scn, models)
        return scn
    except ScenarioError as exc:
        raise fail(str(exc)) from None


@app.command()
def simulate(
    scenario: ScenarioArg = DEFAULT_SCENARIO,
    out: OutOpt = None,
    report: ReportOpt = True,
    models: ModelsOpt = None,
) -> None:
    """Run the whole building in one process and write timeseries.csv, kpis.json and the KPI table."""
    from orchestrator.kpi import kpi_table
    from orchestrator.results import controller_meta, write_run
    from orchestrator.simulate import simulate as run_sim
    from plant_sim.engine import EngineError

    scn = load_or_exit(scenario, models)
    out = claim_out(out, scn, "simulate")
    t0 = time.perf_counter()
    try:
        res = run_sim(scn, progress=Progress(scn.n_steps, f"simulate {scn.name}"))
    except EngineError as exc:  # EnergyPlus missing, failed or hung
        raise fail(str(exc)) from None
    wall = time.perf_counter() - t0
    meta = {"command": "simulate", **controller_meta(scn), "wall_s": wall, "interrupted": res.interrupted}
    kpis = write_run(out, scn, res.recorder, meta, res.plans, res.engine)
    if res.interrupted:
        typer.echo(
            f"\ninterrupted at step {res.recorder.n_done} of {scn.n_steps}: the steps done are in {out}",
            err=True,
        )
        raise typer.Exit(code=130)
    typer.echo(kpi_table(kpis))
    if report:
        html = report_or_warn(out)
        if html is not None:
            typer.echo(f"report: {html}")
    typer.echo(f"{scn.n_steps} steps in {wall:.2f} s; results in {out}")


register_compare_commands(app)
register_identify_commands(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
