"""``zonempc run`` (the whole building, one OS process per node) and the single-node commands
``zonempc plant``, ``zonempc zone`` and ``zonempc router``.

``run`` opens a Zenoh router inside this process (listening on a free loopback port) unless
``--connect`` names an existing one, spawns the plant and one process per zone with ``subprocess``
(never fork after a session is open), waits for all their liveliness tokens, shows the progress from
the plant's ``State`` stream, waits for the plant to finish, stops the zones, computes the KPIs and
prints the KPI table. A child that dies or never comes up ends the run with a message naming it and
its log file; Ctrl-C stops everything (SIGINT to each process group, then SIGKILL).

Mount with ``register(app)`` (cli.py does).
"""

from __future__ import annotations

import json
import shutil
import signal
import tempfile
from pathlib import Path
from typing import Annotated

import typer

from building.errors import ScenarioError
from building.scenario import DEFAULT_SCENARIO, load_scenario
from building.transport import acl_audit, bus
from building.transport.credentials import init_keys
from building.wire import keys
from orchestrator.cli_common import Progress, claim_out, fail
from orchestrator.launch import (
    ENERGYPLUS_RSS_MB,
    RunError,
    available_mb,
    memory_problem,
    run_distributed,
    zone_hosts,
)
from orchestrator.router import router_cmd

__all__ = ["register", "run"]


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run(
    scenario: Annotated[
        str, typer.Argument(help="Scenario: a built-in name (see `zonempc scenarios`) or a TOML file.")
    ] = DEFAULT_SCENARIO,
    out: Annotated[
        Path | None, typer.Option("--out", help="Run directory (default runs/<scenario>-run-<time>).")
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option("--connect", help="Use this router instead of embedding one (env ZONEMPC_CONNECT)."),
    ] = None,
    building: Annotated[
        str | None,
        typer.Option("--building", envvar=bus.ENV_BUILDING, help="Building name (default: scenario)."),
    ] = None,
    deadline_s: Annotated[float, typer.Option("--deadline-s", help="Per-step deadline (s).")] = 2.0,
    realtime: Annotated[bool, typer.Option("--realtime", help="Step on a wall clock.")] = False,
    speed: Annotated[float, typer.Option("--speed", help="Realtime: period = dt_s / speed.")] = 1.0,
    wait_s: Annotated[
        float | None,
        typer.Option(
            "--wait",
            help="How long the nodes may take to come up (s); default 60, or 1.5 s per zone above 40 zones.",
            show_default=False,
        ),
    ] = None,
    keep_going: Annotated[
        bool, typer.Option("--keep-going", help="A zone that dies is held in failsafe instead of aborting.")
    ] = False,
    zenoh_config: Annotated[
        Path | None,
        typer.Option(
            "--zenoh-config",
            help="Zenoh JSON5 config of the orchestrator's router. The nodes it starts read ZENOH_CONFIG "
            "from the environment they inherit.",
        ),
    ] = None,
    report: Annotated[bool, typer.Option(help="Write the PNG/HTML report into the run directory.")] = True,
    zones_per_process: Annotated[
        int,
        typer.Option(
            "--zones-per-process",
            min=1,
            help="Zones per zone-host process (1: one process per zone).",
        ),
    ] = 1,
    ignore_memory: Annotated[
        bool,
        typer.Option(
            "--ignore-memory",
            help="Start even when one process per zone needs more memory than this machine has available.",
        ),
    ] = False,
    keys_dir: Annotated[
        Path | None,
        typer.Option(
            "--keys",
            help="The building's credentials (`zonempc keys init`; env ZONEMPC_KEYS). Default: made for "
            "this run (secure either way).",
            show_default=False,
        ),
    ] = None,
    insecure: Annotated[
        bool, typer.Option("--insecure", help="Plain TCP on loopback: no certificates, no access control.")
    ] = False,
    models: Annotated[
        Path | None,
        typer.Option(
            "--models", help="Identified zone models (a file `zonempc identify` wrote) for the controllers."
        ),
    ] = None,
) -> None:
    """Run the building distributed: a router, the plant and one process per zone over Zenoh.

    Secure by default: mutual TLS with certificates made for the run (or the building's, ``--keys``)
    and access control on every link."""
    from orchestrator.kpi import kpi_table
    from orchestrator.results import controller_meta, finish_run

    try:
        scn = load_scenario(scenario)
        if models is not None:
            from orchestrator.identify import apply_models

            scn = apply_models(scn, models)
        creds = bus.load_credentials(keys_dir, insecure)
        b = keys.check_name(building or (creds.building if creds else scn.name), "building")
    except (ScenarioError, ValueError, bus.BusError) as exc:
        raise fail(str(exc)) from None
    if speed <= 0 or deadline_s <= 0:
        raise fail("--speed and --deadline-s must be > 0")
    avail = available_mb()
    extra = ENERGYPLUS_RSS_MB if scn.plant_engine == "energyplus" else 0.0
    problem = (
        None
        if ignore_memory
        else memory_problem(len(scn.zones), avail, zones_per_process=zones_per_process, extra_mb=extra)
    )
    if problem is not None:
        raise fail(f"{scn.name}: {problem}")
    conn = list(connect or ()) or list(bus.endpoints_from_env(bus.ENV_CONNECT))
    try:
        if creds is not None and creds.building != b:
            raise bus.BusError(
                f"{creds.directory}: the credentials are for building {creds.building!r}, not {b!r}"
                f" (give --building {creds.building})"
            )
    except bus.BusError as exc:
        raise fail(str(exc)) from None
    if creds is None and conn and not insecure:
        raise fail(
            "--connect to an existing router needs the building's credentials (--keys DIR) or --insecure"
        )
    out = claim_out(out, scn, "run")
    signal.signal(signal.SIGTERM, _raise_interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    made = None
    if creds is None and not insecure:  # credentials for this run only, removed at its end
        made = Path(tempfile.mkdtemp(prefix="zonempc-keys-"))
        creds = init_keys(
            made / "keys", b, scn.zone_names, zone_hosts=zone_hosts(scn.zone_names, zones_per_process)
        )
    if creds is not None:
        acl_audit.install()  # the embedded router counts what its access control refuses (drops.json)
    try:
        meta = run_distributed(
            scn,
            out,
            building=b,
            connect=conn,
            deadline_s=deadline_s,
            realtime=realtime,
            speed=speed,
            wait_s=wait_s if wait_s is not None else max(60.0, 1.5 * len(scn.zones)),
            keep_going=keep_going,
            zenoh_config=zenoh_config,
            make_progress=lambda: Progress(scn.n_steps, f"run {scn.name}"),
            creds=creds,
            zones_per_process=zones_per_process,
        )
    except KeyboardInterrupt:
        msg = f"\ninterrupted: every node stopped; logs in {out / 'logs'}"
        if _steps_on_disk(out):  # the plant wrote the steps done: give them their KPIs
            try:
                meta = {"command": "run", **controller_meta(scn), "interrupted": True, "finished": False}
                finish_run(out, scn, meta)
                msg += f"; the steps done (with kpis.json) are in {out}"
            except (OSError, ValueError) as exc:
                msg += f"; the partial time series is in {out} ({exc})"
        typer.echo(msg, err=True)
        raise typer.Exit(code=130) from None
    except (RunError, bus.BusError) as exc:
        msg = f"{exc}\nevery other node was stopped; logs in {out / 'logs'}"
        n = _steps_on_disk(out)
        if n:
            msg += f"\nthe {n} steps done are in {out / 'timeseries.csv'} (`zonempc report {out}`: KPIs)"
        raise fail(msg) from None
    finally:
        if made is not None:
            shutil.rmtree(made, ignore_errors=True)
    kpis = finish_run(out, scn, meta)
    typer.echo(kpi_table(kpis))
    p = meta["plant"]
    rate = p.get("steps_per_s")
    typer.echo(
        f"{p.get('steps_done', '?')} steps in {p.get('wall_s', float('nan')):.2f} s"
        f" ({rate:,.0f} steps/s, {meta['mode']}); nodes up in {meta['startup_s']:.2f} s; results in {out}"
        if rate
        else f"results in {out}"
    )
    bad = {k: v for k, v in p.get("failsafe_steps", {}).items() if v}
    if bad:
        typer.echo(f"failsafe steps: {bad}", err=True)
    refused = refusal_summary(out / "drops.json")
    if refused is not None:
        typer.echo(refused, err=True)
    if report:
        from orchestrator.cli_compare import report_or_warn

        html = report_or_warn(out)
        if html is not None:
            typer.echo(f"report: {html}")


def refusal_summary(drops_file: Path) -> str | None:
    """One line on what the nodes' access control refused in a run (``drops.json`` ``access_denied``):
    how many messages, and by which certificates at which nodes; None when nothing was (or nothing
    could be counted)."""
    try:
        denied = json.loads(drops_file.read_text()).get("access_denied") or {}
    except (OSError, ValueError, AttributeError):
        return None
    parts = []
    for node, by_subject in denied.items():
        for subject, whats in by_subject.items():
            parts.append((node, subject, sum(whats.values())))
    total = sum(n for *_, n in parts)
    if not total:
        return None
    where = ", ".join(f"{n} from {subject} at {node}" for node, subject, n in parts if n)
    return f"access control refused {total} messages or TLS handshakes: {where} (drops.json access_denied)"


def _steps_on_disk(out: Path) -> int:
    """Whole rows of the run's timeseries.csv (the plant appends them as it goes; 0 if none)."""
    try:
        with (out / "timeseries.csv").open("rb") as fh:
            return max(0, sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 20), b"")) - 1)
    except OSError:
        return 0


def register(app: typer.Typer) -> None:
    """Mount ``run``, ``plant``, ``zone`` and ``router`` on the ``zonempc`` app."""
    from plant_sim.node import plant_cmd
    from zone_controller.node import zone_cmd
    from zone_controller.zones import zones_cmd

    app.command("run")(run)
    app.command("plant")(plant_cmd)
    app.command("zone")(zone_cmd)
    app.command("zones")(zones_cmd)
    app.command("router")(router_cmd)
