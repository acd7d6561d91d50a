"""``zonempc keys init BUILDING``: a building's certificate authority and one certificate per node
(building.transport.credentials), for secure deployments across hosts (docs/deployment.md).

Mount with ``keys_app`` (cli.py does).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

import typer

from building.errors import ScenarioError
from building.scenario import DEFAULT_SCENARIO, load_scenario
from building.transport.credentials import CredentialsError, init_keys
from orchestrator.cli_common import fail
from zone_controller.host import part_of

__all__ = ["keys_app"]

keys_app = typer.Typer(no_args_is_help=True, help="Credentials: a building's CA and node certificates.")


@keys_app.command("init")
def keys_init(
    building: Annotated[str, typer.Argument(help="Building name (the second chunk of every key).")],
    scenario: Annotated[
        str, typer.Option("--scenario", help="Scenario whose zones get a certificate each.")
    ] = DEFAULT_SCENARIO,
    zone: Annotated[
        list[str] | None,
        typer.Option("--zone", help="A zone (repeat; instead of the scenario's zones).", show_default=False),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Directory to write (default keys/BUILDING); must be new.")
    ] = None,
    host: Annotated[
        list[str] | None,
        typer.Option(
            "--host",
            help="Host name or IP address a listening node (the router) is reached at from other hosts "
            "(repeat); localhost and 127.0.0.1 are always in.",
            show_default=False,
        ),
    ] = None,
    days: Annotated[int, typer.Option("--days", min=1, help="Validity of the certificates.")] = 825,
    zone_host: Annotated[
        list[str] | None,
        typer.Option(
            "--zone-host",
            help="A zone host and the zones it runs, NAME=Z1,Z2,... or NAME=i/n (the zones of "
            "`zonempc zones --part i/n`) (repeat): a certificate zones-NAME that speaks for those zones "
            "only (`zonempc zones --host NAME`).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Make the CA (ca.pem, ca.key) and a certificate and key per node: plant, orchestrator, router,
    zone-<zone> for every zone and zones-<host> for every zone host. Key files are readable by their
    owner only."""
    try:
        zones = list(zone) if zone else list(load_scenario(scenario, weather=False).zone_names)
        directory = out if out is not None else Path("keys") / building
        hosts_of: dict[str, list[str]] = {}
        for item in zone_host or ():
            name, sep, members = item.partition("=")
            if not sep or not name or not members:
                raise ValueError(f"--zone-host must be NAME=Z1,Z2,... or NAME=i/n, got {item!r}")
            if re.fullmatch(r"\s*\d+\s*/\s*\d+\s*", members):  # a slice, as `zonempc zones --part i/n`
                hosts_of[name] = part_of(zones, members.replace(" ", ""))
            else:
                hosts_of[name] = [m.strip() for m in members.split(",") if m.strip()]
        creds = init_keys(directory, building, zones, hosts=list(host or ()), days=days, zone_hosts=hosts_of)
    except (ScenarioError, CredentialsError, ValueError, OSError) as exc:
        raise fail(str(exc)) from None
    typer.echo(
        f"credentials of building {creds.building!r} in {directory}: ca.pem, ca.key (keep it off the "
        f"nodes), and a certificate and key for plant, orchestrator, router, "
        f"{', '.join(['zone-' + z for z in creds.zones] + ['zones-' + h for h in creds.zone_hosts])}"
    )
