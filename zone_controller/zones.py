"""``zonempc zones`` / ``python -m zone_controller.zones``: a zone host, many zone controllers in one
process (``zone_controller.host``), with the options of ``zonempc zone``.

Which zones: the names given, ``--all`` of the scenario's, or ``--part i/n`` of them (the i-th of n
contiguous slices, in scenario order). Secure (``--keys``): the host speaks with the certificate of
zone host ``--host NAME`` (``zones-NAME``), which the building's credentials must have for exactly
these zones (``zonempc keys init ... --zone-host NAME=Z1,Z2,...``, or made by ``zonempc run
--zones-per-process``).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Annotated

import typer

from building.errors import ScenarioError
from building.transport import bus
from building.transport.credentials import host_node
from building.transport.proc import setup_logging, signals_to_interrupt
from zone_controller.host import run_zones
from zone_controller.node import (
    BuildingOpt,
    ConnectOpt,
    DeadlineOpt,
    InsecureOpt,
    KeysOpt,
    ListenOpt,
    LogLevelOpt,
    ScenarioTimeoutOpt,
    ZenohConfigOpt,
    ZoneError,
)

__all__ = ["zones_cmd"]


def zones_cmd(
    zones: Annotated[list[str] | None, typer.Argument(help="Zone names (or --all / --part).")] = None,
    all_zones: Annotated[bool, typer.Option("--all", help="Every zone of the scenario.")] = False,
    part: Annotated[
        str | None, typer.Option("--part", help="The i-th of n slices of the zones, e.g. 2/4.")
    ] = None,
    host: Annotated[
        str | None,
        typer.Option("--host", help="This host's name (its certificate: zones-NAME). Default: from --part."),
    ] = None,
    scenario: Annotated[
        str | None,
        typer.Option("--scenario", help="Scenario file or built-in name; default: ask the plant."),
    ] = None,
    building: BuildingOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    deadline_s: DeadlineOpt = 2.0,
    scenario_timeout_s: ScenarioTimeoutOpt = 30.0,
    stats_dir: Annotated[
        Path | None, typer.Option("--stats-dir", help="Write zone-<z>.json per zone here at exit.")
    ] = None,
    zenoh_config: ZenohConfigOpt = None,
    log_level: LogLevelOpt = "INFO",
    keys_dir: KeysOpt = None,
    insecure: InsecureOpt = False,
    nice: Annotated[int, typer.Option("--nice", min=0, max=19, help="Lower the CPU priority by N.")] = 0,
) -> None:
    """Run several zones' controllers in one process (a zone host)."""
    if nice:
        os.nice(nice)
    setup_logging("zones", log_level)
    signals_to_interrupt()
    log = logging.getLogger("zones")
    try:
        if sum((bool(zones), all_zones, part is not None)) != 1:
            raise ZoneError("give the zones: names, --all or --part i/n (one of them)")
        name = host or (part.replace("/", "-of-") if part is not None else "all")
        creds = bus.load_credentials(keys_dir, insecure, count_refusals=True)  # in --stats-dir
        if creds is not None and building is None:
            building = creds.building
            if name not in creds.zone_hosts:
                raise ZoneError(
                    f"{creds.directory}: no zone host {name!r} in the credentials"
                    f" (zone hosts: {', '.join(creds.zone_hosts) or 'none'}; see --host)"
                )
        cfg = bus.node_config(connect, listen, zenoh_config, require_endpoint=True)
        bus.apply_security(cfg, creds, host_node(name), building, insecure=insecure)
        bus.use_node_runtime(cfg, bursts=True)  # Zenoh's pools: one State publishes several plans
        run_zones(
            zones or None,
            cfg,
            building=building,
            scenario=scenario,
            part=part,
            deadline_s=deadline_s,
            scenario_timeout_s=scenario_timeout_s,
            stats_dir=stats_dir,
            allowed=creds.zone_hosts[name] if creds is not None else None,
        )
    except (ScenarioError, ZoneError, bus.BusError, ValueError) as exc:
        log.error("%s", exc)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command(help=zones_cmd.__doc__)(zones_cmd)
    app()
