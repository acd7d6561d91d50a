"""The plant node: the simulated building as its own process on the bus.

``PlantNode`` is the plant's state machine, written against ``building.transport.base.Bus``: the
process runs it on Zenoh (``run_plant``, via ``building.transport.zenohbus.ZenohBus``), the unit tests
on the in-memory bus. Per step k (docs/protocol.md, "One step"): publish ``State(k)`` (room
temperatures in scenario order, the outdoor forecast over the longest horizon, the run id), collect
the ``Command(k)`` of every alive zone up to a deadline, hold the last command of a zone that missed
it (recorded as ``failsafe``), integrate the coupled model over [t_k, t_k+1) — all of it
``plant_sim.lockstep.Lockstep``, the same object ``orchestrator.simulate`` runs — record, go on. It
also serves the scenario (``keys.scenario``) and the recorded history (``keys.plant_history``,
``?since=k``) and watches the zones' liveliness tokens. It subscribes to ``zone/*/command`` (a
command of a zone it does not know is rejected and counted) and declares each of its zones' command
keys on its own (``Bus.subscribe(exact=...)``): secure, Zenoh's access control then takes its cached
verdict on every command instead of looking the rules up (docs/performance.md, "Security's cost").

Each ``PlantNode`` is one run, with its own run id (``new_run_id``) on every ``State`` and
``History``; a command of another run is dropped (``"other run"``).

Lockstep by default (the step closes as soon as every awaited command is in, inside the callback of
the last one: no thread hand-off); ``realtime=True`` runs the same exchange on a wall clock with
period ``dt_s / speed`` (the period is then the deadline). Deadlines are applied by ``tick()``,
which the main loop (or a test) calls at ``next_deadline()`` on an injectable clock. A callback that
raised stops the run and is re-raised on the main thread (``NodeCrash``).

Into ``out`` the node writes ``timeseries.csv`` (plant_sim.timeseries) as the run goes: the header
and ``scenario.toml`` before the first step, then the steps appended as they are recorded (flushed
every ``FLUSH_EVERY_S``: a time check per step, and the main loop's check every 0.25 s when the
steps pause), so a killed plant loses at most the steps of its last 0.75 s. At the end: the last
rows, ``drops.json`` (dropped messages by reason) and ``plant.json`` (run statistics). KPIs are the
orchestrator's business (plant_sim imports only ``building``).
"""

from __future__ import annotations

import collections
import itertools
import json
import logging
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Final

import numpy as np
import typer
import zenoh

from building.errors import ScenarioError
from building.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from building.transport import acl_audit, bus
from building.transport.base import ALIVE, Bus, Clock, Query
from building.transport.proc import peak_rss_mb, setup_logging, signals_to_interrupt, usage
from building.transport.zenohbus import NodeCrash, ZenohBus
from building.wire import keys
from building.wire.drops import DropCounter
from building.wire.messages import (
    Command,
    History,
    HistoryRow,
    MessageError,
    ScenarioReply,
    State,
    decode,
    new_run_id,
)
from plant_sim.engine import EngineError
from plant_sim.lockstep import Lockstep
from plant_sim.rundir import claim_dir
from plant_sim.timeseries import Recorder

__all__ = ["NodeCrash", "PlantError", "PlantNode", "PlantOptions", "PlantResult", "plant_cmd", "run_plant"]

log = logging.getLogger("plant")

# The history the plant keeps and serves (docs/protocol.md, "Queryables"): the last ``history_steps``
# steps. A restarted GPC zone's controller state is rebuilt exactly by its last n_pred + 2 rows (the
# CARIMA past: one or two steps of y, Δu, Δv; u_prev, t_supply_prev; the eq. 11 hold of up to n_pred
# steps), a PID zone's by its last row (velocity form: the integral is the applied output). The
# default keeps twice the longest horizon plus a margin, at least HISTORY_MIN_STEPS.
HISTORY_MIN_STEPS: Final = 256
HISTORY_REPLY_ROWS: Final = 256  # rows per history reply at most (a zone asks again from where it got)
HISTORY_REPLY_BYTES: Final = 1 << 20  # ... and fewer for a large building: about 1 MiB per reply
# Queries (scenario, history) are answered from a token bucket: QUERY_BURST at once, QUERY_RATE per
# second after that; a query beyond it gets the error "busy" at once (counted: "query flood"), so a
# flood of queries cannot starve the lockstep. A restarted zone's resync needs a query per
# history_reply_rows steps of its gap, and retries every 50 ms when told "busy".
QUERY_BURST: Final = 32
QUERY_RATE: Final = 16.0  # [1/s]


def default_history_steps(scn: Scenario) -> int:
    """The steps of history a plant keeps by default: max(HISTORY_MIN_STEPS, 2 · n_pred + 16)."""
    return max(HISTORY_MIN_STEPS, 2 * max(z.controller.n_pred for z in scn.zones) + 16)


# a kept step: k, t_room_c, t_out_c, t_supply_c, v, mode, the forecast of State(k)
_Row = tuple[int, np.ndarray, float, np.ndarray, np.ndarray, tuple[str, ...], np.ndarray]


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
    history_steps: int | None = None  # steps of history kept and served (None: default_history_steps)
    history_reply_rows: int = HISTORY_REPLY_ROWS  # rows per history reply at most


@dataclass
class PlantResult:
    recorder: Recorder
    drops: dict[str, int]
    stats: dict[str, Any] = field(default_factory=dict)


class PlantNode:
    """The state machine of one plant run on a ``Bus``: ``declare()``, ``announce()``, wait for
    ``zones_up``, ``start()``, then the bus calls the ``on_*`` handlers and the main loop calls
    ``tick()`` at ``next_deadline()`` until ``finished`` (``building.transport.base.Ticking``).

    Parameters
    ----------
    bus : building.transport.base.Bus
    scn : Scenario
    opts : PlantOptions
    clock : callable
        Time source of the deadlines and the run's wall time [s] (default ``time.perf_counter``).
    wake : callable, optional
        Called when the main loop should look again (the run is finished).
    run_id : int, optional
        This run's id (default ``new_run_id()``).
    """

    def __init__(
        self,
        bus: Bus,
        scn: Scenario,
        opts: PlantOptions,
        *,
        clock: Clock = time.perf_counter,
        wake: Callable[[], None] | None = None,
        run_id: int | None = None,
    ) -> None:
        self.bus = bus
        self.scn = scn
        self.opts = opts
        self.clock = clock
        self._wake = wake or _nothing
        self.b = opts.building
        self.names = scn.zone_names
        self.nz = len(self.names)
        self.idx = {z: i for i, z in enumerate(self.names)}
        self.n_steps = scn.n_steps if opts.max_steps is None else min(scn.n_steps, opts.max_steps)
        self.lockstep = Lockstep(scn, n_steps=self.n_steps, log=log)  # the plant's side of every step
        self.rec = self.lockstep.rec
        self.run_id = new_run_id() if run_id is None else run_id  # on every State and History
        self.drops = DropCounter(log)
        # the last history_steps steps: (k, t_room_c, t_out_c, t_supply_c, v, mode, forecast)
        self.history_steps = opts.history_steps or default_history_steps(scn)
        n_fc = self.lockstep.n_forecast
        row_bytes = 9 * (3 * self.nz + n_fc + 2) + 8 * self.nz  # msgpack floats; short mode strings
        self.history_reply_rows = max(1, min(opts.history_reply_rows, HISTORY_REPLY_BYTES // row_bytes))
        self._history: collections.deque[_Row] = collections.deque(maxlen=self.history_steps)
        self._fc_open: np.ndarray | None = None  # the forecast of the open step's State
        self.zones_up = False  # every zone's token is up
        self.finished = False  # the last step is closed
        self.alive: set[str] = set()
        self.k_open: int | None = None  # the step whose commands are being collected
        self.deadline = float("inf")  # clock time when k_open is closed regardless
        self.got: dict[str, Command] = {}
        self.required: set[str] = set()
        self.k_next = 0  # the next step to publish (for "late" vs "future")
        self.msgs_in = 0
        self.msgs_out = 0
        self.rejected: dict[str, int] = {}  # messages of each zone rejected while the open step was open
        self.rejected_total = dict.fromkeys(self.names, 0)
        self.queries = 0
        self._bucket = float(QUERY_BURST)  # tokens left (QUERY_BURST at most)
        self._bucket_t: float | None = None  # clock time of the last refill
        self._history_cache: tuple[int, int, int, bytes] | None = None  # (first k, n kept, start, reply)
        self.period_s = scn.dt_s / opts.speed if opts.realtime else 0.0
        self.t_start: float | None = None
        self.wall_s: float | None = None
        self.cpu_run_s: float | None = None
        self.ctx_run: int | None = None
        self.scenario_reply = ScenarioReply(scn.name, scn.text).to_bytes()

    # ---------------------------------------------------------------------------------- setup
    def declare(self) -> None:
        """Declare the publisher, the queryables and the subscribers (the token comes last)."""
        bus, b = self.bus, self.b
        self.state_pub = bus.publisher(keys.plant_state(b))
        bus.serve(keys.scenario(b), self.on_scenario_query)
        bus.serve(keys.plant_history(b), self.on_history_query)
        bus.watch(keys.all_alive(b, "zone"), self.on_zone)
        # every zone's key declared on its own: the access control's verdict on a command is cached
        exact = [keys.zone_command(b, z) for z in self.names]
        bus.subscribe(keys.all_commands(b), self.on_command, exact=exact)

    def announce(self) -> None:
        """Declare the liveliness token: "ready" (after ``declare``)."""
        self.token = self.bus.declare_token(keys.alive(self.b, "plant", self.opts.plant_id))

    # ---------------------------------------------------------------------------------- callbacks
    def _reject(self, key: str, reason: str, detail: str) -> None:
        """Drop a message on a command key: counted by reason (``drops``) and, when the key names a
        zone of the scenario, against that zone (``rejected`` column of the step, ``rejected_total``)."""
        self.drops.drop(reason, detail)
        z = keys.zone_of(key)
        if z is not None and z in self.idx:
            self.rejected[z] = self.rejected.get(z, 0) + 1
            self.rejected_total[z] += 1

    def on_command(self, key: str, payload: bytes) -> None:
        """A zone's command: keep it for the open step; the last one awaited closes the step."""
        self.msgs_in += 1
        try:
            cmd = decode(Command, payload)
        except MessageError as exc:
            self._reject(key, "bad command", str(exc))
            return
        if cmd.run != self.run_id:
            self._reject(
                key, "other run", f"command of {cmd.zone} for run {cmd.run} (this run: {self.run_id})"
            )
            return
        z = keys.zone_of(key)
        if z is None or cmd.zone != z or z not in self.idx:
            self._reject(key, "foreign", f"command of zone {cmd.zone!r} on key {key}")
            return
        if self.k_open is None or cmd.k < self.k_open:
            if cmd.k < self.k_next:
                self._reject(key, "late", f"command of {z} for step {cmd.k}, already closed")
            else:
                self._reject(key, "foreign", f"command of {z} for future step {cmd.k}")
            return
        if cmd.k > self.k_open:
            self._reject(key, "foreign", f"command of {z} for future step {cmd.k} (open: {self.k_open})")
            return
        if z in self.got:
            self._reject(key, "duplicate", f"second command of {z} for step {cmd.k}")
            return
        self.got[z] = cmd
        if not self.opts.realtime and self.required <= self.got.keys():
            self._next_step()

    def on_zone(self, key: str, state: bytes) -> None:
        """A zone's token came or went; one gone is no longer waited for (it is held: failsafe)."""
        z = keys.zone_of(key)
        if z is None or z not in self.idx:
            self.drops.log_once(f"unknown zone token {key}", f"ignoring token of unknown zone: {key}")
            return
        if state == ALIVE:
            if z not in self.alive:
                log.info("zone %s is alive", z)
            self.alive.add(z)
            # no wake-up for the main loop here: it sees zones_up within its poll (0.25 s), and that
            # pause matters — a zone's token at the plant does not mean its neighbours know its
            # subscribers yet (declarations propagate asynchronously, zenoh-notes §7.9): starting at
            # once lost a neighbour's Plan(0) now and then (central stale at step 0, in about 1 of
            # 5 runs of benchmarks/distributed_step.py on a loaded machine); zones now also re-send
            # a plan when a neighbour's token comes after it (ZoneNode._resend_plan), the pause stays
            if len(self.alive) == self.nz:
                self.zones_up = True
            return
        log.info("zone %s is gone%s", z, "" if self.k_open is None else f" (step {self.k_open})")
        self.alive.discard(z)
        self.required.discard(z)
        if not self.opts.realtime and self.k_open is not None and self.required <= self.got.keys():
            self._next_step()

    def _admit_query(self, query: Query) -> bool:
        """Take a token from the query bucket (``QUERY_BURST``, ``QUERY_RATE``); none left: answer
        "busy" at once, count it and return False."""
        self.queries += 1
        now = self.clock()
        if self._bucket_t is not None:
            self._bucket = min(float(QUERY_BURST), self._bucket + (now - self._bucket_t) * QUERY_RATE)
        self._bucket_t = now
        if self._bucket < 1.0:
            self.drops.drop("query flood", f"query on {query.key} answered 'busy' (over {QUERY_RATE:g}/s)")
            query.reply_err("busy: too many queries, ask again later")
            return False
        self._bucket -= 1.0
        return True

    def on_scenario_query(self, query: Query) -> None:
        if self._admit_query(query):
            query.reply(self.scenario_reply)

    def on_history_query(self, query: Query) -> None:
        """The kept steps ``k >= since`` of this run, oldest first, at most ``history_reply_rows`` of
        them (a restarted zone's resync asks again from the row after the last it got). The encoded
        answer is kept until the next step is recorded: asking the same again costs no encoding."""
        if not self._admit_query(query):
            return
        try:
            since = keys.parse_since(query.parameters)
        except ValueError as exc:
            query.reply_err(str(exc))
            return
        hist = self._history
        first = hist[0][0] if hist else 0
        start = 0 if not hist else min(max(0, since - first), len(hist))
        cached = self._history_cache
        if cached is not None and cached[:3] == (first, len(hist), start):
            query.reply(cached[3])
            return
        rows = tuple(
            HistoryRow(
                k, tuple(t.tolist()), t_out, tuple(tu.tolist()), tuple(v.tolist()), mode, tuple(fc.tolist())
            )
            for k, t, t_out, tu, v, mode, fc in itertools.islice(hist, start, start + self.history_reply_rows)
        )
        reply = History(self.run_id, self.names, rows).to_bytes()
        self._history_cache = (first, len(hist), start, reply)
        query.reply(reply)

    def _keep_history(self, k: int, fc: np.ndarray | None) -> None:
        """Keep step k (just recorded; ``fc``: its State's forecast) in the history window; the oldest
        kept step goes."""
        rec = self.rec
        assert fc is not None
        self._history.append(
            (
                k,
                rec.num["t_room_c"][k].copy(),
                float(rec.t_out_c[k]),
                rec.num["t_supply_c"][k].copy(),
                rec.num["v"][k].copy(),
                tuple(rec.text["mode"][k]),
                fc,
            )
        )

    # ---------------------------------------------------------------------------------- steps
    def start(self) -> None:
        """Open step 0 (publish ``State(0)``); every zone alive now is awaited."""
        self.t_start = self.clock()
        self._t_sched = self.t_start  # the real-time schedule's origin (shifted when late)
        self.cpu_start, self.ctx_start = usage()
        if self.n_steps == 0:
            self.wall_s, self.cpu_run_s, self.ctx_run = 0.0, 0.0, 0
            self.finished = True
            self._wake()
        else:
            self._open_step(0)

    def _open_step(self, k: int) -> None:
        """Publish State(k) and start collecting its commands."""
        k_open, t_room, fc = self.lockstep.open()
        assert k_open == k
        self._fc_open = fc.copy()  # the forecast of State(k), for the history
        self.got = {}
        self.required = self.alive & set(self.names)
        self.k_open = k
        self.k_next = k + 1
        st = State(self.run_id, k, k * self.scn.dt_s, self.names, tuple(t_room.tolist()), tuple(fc.tolist()))
        self.state_pub.put(st.to_bytes())
        self.msgs_out += 1
        if self.opts.realtime:
            due = self._t_sched + (k + 1) * self.period_s
            late = self.clock() + 0.5 * self.period_s - due
            if late > 0:  # behind the wall clock: shift the schedule rather than rush steps through
                self._t_sched += late
                due += late
            self.deadline = due
        else:
            self.deadline = self.clock() + self.opts.deadline_s

    def _next_step(self) -> None:
        """Close the open step, open the next one (or finish the run after the last), record."""
        k = self.k_open
        assert k is not None
        self.k_open = None
        self.lockstep.close(self.got, self.required, self.rejected)
        self.rejected = {}
        fc = self._fc_open
        if k + 1 < self.n_steps:
            self._open_step(k + 1)
        self.lockstep.record()  # after the next State is out: off the lockstep's critical path
        self._keep_history(k, fc)
        if k + 1 >= self.n_steps:
            self.deadline = float("inf")
            self.wall_s = self.clock() - (self.t_start if self.t_start is not None else 0.0)
            cpu, ctx = usage()
            self.cpu_run_s, self.ctx_run = cpu - self.cpu_start, ctx - self.ctx_start
            self.finished = True
            self._wake()

    # ---------------------------------------------------------------------------------- deadlines
    def next_deadline(self) -> float:
        """The clock time when the open step is closed regardless (``inf``: no step open)."""
        return self.deadline

    def tick(self) -> None:
        """Close the open step if its deadline passed (in real time: the period ended) and open the next."""
        if self.k_open is not None and self.clock() >= self.deadline:
            self._next_step()

    # ---------------------------------------------------------------------------------- results
    def open_out(self, out: Path) -> None:
        """Start the run's files in ``out`` (created if missing): ``scenario.toml`` (unless there) and
        ``timeseries.csv``, which must not exist; the steps are then appended as they are recorded.

        Raises PlantError when the directory or the file cannot be created.
        """
        ts = out / "timeseries.csv"
        try:
            out.mkdir(parents=True, exist_ok=True)
            if self.scn.text and not (out / "scenario.toml").exists():
                (out / "scenario.toml").write_text(self.scn.text)
            self.rec.stream_csv(ts)
        except FileExistsError:
            raise PlantError(f"{ts} exists: a run never writes over another run's time series") from None
        except OSError as exc:
            raise PlantError(f"--out {out}: cannot write the run's files: {exc}") from None

    def write(self, out: Path, interrupted: bool) -> dict[str, Any]:
        """The last rows of the time series (all of it unless ``open_out`` streamed it), drops.json and
        plant.json; returns the statistics."""
        out.mkdir(parents=True, exist_ok=True)
        if self.rec.streaming is not None:
            self.rec.close_csv()
        else:
            self.rec.write_csv(out / "timeseries.csv")
        if self.scn.text and not (out / "scenario.toml").exists():
            (out / "scenario.toml").write_text(self.scn.text)
        drops = self.drops.counts()
        (out / "drops.json").write_text(json.dumps({"plant": drops}, indent=2) + "\n")
        stats = self.stats(interrupted)
        (out / "plant.json").write_text(json.dumps(stats, indent=2) + "\n")
        return stats

    def stats(self, interrupted: bool = False) -> dict[str, Any]:
        wall = self.wall_s
        if wall is None:
            wall = 0.0 if self.t_start is None else self.clock() - self.t_start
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
            # CPU of the stepping loop, all threads (None when it did not finish)
            "cpu_run_s": self.cpu_run_s,
            "ctx_switches_run": self.ctx_run,
            "run": self.run_id,
            "failsafe_steps": self.lockstep.failsafe_steps,
            # defence at the receiver: commands clipped to the supply limits, messages on a zone's
            # command key rejected (by zone; every reason is in drops), queries answered "busy"
            "clipped_steps": self.lockstep.clipped_steps,
            "rejected_messages": self.rejected_total,
            "queries": self.queries,
            "messages_in": self.msgs_in,
            "messages_out": self.msgs_out,
            "drops": self.drops.counts(),
            # refused by the access control here, by certificate (None: not counted, insecure)
            "access_denied": acl_audit.denials(),
            "peak_rss_mb": peak_rss_mb(),
            "engine": self.lockstep.engine_stats or {"engine": self.scn.plant_engine},
        }


def _nothing() -> None:
    pass


def run_plant(scn: Scenario, cfg: zenoh.Config, opts: PlantOptions) -> PlantResult:
    """Open a session, serve ``scn`` and run it to the end (or to ``KeyboardInterrupt``).

    Writes the run files into ``opts.out`` when given (``PlantNode.open_out``: the steps as they are
    recorded), also after an interrupt (then re-raised).

    Raises
    ------
    PlantError
        If the zones do not all come up within ``opts.wait_zones_s``, or ``opts.out`` cannot be
        written (or already holds a ``timeseries.csv``).
    building.transport.bus.BusError
        If the session cannot be opened.
    NodeCrash
        When a callback raised (a bug), with its traceback.
    """
    keys.check_name(opts.building, "building")
    with bus.open_session(cfg) as session:
        zb = ZenohBus(session, "plant")
        p = PlantNode(zb, scn, opts, wake=zb.wake)
        if opts.out is not None:
            p.open_out(opts.out)
        p.declare()
        p.announce()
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
            if not zb.serve_until(p, lambda: p.zones_up, t_end=time.perf_counter() + opts.wait_zones_s):
                with zb.locked():
                    alive = set(p.alive)
                missing = sorted(set(p.names) - alive)
                raise PlantError(
                    f"zones not alive after {opts.wait_zones_s:g} s: {', '.join(missing)} "
                    f"(alive: {', '.join(sorted(alive)) or 'none'}); "
                    f"are the zone controllers running and connected to the same router and building "
                    f"{opts.building!r}?"
                )
            log.info("all zones alive; stepping (%s)", "realtime" if opts.realtime else "lockstep")
            with zb.locked():
                p.start()

            def finished() -> bool:  # the main loop's check, at least every 0.25 s
                if p.rec.streaming is not None:
                    with zb.locked():  # rows recorded before a wait on a deadline go out too
                        p.rec.flush_csv_if_due()
                return p.finished

            zb.serve_until(p, finished)
        except NodeCrash as exc:
            if isinstance(exc.__cause__, EngineError):  # EnergyPlus failed or hung: a one-line cause
                raise PlantError(str(exc.__cause__)) from None
            raise
        except KeyboardInterrupt:
            interrupted = True
            log.warning("interrupted at step %d", p.rec.n_done)
        finally:
            # a second Ctrl-C must not cut the writing of the results short; the callbacks stop
            # before the results are read
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            zb.stop()
            p.lockstep.finish()  # the engine ends (EnergyPlus: its worker); its statistics go into plant.json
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
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Write timeseries.csv etc. here (a new or empty directory)."),
    ] = None,
    out_exists_ok: Annotated[
        bool,
        typer.Option(
            "--out-exists-ok",
            hidden=True,
            help="--out may hold other files (zonempc run prepares it); timeseries.csv must not exist.",
        ),
    ] = False,
    deadline_s: Annotated[float, typer.Option("--deadline-s", help="Lockstep command deadline (s).")] = 2.0,
    realtime: Annotated[bool, typer.Option("--realtime", help="Step on a wall clock.")] = False,
    speed: Annotated[float, typer.Option("--speed", help="Realtime: period = dt_s / speed.")] = 1.0,
    wait_zones_s: Annotated[
        float, typer.Option("--wait-zones", help="How long to wait for every zone's token (s).")
    ] = 60.0,
    max_steps: Annotated[int | None, typer.Option("--max-steps", help="Stop after this many steps.")] = None,
    history_steps: Annotated[
        int | None,
        typer.Option(
            "--history-steps",
            min=1,
            help="Steps of history kept and served to restarted zones (default: max(256, 2 n_pred + 16)).",
        ),
    ] = None,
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
    """Run the simulated building (plant) node: publish states, collect commands, integrate."""
    setup_logging("plant", log_level)
    signals_to_interrupt()
    try:
        scn = load_scenario(scenario)
        creds = bus.load_credentials(keys_dir, insecure, count_refusals=True)  # in plant.json
        b = keys.check_name(building or (creds.building if creds else scn.name), "building")
        if speed <= 0 or deadline_s <= 0:
            raise PlantError("--speed and --deadline-s must be > 0")
        if out is not None and not out_exists_ok:
            claim_dir(out)  # before the session: a used or unwritable --out is a one-line error
        if not (connect or listen or zenoh_config or os.environ.get(bus.ENV_ZENOH_CONFIG)) and not (
            bus.endpoints_from_env(bus.ENV_CONNECT) or bus.endpoints_from_env(bus.ENV_LISTEN)
        ):
            # standalone: embed a router on the default port, loopback only
            listen = ["tls/127.0.0.1:7447" if creds else "tcp/127.0.0.1:7447"]
        cfg = bus.node_config(
            connect, listen, zenoh_config, default_mode="router", listen_mode="router", mode=mode
        )
        if creds is not None and bus.config_mode(cfg) == "router":
            # each node's access control judges a relayed message by the relay's certificate, so
            # zones that are the plant's clients would drop each other's plans relayed by it
            raise PlantError(
                "a secure plant cannot be its zones' router (--listen, or no --connect): run "
                "`zonempc router --keys DIR` and give the plant and the zones --connect to it"
            )
        bus.apply_security(cfg, creds, "plant", b, insecure=insecure)
        # before the session: Zenoh reads it when it starts
        many = len(scn.zones) > bus.PLANT_SINGLE_WORKER_MAX_ZONES
        if not bus.use_node_runtime(cfg, long=many):
            why = f"more than {bus.PLANT_SINGLE_WORKER_MAX_ZONES} zones" if many else "router"
            log.info("Zenoh thread pools: %s", os.environ.get(bus.ENV_RUNTIME) or f"Zenoh's defaults ({why})")
        opts = PlantOptions(b, out, deadline_s, realtime, speed, wait_zones_s, max_steps=max_steps)
        opts.history_steps = history_steps
        run_plant(scn, cfg, opts)
    except (ScenarioError, PlantError, EngineError, bus.BusError, ValueError) as exc:
        log.error("%s", exc)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt:
        raise typer.Exit(code=130) from None
