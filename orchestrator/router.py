"""A Zenoh router in a Python process: ``zonempc router`` and the router ``zonempc run`` embeds.

The nodes are clients of a router; ``zonempc run`` opens one inside the orchestrator (listening on a
free loopback port), docker-compose runs ``zonempc router --keys /keys --listen tls/0.0.0.0:7447`` as a
service. Without credentials it listens on loopback only (``--insecure`` lifts that).
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated

import typer
import zenoh

from building.transport import acl_audit, bus
from building.transport.credentials import Credentials

__all__ = ["router_cmd", "router_config", "serve_router"]

log = logging.getLogger("router")


def router_config(
    listen: list[str],
    zenoh_config: Path | None = None,
    *,
    creds: Credentials | None = None,
    insecure: bool = False,
    connect: list[str] | None = None,
) -> zenoh.Config:
    """Router-mode configuration listening on ``listen`` and linked to the routers at ``connect``
    (items may be comma-separated: a floor's router linked to the campus's core router); secure with
    ``creds`` (the ``router`` node's certificate), else loopback only unless ``insecure``."""
    eps = [e for item in listen for e in bus.split_endpoints(item)]
    con = [e for item in connect or () for e in bus.split_endpoints(item)]
    cfg = bus.make_config(mode="router", listen=eps, connect=con, config_file=zenoh_config)
    bus.apply_security(cfg, creds, "router", None, insecure=insecure)
    return cfg


def serve_router(cfg: zenoh.Config, stop: threading.Event | None = None) -> None:
    """Run a router until ``stop`` is set or SIGINT/SIGTERM."""
    stop = stop or threading.Event()
    with bus.open_session(cfg) as session:
        log.info("router %s listening on %s", session.info.zid(), cfg.get_json("listen/endpoints"))
        try:
            while not stop.wait(1.0):
                pass
        except KeyboardInterrupt:
            pass
    denied = acl_audit.denials()
    log.info("router stopped%s", "" if denied is None else f"; access control refused {denied or 'nothing'}")


def router_cmd(
    listen: Annotated[
        list[str] | None,
        typer.Option("--listen", help="Endpoint(s) to listen on (env ZONEMPC_LISTEN).", show_default=False),
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(
            "--connect",
            help="Other routers to link to, e.g. a campus's core router (repeat or comma-separate).",
            show_default=False,
        ),
    ] = None,
    zenoh_config: Annotated[
        Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file (env ZENOH_CONFIG).")
    ] = None,
    keys_dir: Annotated[
        Path | None,
        typer.Option(
            "--keys",
            help="The building's credentials (`zonempc keys init`; env ZONEMPC_KEYS): mutual TLS and "
            "access control, tls/ endpoints.",
            show_default=False,
        ),
    ] = None,
    insecure: Annotated[
        bool, typer.Option("--insecure", help="No credentials, and listening beyond loopback allowed.")
    ] = False,
) -> None:
    """Run a Zenoh router alone (default: listen on loopback port 7447: tls/ with --keys, else tcp/)."""
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s router[%(process)d] %(levelname)s %(message)s",
        stream=sys.stderr,
    )

    def on_term(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        creds = bus.load_credentials(keys_dir, insecure, count_refusals=True)  # logged at exit
        default = "tls/127.0.0.1:7447" if creds else "tcp/127.0.0.1:7447"
        eps = list(listen or ()) or list(bus.endpoints_from_env(bus.ENV_LISTEN)) or [default]
        serve_router(router_config(eps, zenoh_config, creds=creds, insecure=insecure, connect=connect))
    except bus.BusError as exc:
        log.error("%s", exc)
        raise typer.Exit(code=1) from None
