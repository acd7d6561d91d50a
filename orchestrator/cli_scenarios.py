"""``zonempc scenarios``: list the built-in scenarios, print one as TOML.

Mounted by ``orchestrator/cli.py`` with ``app.add_typer(scenarios_app, name="scenarios")``.
"""

from __future__ import annotations

import tomllib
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
