"""The plant node: the simulated building as its own process on the Zenoh bus.

Per step k (docs/protocol.md, "One step"): publish ``State(k)`` (room temperatures in scenario order,
the outdoor forecast over the longest horizon), wait for the ``Command(k)`` of every alive zone up to
a deadline, hold the last command of a zone that missed it (recorded as ``failsafe``), integrate the
coupled model over [t_k, t_k+1) exactly as ``orchestrator.simulate`` does (same inputs, same order),
record, go on. It also serves the scenario (``keys.scenario``) and the recorded history
(``keys.plant_history``, ``?since=k``) and watches the zones' liveliness tokens.

Lockstep by default (the next step starts as soon as every command is in); ``realtime=True`` runs the
same exchange on a wall clock with period ``dt_s / speed`` (the period is then the deadline).

Threading: the commands (the hot path) arrive on one ``FifoChannel`` subscriber (``zone/*/command``)
that the main thread drains with ``recv()``: no Python callback and no thread hand-off per message.
The rare events (liveliness, queries) go through callbacks into a ``queue.SimpleQueue``, each followed
by a session-local wake sample on that channel (``bus.Waker``), which also serves the deadline (a
daemon alarm thread). Everything else (decoding, queries, the loop) runs on the main thread.

At the end the node writes into ``out``: ``timeseries.csv`` (building.timeseries), ``scenario.toml``,
``drops.json`` (dropped messages by reason) and ``plant.json`` (run statistics). KPIs are the
orchestrator's business (plant_sim imports only ``building``).
"""

from __future__ import annotations

import json
import logging
import os
import queue
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
import zenoh

from building import bus, keys
from building.errors import ScenarioError
from building.messages import Command, DropCounter, History, HistoryRow, ScenarioReply, State, try_decode
from building.proc import peak_rss_mb, setup_logging, signals_to_interrupt
from building.profiles import compile_series, forecast_window, horizon_extra
from building.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from building.thermal import network_from_scenario
from building.timeseries import COMMAND_FIELDS, Recorder, put_command
from plant_sim.thermal import CoupledPlant

__all__ = ["PlantError", "PlantOptions", "PlantResult", "plant_cmd", "run_plant"]

log = logging.getLogger("plant")


WAKE_ZONE = "~wake"  # not a valid zone name: no zone publishes zone/~wake/command
CMD_CHANNEL_SIZE = 8192  # commands buffered in the channel (when full, Zenoh applies back-pressure)


class _WakingQueue:
    """The event queue of the callbacks: ``put`` enqueues, then wakes the main thread's ``recv()``."""

    def __init__(self, q: queue.SimpleQueue[Any], waker: bus.Waker) -> None:
        self._q = q
        self._waker = waker

    def put(self, item: Any) -> None:
        self._q.put(item)
        self._waker.wake()

    put_nowait = put


class PlantError(RuntimeError):
    """The plant cannot run: zones never came up, bad configuration."""


@dataclass
class PlantOptions:
    """Run configuration of the plant node (not part of the protocol)."""

    building: str
    out: Path | None = None
    deadline_s: float = 2.0  # lockstep: how long to wait for a step's commands [s]
    realtime: bool = False
    speed: float = 1.0  # realtime: period = dt_s / speed
    wait_zones_s: float = 60.0  # how long to wait for every zone's token before step 0 [s]
    plant_id: str = "sim"
    max_steps: int | None = None  # stop early (tests, benchmarks)


@dataclass
class PlantResult:
    recorder: Recorder
    drops: dict[str, int]
    stats: dict[str, Any] = field(default_factory=dict)


class _Plant:
    """State of one run; the methods run on the main thread only."""

    def __init__(self, session: zenoh.Session, scn: Scenario, opts: PlantOptions) -> None:
        self.s = session
        self.scn = scn
        self.opts = opts
        b = opts.building
        self.b = b
        self.names = scn.zone_names
        self.nz = len(self.names)
        self.idx = {z: i for i, z in enumerate(self.names)}
        self.series = compile_series(scn, horizon_extra(scn))
        self.plant = CoupledPlant(
            network_from_scenario(scn), scn.dt_s, np.array([z.t_init_c for z in scn.zones])
        )
        self.n_steps = scn.n_steps if opts.max_steps is None else min(scn.n_steps, opts.max_steps)
        self.n_fc = max(z.controller.n_pred for z in scn.zones)
        self.rec = Recorder(self.names, self.n_steps, scn.dt_s)
        self.fc_hist = np.full((self.n_steps, self.n_fc), np.nan)
        self.drops = DropCounter(log)
        self.q: queue.SimpleQueue[tuple[str, str, Any]] = queue.SimpleQueue()  # C-level hand-off
        self.alive: set[str] = set()
        self.last_cmd: list[Command | None] = [None] * self.nz
        self.failsafe_steps = dict.fromkeys(self.names, 0)
        self.in_failsafe = dict.fromkeys(self.names, False)
        self.k_open: int | None = None  # the step whose commands are being collected
        self.got: dict[str, Command] = {}
        self.required: set[str] = set()
        self.k_next = 0  # the next step to publish (for "late" vs "future")
        self.msgs_in = 0
        self.msgs_out = 0
        src = scn.source if scn.source.startswith("builtin:") else str(Path(scn.source).resolve())
        self.scenario_reply = ScenarioReply(scn.name, scn.text, src).to_bytes()
        self._decls: list[Any] = []

    # ---------------------------------------------------------------------------------- setup
    def declare(self) -> None:
        s, b = self.s, self.b
        self.cmd_ch = s.declare_subscriber(keys.all_commands(b), zenoh.handlers.FifoChannel(CMD_CHANNEL_SIZE))
        self.waker = bus.Waker(s, keys.all_commands(b).replace("/*/", f"/{WAKE_ZONE}/"))
        q = _WakingQueue(self.q, self.waker)
        self._decls.append(self.cmd_ch)
        self._decls.append(
            bus.subscribe_liveliness_queue(s, keys.all_alive(b, "zone"), q, "alive", drops=self.drops)  # type: ignore[arg-type]
        )
        for tag, key in (("q-scenario", keys.scenario(b)), ("q-history", keys.plant_history(b))):
            self._decls.append(
                s.declare_queryable(key, lambda query, tag=tag: q.put((tag, "", query)), complete=True)
            )
        self.state_pub = bus.declare_pub(s, keys.plant_state(b))
        self.token = bus.declare_alive(s, b, "plant", self.opts.plant_id)  # last: "ready"

    # ---------------------------------------------------------------------------------- events
    def handle(self, item: tuple[str, str, Any]) -> None:
        tag, key, payload = item
        if tag == "cmd":
            self.msgs_in += 1
            self._on_command(key, payload)
        elif tag == "alive":
            z = keys.zone_of(key)
            if z is None or z not in self.idx:
                self.drops.log_once(f"unknown zone token {key}", f"ignoring token of unknown zone: {key}")
                return
            if payload == bus.ALIVE:
                if z not in self.alive:
                    log.info("zone %s is alive", z)
                self.alive.add(z)
            else:
                log.info("zone %s is gone%s", z, "" if self.k_open is None else f" (step {self.k_open})")
                self.alive.discard(z)
                self.required.discard(z)
        elif tag == "q-scenario":
            with payload:
                payload.reply(keys.scenario(self.b), self.scenario_reply)
        elif tag == "q-history":
            self._on_history(payload)

    def _on_command(self, key: str, payload: bytes) -> None:
        cmd = try_decode(Command, payload, self.drops)
        if cmd is None:
            return
        z = keys.zone_of(key)
        if z is None or cmd.zone != z or z not in self.idx:
            self.drops.drop("foreign", f"command of zone {cmd.zone!r} on key {key}")
            return
        if self.k_open is None or cmd.k < self.k_open:
            if cmd.k < self.k_next:
                self.drops.drop("late", f"command of {z} for step {cmd.k}, already closed")
            else:
                self.drops.drop("foreign", f"command of {z} for future step {cmd.k}")
            return
        if cmd.k > self.k_open:
            self.drops.drop("foreign", f"command of {z} for future step {cmd.k} (open: {self.k_open})")
            return
        if z in self.got:
            self.drops.drop("duplicate", f"second command of {z} for step {cmd.k}")
            return
        self.got[z] = cmd

    def _on_history(self, query: Any) -> None:
        with query:
            try:
                since = keys.parse_since(query.parameters)
            except ValueError as exc:
                query.reply_err(str(exc))
                return
            rec, n_done = self.rec, self.rec.n_done
            rows = tuple(
                HistoryRow(
                    k=k,
                    t_room_c=rec.num["t_room_c"][k],
                    t_out_c=float(rec.t_out_c[k]),
                    t_supply_c=rec.num["t_supply_c"][k],
                    v=rec.num["v"][k],
                    mode=rec.text["mode"][k],
                    t_out_forecast_c=self.fc_hist[k],
                )
                for k in range(min(since, n_done), n_done)
            )
            query.reply(keys.plant_history(self.b), History(self.names, rows).to_bytes())

    def pump_until(self, deadline: float, done: Any = None) -> None:
        """Handle events until ``deadline`` (perf_counter) or until ``done()`` is true."""
        q, handle, on_command, ch = self.q, self.handle, self._on_command, self.cmd_ch
        wake_key, put_kind, now = self.waker.key, zenoh.SampleKind.PUT, time.perf_counter
        self.waker.arm(deadline)
        while True:
            while True:  # the events the callbacks enqueued (each also sent a wake sample)
                try:
                    item = q.get_nowait()
                except queue.Empty:
                    break
                handle(item)
            if done is not None and done():
                return
            if deadline - now() <= 0:
                return
            sample = ch.recv()  # a command, or a wake (event or deadline); Ctrl-C is checked
            key = str(sample.key_expr)
            if key == wake_key or sample.kind != put_kind:
                continue
            self.msgs_in += 1
            on_command(key, sample.payload.to_bytes())

    def _step_complete(self) -> bool:
        return self.required <= self.got.keys()

    # ---------------------------------------------------------------------------------- run
    def wait_for_zones(self) -> None:
        t_end = time.perf_counter() + self.opts.wait_zones_s
        want = set(self.names)
        self.pump_until(t_end, lambda: want <= self.alive)
        if not want <= self.alive:
            missing = sorted(want - self.alive)
            raise PlantError(
                f"zones not alive after {self.opts.wait_zones_s:g} s: {', '.join(missing)} "
                f"(alive: {', '.join(sorted(self.alive)) or 'none'}); "
                f"are the zone controllers running and connected to the same router and building "
                f"{self.b!r}?"
            )

    def run(self) -> None:
        scn, series, plant, rec, names, nz = self.scn, self.series, self.plant, self.rec, self.names, self.nz
        cols = {f: np.empty(nz) for f in COMMAND_FIELDS}
        t_supply = cols["t_supply_c"]
        failsafe = np.zeros(nz)
        modes = [""] * nz
        qps = [""] * nz
        period = scn.dt_s / self.opts.speed if self.opts.realtime else 0.0
        t0 = time.perf_counter()
        self.t_start = t0
        for k in range(self.n_steps):
            if self.opts.realtime:
                self.pump_until(t0 + k * period)
            t_room = plant.t_room_c.copy()
            fc = forecast_window(series, scn, k, self.n_fc)
            self.fc_hist[k] = fc
            self.got = {}
            self.required = self.alive & set(names)
            self.k_open = k
            self.k_next = k + 1
            self.state_pub.put(
                State(k=k, t_s=k * scn.dt_s, zones=names, t_room_c=t_room, t_out_forecast_c=fc).to_bytes()
            )
            self.msgs_out += 1
            now = time.perf_counter()
            deadline = (t0 + (k + 1) * period) if self.opts.realtime else now + self.opts.deadline_s
            got, required = self.got, self.required
            self.pump_until(deadline, self._step_complete)
            self.k_open = None
            for zi, z in enumerate(names):
                c = got.get(z)
                if c is not None:
                    self.last_cmd[zi] = c
                    failsafe[zi] = 0.0
                    modes[zi] = c.mode
                    qps[zi] = c.qp_status
                    if self.in_failsafe[z]:
                        log.info("zone %s back at step %d (mode %s)", z, k, c.mode)
                        self.in_failsafe[z] = False
                else:
                    c = self.last_cmd[zi]
                    failsafe[zi] = 1.0
                    modes[zi] = "failsafe"
                    qps[zi] = "held"
                    self.failsafe_steps[z] += 1
                    if not self.in_failsafe[z]:
                        why = "missed the deadline" if z in required else "is not alive"
                        log.warning("zone %s %s at step %d: holding its last command (failsafe)", z, why, k)
                        self.in_failsafe[z] = True
                if c is None:  # never commanded: neutral supply air (no heat into the room)
                    for f in COMMAND_FIELDS:
                        cols[f][zi] = 0.0
                    t_supply[zi] = t_room[zi]
                    cols["v"][zi] = t_room[zi]
                    cols["v_min"][zi] = cols["v_max"][zi] = t_room[zi]
                else:
                    put_command(cols, zi, c)
                    if z not in got:  # held, not computed this step
                        cols["compute_s"][zi] = 0.0
            rec.record(
                k,
                float(series.t_out_c[k]),
                {
                    "t_room_c": t_room,
                    "setpoint_c": series.setpoint_c[k],
                    "occupancy": series.occupancy[k],
                    "failsafe": failsafe,
                    **cols,
                },
                modes,
                qps,
            )
            plant.step(t_supply, float(series.t_out_c[k]), series.gains_w[k], series.facade_ua_w_per_k[k])
        self.wall_s = time.perf_counter() - t0

    def write(self, out: Path, interrupted: bool) -> dict[str, Any]:
        out.mkdir(parents=True, exist_ok=True)
        self.rec.write_csv(out / "timeseries.csv")
        if self.scn.text:
            (out / "scenario.toml").write_text(self.scn.text)
        drops = self.drops.counts()
        (out / "drops.json").write_text(json.dumps({"plant": drops}, indent=2) + "\n")
        stats = self.stats(interrupted)
        (out / "plant.json").write_text(json.dumps(stats, indent=2) + "\n")
        return stats

    def stats(self, interrupted: bool) -> dict[str, Any]:
        wall = getattr(self, "wall_s", time.perf_counter() - getattr(self, "t_start", time.perf_counter()))
        n = self.rec.n_done
        return {
            "building": self.b,
            "scenario": self.scn.name,
            "mode": "realtime" if self.opts.realtime else "lockstep",
            "speed": self.opts.speed if self.opts.realtime else None,
            "steps_done": n,
            "n_steps": self.n_steps,
            "interrupted": interrupted,
            "wall_s": wall,
            "steps_per_s": n / wall if wall > 0 else None,
            "failsafe_steps": self.failsafe_steps,
            "messages_in": self.msgs_in,
            "messages_out": self.msgs_out,
            "drops": self.drops.counts(),
            "peak_rss_mb": peak_rss_mb(),
        }


def run_plant(scn: Scenario, cfg: zenoh.Config, opts: PlantOptions) -> PlantResult:
    """Open a session, serve ``scn`` and run it to the end (or to ``KeyboardInterrupt``).

    Writes the run files into ``opts.out`` when given, also after an interrupt (then re-raised).

    Raises
    ------
    PlantError
        If the zones do not all come up within ``opts.wait_zones_s``.
    building.bus.BusError
        If the session cannot be opened.
    """
    keys.check_name(opts.building, "building")
    with bus.open_session(cfg) as session:
        p = _Plant(session, scn, opts)
        p.declare()
        log.info(
            "plant %s serving %s (%d zones, %d steps) on building %r; waiting for zones",
            opts.plant_id,
            scn.name,
            p.nz,
            p.n_steps,
            opts.building,
        )
        interrupted = False
        try:
            p.wait_for_zones()
            log.info("all zones alive; stepping (%s)", "realtime" if opts.realtime else "lockstep")
            p.run()
        except KeyboardInterrupt:
            interrupted = True
            log.warning("interrupted at step %d", p.rec.n_done)
        finally:
            # a second Ctrl-C must not cut the writing of the results short
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            p.waker.close()
            stats = p.write(opts.out, interrupted) if opts.out is not None else p.stats(interrupted)
        log.info(
            "done: %d steps in %.3f s (%s steps/s); drops %s; failsafe steps %s",
            stats["steps_done"],
            stats["wall_s"],
            f"{stats['steps_per_s']:.0f}" if stats["steps_per_s"] else "-",
            stats["drops"] or "none",
            {z: n for z, n in stats["failsafe_steps"].items() if n} or "none",
        )
        if interrupted:
            raise KeyboardInterrupt
        return PlantResult(p.rec, p.drops.counts(), stats)


def plant_cmd(
    scenario: Annotated[
        str, typer.Argument(help="Scenario: a built-in name or a TOML file.", envvar="ZONEMPC_SCENARIO")
    ] = DEFAULT_SCENARIO,
    building: Annotated[
        str | None,
        typer.Option("--building", envvar=bus.ENV_BUILDING, help="Building name (default: the scenario's)."),
    ] = None,
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Router endpoint(s) (env ZONEMPC_CONNECT).")
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option("--listen", help="Listen endpoint(s): embeds a router (env ZONEMPC_LISTEN)."),
    ] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Write timeseries.csv etc. here.")] = None,
    deadline_s: Annotated[float, typer.Option("--deadline-s", help="Lockstep command deadline (s).")] = 2.0,
    realtime: Annotated[bool, typer.Option("--realtime", help="Step on a wall clock.")] = False,
    speed: Annotated[float, typer.Option("--speed", help="Realtime: period = dt_s / speed.")] = 1.0,
    wait_zones_s: Annotated[
        float, typer.Option("--wait-zones", help="How long to wait for every zone's token (s).")
    ] = 60.0,
    max_steps: Annotated[int | None, typer.Option("--max-steps", help="Stop after this many steps.")] = None,
    zenoh_config: Annotated[
        Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file (env ZENOH_CONFIG).")
    ] = None,
    log_level: Annotated[str, typer.Option("--log-level")] = "INFO",
    mode: Annotated[
        str | None,
        typer.Option(
            "--mode",
            help="Zenoh mode (client, peer, router); default: router with --listen, else client.",
        ),
    ] = None,
) -> None:
    """Run the simulated building (plant) node: publish states, collect commands, integrate."""
    setup_logging("plant", log_level)
    signals_to_interrupt()
    try:
        scn = load_scenario(scenario)
        b = keys.check_name(building or scn.name, "building")
        if speed <= 0 or deadline_s <= 0:
            raise PlantError("--speed and --deadline-s must be > 0")
        if not (connect or listen or zenoh_config or os.environ.get(bus.ENV_ZENOH_CONFIG)) and not (
            bus.endpoints_from_env(bus.ENV_CONNECT) or bus.endpoints_from_env(bus.ENV_LISTEN)
        ):
            listen = ["tcp/127.0.0.1:7447"]  # standalone: embed a router on the default port
        cfg = bus.node_config(
            connect, listen, zenoh_config, default_mode="router", listen_mode="router", mode=mode
        )
        opts = PlantOptions(b, out, deadline_s, realtime, speed, wait_zones_s, max_steps=max_steps)
        run_plant(scn, cfg, opts)
    except (ScenarioError, PlantError, bus.BusError, ValueError) as exc:
        log.error("%s", exc)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt:
        raise typer.Exit(code=130) from None
