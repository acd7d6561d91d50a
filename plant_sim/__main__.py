"""``python -m plant_sim``: the plant node (same options as ``zonempc plant``)."""

from __future__ import annotations

import typer

from plant_sim.node import plant_cmd

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
app.command(help=plant_cmd.__doc__)(plant_cmd)

if __name__ == "__main__":
    app()
