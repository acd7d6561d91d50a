"""``zonempc scenarios``: list the built-in scenarios, print one as TOML.

Mounted by ``orchestrator/cli.py`` with ``app.add_typer(scenarios_app, name="scenarios")``.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated

import typer

from building.errors import ScenarioError
from building.scenario import DEFAULT_SCENARIO, builtin_names, builtin_text

__all__ = ["scenarios_app"]

scenarios_app = typer.Typer(
    help="List the built-in scenarios, or print one (copy it to start your own).",
    invoke_without_command=True,
    no_args_is_help=False,
)


def _description(name: str) -> str:
    """The one-line ``[scenario] description`` of a built-in ("" if it cannot be read)."""
    try:
        head = tomllib.loads(builtin_text(name)).get("scenario", {})
    except (ScenarioError, tomllib.TOMLDecodeError):
        return ""
    description = head.get("description", "") if isinstance(head, dict) else ""
    return description if isinstance(description, str) else ""


@scenarios_app.callback()
def list_scenarios(ctx: typer.Context) -> None:
    """List the built-in scenarios with a one-line description each."""
    if ctx.invoked_subcommand is not None:
        return
    names = builtin_names()
    width = max((len(n) for n in names), default=0)
    for name in names:
        mark = " (default)" if name == DEFAULT_SCENARIO else ""
        typer.echo(f"{name:<{width}}  {_description(name)}{mark}")


@scenarios_app.command("show")
def show(name: Annotated[str, typer.Argument(help="Name of a built-in scenario.")]) -> None:
    """Print the TOML text of built-in scenario NAME."""
    try:
        text = builtin_text(name)
    except ScenarioError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=1) from exc
    typer.echo(text, nl=not text.endswith("\n"))


@scenarios_app.command("generate")
def generate(
    floors: Annotated[int, typer.Option("--floors", help="Storeys (>= 1).")] = 1,
    rows: Annotated[int, typer.Option("--rows", help="Rows of offices per floor (>= 1).")] = 2,
    cols: Annotated[int, typer.Option("--cols", help="Columns of offices per row (>= 1).")] = 3,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the sizes' and U-values' variation.")] = 0,
    name: Annotated[str | None, typer.Option("--name", help="Scenario name (default campus-N).")] = None,
    days: Annotated[float, typer.Option("--days", help="Duration [days].")] = 1.0,
    dt_s: Annotated[float, typer.Option("--dt-s", help="Step [s].")] = 600.0,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write the TOML here (default: print it); never overwrites.")
    ] = None,
) -> None:
    """Write a scenario of FLOORS x ROWS x COLS offices on a grid (walls to the four neighbours, floors
    above and below, facades on the grid's edges and the roof, seeded variation, occupancy by floor)."""
    from building.scenario import parse_scenario
    from building.scenario.generate import generate_building

    try:
        text = generate_building(floors, rows, cols, seed=seed, name=name, dt_s=dt_s, days=days)
        scn = parse_scenario(text, f"generated {floors}x{rows}x{cols}")  # valid for every command
    except (ValueError, ScenarioError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=1) from None
    if out is None:
        typer.echo(text, nl=not text.endswith("\n"))
        return
    try:
        with out.open("x", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as exc:
        typer.echo(f"error: {out}: cannot write: {exc.strerror or exc}", err=True)
        raise typer.Exit(code=1) from None
    typer.echo(
        f"{out}: {len(scn.zones)} zones, {len(scn.walls)} walls, {scn.n_steps} steps of {scn.dt_s:g} s"
    )
