"""``python -m zone_controller ZONE``: one zone controller node (same options as ``zonempc zone``)."""

from __future__ import annotations

import typer

from zone_controller.node import zone_cmd

app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
app.command(help=zone_cmd.__doc__)(zone_cmd)

if __name__ == "__main__":
    app()
