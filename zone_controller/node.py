"""The zone node: one office's GPC controller as its own process on the Zenoh bus.

Start-up: open a session; get the scenario (a local file, or the plant's ``keys.scenario``
queryable, retried until a deadline); build ``ZoneLogic``; declare the subscribers (state, the
neighbours' plans, the zones' liveliness), the publishers, and last the liveliness token
``keys.alive(b, "zone", z)`` — the readiness signal.

Per ``State(k)`` (docs/protocol.md, "One step"): ``begin`` with the own and the neighbours'
temperatures, ``plan`` with the neighbours' previous plans shifted to k, publish ``Plan(k)``; wait for
each alive neighbour's ``Plan(k)`` up to a deadline (else its previous plan shifted, stale);
``command``; publish ``Command(k)`` (REAL_TIME, BLOCK, express).

A zone that (re)starts while the run is under way (its first ``State`` has k > 0) fetches the plant's
history since 0 and ``replay``s every past step, so it resumes with the controller state of an
uninterrupted run.

Threading: event-driven. The state and plan subscribers' callbacks run on Zenoh's own thread
(``bus.subscribe_callback``) and do the step there, under the node's lock: a ``State`` begins it and
publishes the plan, the last awaited neighbour plan (or a neighbour's token going away) commands it.
The main thread commands a step whose deadline passed, and does what blocks: a reset or a resync
(which queries the plant's history; the callbacks queue the states meanwhile). An exception in a
callback stops the node and is re-raised on the main thread. SIGINT/SIGTERM end the loop and the
``with`` block closes the session (no hang at exit).
Bad or foreign messages are dropped, counted (``DropCounter``) and logged once; the counts are logged,
published as telemetry and written to ``--stats`` at exit.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import signal
import threading
import time
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np
import typer
import zenoh

from building.errors import ScenarioError
from building.scenario import Scenario, load_scenario, parse_scenario
from building.scenario.series import compile_series, horizon_extra
from building.transport import bus
from building.transport.proc import peak_rss_mb, setup_logging, signals_to_interrupt, usage
from building.wire import keys
from building.wire.drops import DropCounter
from building.wire.messages import (
    History,
    MessageError,
    Plan,
    ScenarioReply,
    State,
    decode,
    try_decode,
)
from zone_controller.factory import ZoneController, make_zone_controller
from zone_controller.zone import NeighbourPlan

__all__ = ["ZoneError", "ZoneNode", "fetch_scenario", "zone_cmd"]

_replace = msgspec.structs.replace

TELEMETRY_EVERY = 100  # steps between two telemetry messages (best effort, DROP)
USAGE_EVERY = 32  # steps between two samples of the CPU used (a system call)


class ZoneError(RuntimeError):
    """The zone cannot run: no scenario, unknown zone, no history."""


class NodeCrash(RuntimeError):
    """A callback raised (a bug): the node stops with the traceback (never taken for a user error)."""


def fetch_scenario(session: zenoh.Session, building: str, timeout_s: float) -> Scenario:
    """Get the scenario from the plant's queryable; retry until ``timeout_s`` (declarations propagate
    asynchronously, so the plant's token is awaited first and an empty answer is retried).

    Raises
    ------
    ZoneError
        If no valid scenario arrives in time.
    """
    t_end = time.monotonic() + timeout_s
    try:
        bus.wait_for_liveliness(session, keys.all_alive(building, "plant"), 1, timeout_s)
    except TimeoutError as exc:
        raise ZoneError(f"no plant of building {building!r} came up: {exc}") from None
    last = "no reply"
    while time.monotonic() < t_end:
        rem = max(0.1, min(2.0, t_end - time.monotonic()))
        try:
            replies = bus.get_replies(session, keys.scenario(building), timeout_s=rem)
        except bus.BusError as exc:
            last = str(exc)
            continue
        for data in replies:
            try:
                rep = ScenarioReply.from_bytes(data)
                # the plant's file path, when it exists here, resolves a relative weather file in it
                here = rep.source and not rep.source.startswith("builtin:") and Path(rep.source).is_file()
                return parse_scenario(rep.toml, rep.source if here else f"zenoh:{keys.scenario(building)}")
            except (MessageError, ScenarioError) as exc:
                last = f"bad scenario reply: {exc}"
        if not replies:
            # the token is up but the queryable's declaration may still be on its way (it is
            # declared first, so this is rare): back off a little instead of spinning
            threading.Event().wait(0.05)
    raise ZoneError(f"no scenario from {keys.scenario(building)} after {timeout_s:g} s ({last})")


class ZoneNode:
    """One zone controller on an open session. Call ``declare()`` then ``loop()``.

    Event-driven (docs/protocol.md, "One step"): the state and plan callbacks run on Zenoh's thread
    and do the step there, under ``self._node`` (``bus.NodeLock``); ``loop()`` (the main thread)
    applies the deadline and handles what must block (a reset or a resync, which queries the plant).
    """

    def __init__(
        self,
        session: zenoh.Session,
        scn: Scenario,
        zone: str,
        building: str,
        *,
        deadline_s: float = 2.0,
        log: logging.Logger | None = None,
    ) -> None:
        if zone not in scn.zone_names:
            raise ZoneError(
                f"zone {zone!r} is not in scenario {scn.name} (zones: {', '.join(scn.zone_names)})"
            )
        self.s = session
        self.scn = scn
        self.zone = zone
        self.b = building
        self.deadline_s = deadline_s
        self.log = log or logging.getLogger(f"zone.{zone}")
        self.drops = DropCounter(self.log)
        self.names = scn.zone_names
        self.n_zones = len(self.names)
        self.i = scn.zone_index(zone)
        self.series = compile_series(scn, horizon_extra(scn))
        self.logic = self._new_logic()
        self.neighbours: tuple[str, ...] = tuple(self.logic.neighbours)
        self.nb_idx = np.array([scn.zone_index(n) for n in self.neighbours], dtype=int)
        self.nb_list = [int(j) for j in self.nb_idx]
        self.nb_npred = {n: scn.zones[scn.zone_index(n)].controller.n_pred for n in self.neighbours}
        self.n_fc = max(z.controller.n_pred for z in scn.zones)
        self.q: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()  # work for the main thread
        self._node = bus.NodeLock(self.q)  # the callbacks' and the main thread's shared state
        self._main_busy = False  # states go to the main thread (a reset or resync is under way)
        self.plans: dict[str, dict[int, NeighbourPlan]] = {n: {} for n in self.neighbours}
        self.alive_nb: set[str] = set()
        self.seen_nb: set[str] = set()
        self.plant_gone = False
        # plans received since the plant went away: the next run's first ones may come before this
        # zone sees that run's first State (kept apart from the books until it does)
        self._early: dict[str, dict[int, NeighbourPlan]] | None = None
        self._gone_n = 0  # how often the plant went away (a queued State of an earlier plant is old)
        self.run_id = 0  # the run of the last State begun
        self.last_k = -1  # the last step commanded
        self.k_cur = -1  # the last step begun
        self.waiting_k: int | None = None  # the step whose neighbour plans are awaited
        self.deadline = float("inf")  # perf_counter time when waiting_k is commanded regardless
        self.steps = 0
        self.msgs_in = 0
        self.msgs_out = 0
        self.stale_plans = 0
        self.resynced_at: list[int] = []
        # (steps done, CPU [s], context switches) at the first step and at the last one sampled
        self._use0: tuple[int, float, int] | None = None
        self._use1: tuple[int, float, int] | None = None
        self._decls: list[Any] = []

    def _new_logic(self) -> ZoneController:
        s = self.series
        return make_zone_controller(self.zone, self.scn, s.setpoint_c[:, self.i], s.occupancy[:, self.i])

    # ---------------------------------------------------------------------------------- setup
    def declare(self) -> None:
        s, b = self.s, self.b
        self.plan_pub = bus.declare_pub(s, keys.zone_plan(b, self.zone))
        self.cmd_pub = bus.declare_pub(s, keys.zone_command(b, self.zone), priority="real_time")
        self.tel_pub = bus.declare_pub(s, keys.zone_telemetry(b, self.zone), priority="data_low", block=False)
        on_zone = self._node.guard(self._cb_zone, worker=False)
        self._decls.append(bus.subscribe_liveliness(s, keys.all_alive(b, "zone"), on_zone))
        self._decls.append(
            bus.subscribe_liveliness(
                s, keys.all_alive(b, "plant"), self._node.guard(self._cb_plant, worker=False)
            )
        )
        for n in self.neighbours:
            self._decls.append(
                bus.subscribe_callback(s, keys.zone_plan(b, n), self._node.guard(self._cb_plan))
            )
        self._decls.append(bus.subscribe_callback(s, keys.plant_state(b), self._node.guard(self._cb_state)))
        self.token = bus.declare_alive(s, b, "zone", self.zone)  # last: "ready"

    # ---------------------------------------------------------------------------------- callbacks
    # (all under the node lock, see bus.NodeLock)
    def _cb_state(self, key: str, payload: bytes) -> None:
        """A State: begin its step here, or hand it to the main thread (a reset or resync)."""
        self.msgs_in += 1
        try:
            st = decode(State, payload, n_zones=self.n_zones, n_pred=self.logic.n_pred)
        except MessageError as exc:
            self.drops.drop("bad state", str(exc))
            return
        k, k_cur = st.k, self.k_cur
        if st.zones != self.names:
            self.drops.drop("foreign", f"state with zones {st.zones}")
            return
        if k <= k_cur and not self.plant_gone:
            self.drops.drop("late", f"state of step {k} after {k_cur}")
            return
        # a new run after the plant went away (reset) or a start in the middle of one (resync): work
        # for the main thread (an older state without a plant restart was dropped as late above)
        restarted = k_cur >= 0 and k != k_cur + 1 and self.plant_gone
        if self._main_busy or restarted or (k_cur < 0 and k > 0):
            self._main_busy = True  # this and the next states, in order, until the main thread is done
            self.q.put(("state", (st, self._gone_n)))
            return
        self._start_step(st)

    def _cb_plan(self, key: str, payload: bytes) -> None:
        """A neighbour's plan: store it; the last one awaited commands the step."""
        self.msgs_in += 1
        z = keys.zone_of(key)
        book = self.plans.get(z)  # type: ignore[arg-type]
        if book is None:
            self.drops.drop("foreign", f"plan on unexpected key {key}")
            return
        try:
            p = decode(Plan, payload, n_pred=self.nb_npred[z])  # type: ignore[index]
        except MessageError as exc:
            self.drops.drop("bad plan", str(exc))
            return
        k = p.k
        if self._early is not None and p.zone == z:  # the plant went away: keep it for a next run too
            self._early[z][k] = NeighbourPlan(k, p.t_room_c, p.t_pred_c)
            if k < self.k_cur:
                return  # not of the run under way
        if p.zone != z:
            self.drops.drop("foreign", f"plan of zone {p.zone!r} on key {key}")
        elif k < self.k_cur:
            self.drops.drop("late", f"plan of {z} for step {k} (now {self.k_cur})")
        elif k in book:
            self.drops.drop("duplicate", f"second plan of {z} for step {k}")
        else:
            book[k] = NeighbourPlan(k, p.t_room_c, p.t_pred_c)  # a tuple of floats: see NeighbourPlan
            if k == self.waiting_k:
                self._try_finish()

    def _cb_zone(self, key: str, state: bytes) -> None:
        z = keys.zone_of(key)
        if z in self.plans:
            self.seen_nb.add(z)
            if state == bus.ALIVE:
                self.alive_nb.add(z)
            else:
                self.alive_nb.discard(z)
                self._try_finish()  # no longer waiting for its plan

    def _cb_plant(self, key: str, state: bytes) -> None:
        if state == bus.GONE:
            self.log.info("plant is gone (%s); waiting for a plant (a new run resets this zone)", key)
            self.plant_gone = True
            self._gone_n += 1
            self._early = {n: {} for n in self.neighbours}

    def _newest_before(self, z: str, k: int) -> NeighbourPlan | None:
        """The newest plan of ``z`` from before step k (the controller shifts it on); None if none."""
        book = self.plans[z]
        p = book.get(k - 1)  # the usual case: the previous step's plan
        if p is not None:
            return p
        older = [kk for kk in book if kk < k]
        return book[max(older)] if older else None

    # ---------------------------------------------------------------------------------- steps
    def _start_step(self, st: State, fresh: bool = True) -> None:
        """Begin step k: solve with the neighbours' previous plans, publish this zone's plan.

        ``fresh``: the State came after the plant's latest disappearance (not a backlog of an earlier
        plant), so the plant is back."""
        if fresh and self._early is not None:  # the plant is back: what came meanwhile is of this run
            for n, early in self._early.items():
                self.plans[n].update(early)
            self._early = None
        if self.waiting_k is not None:  # a newer state while waiting: command the old step now
            self._finish_step()
        if fresh:
            self.plant_gone = False
        k = st.k
        self.k_cur = k
        self.run_id = st.run
        if self._use0 is None:
            self._use0 = (self.steps, *usage())
        logic = self.logic
        tr = st.t_room_c  # a tuple of floats
        t_nb = np.array([tr[j] for j in self.nb_list], dtype=float)
        logic.begin(k, tr[self.i], t_nb, np.array(st.t_out_forecast_c))
        mine = logic.plan({n: self._newest_before(n, k) for n in self.neighbours})
        plan = Plan(self.run_id, self.zone, k, mine.t_room_c, tuple(mine.t_pred_c.tolist()))
        self._node.put(self.plan_pub, plan.to_bytes())
        self.msgs_out += 1
        self.waiting_k = k
        self.deadline = time.perf_counter() + self.deadline_s
        self._try_finish()

    def _try_finish(self) -> None:
        """Command the awaited step once every alive neighbour's plan of it is in."""
        k = self.waiting_k
        if k is None:
            return
        for n in self.neighbours:
            if k not in self.plans[n] and (n in self.alive_nb or n not in self.seen_nb):
                return
        self._finish_step()

    def _finish_step(self) -> None:
        """Command the awaited step with the plans at hand (a missing one: its previous plan, stale)."""
        k = self.waiting_k
        assert k is not None
        self.waiting_k = None
        self.deadline = float("inf")
        plans: dict[str, NeighbourPlan | None] = {}
        for n in self.neighbours:
            p = self.plans[n].get(k)
            if p is None:
                p = self._newest_before(n, k)
                self.stale_plans += 1
            plans[n] = p
        c = self.logic.command(plans)
        self._node.put(self.cmd_pub, _replace(c, run=self.run_id).to_bytes())
        self.msgs_out += 1
        for book in self.plans.values():  # forget what is no longer needed (usually: step k−1)
            book.pop(k - 1, None)
            if len(book) > 1:
                for kk in [kk for kk in book if kk < k]:
                    del book[kk]
        self.last_k = k
        self.steps += 1
        if self.steps % USAGE_EVERY == 0:
            self._use1 = (self.steps, *usage())
        if self.steps % TELEMETRY_EVERY == 0:
            self.telemetry()

    # ---------------------------------------------------------------------------------- main thread
    def _main_state(self, st: State, gone_n: int) -> None:
        """A state the callbacks handed over (``gone_n``: the plant-gone count when it arrived): reset
        and/or resync as needed, then begin the step."""
        k = st.k
        with self._node.locked():
            if self.waiting_k is not None:
                self._finish_step()
            reset = self.k_cur >= 0 and k != self.k_cur + 1 and (self.plant_gone or k <= self.k_cur)
            if reset:
                self.log.info("new run or restarted plant (step %d after %d): resetting", k, self.k_cur)
                self.logic = self._new_logic()
                # only what the neighbours sent since the plant went away is of the new run
                self.plans = self._early or {n: {} for n in self.neighbours}
                self._early = None
                self.last_k = self.k_cur = -1
            resync = self.k_cur < 0 and k > 0
        if resync:  # outside the lock: it queries the plant (the callbacks only queue states meanwhile)
            self.resync(k)
        with self._node.locked():
            if not self._node.stopped:
                self._start_step(st, fresh=gone_n == self._gone_n)

    def resync(self, k: int) -> None:
        """Replay the plant's history of steps < k (restart in the middle of a run). Main thread."""
        t_end = time.monotonic() + max(5.0, 2 * self.deadline_s)
        hist: History | None = None
        while hist is None and time.monotonic() < t_end:
            try:
                replies = bus.get_replies(self.s, keys.history_selector(self.b, 0), timeout_s=2.0)
            except bus.BusError as exc:
                self.log.warning("history query failed: %s", exc)
                continue
            for data in replies:
                with self._node.lock:
                    hist = try_decode(History, data, self.drops, n_zones=len(self.names))
                    if hist is not None and hist.zones != self.names:
                        self.drops.drop("foreign", f"history of zones {hist.zones}")
                        hist = None
                if hist is not None:
                    break
        if hist is None:
            self.log.warning("no history from the plant: starting cold at step %d", k)
            return
        n = 0
        for row in hist.rows:
            if row.k >= k:
                break
            t = np.array(row.t_room_c)
            fc = np.array(row.t_out_forecast_c) if row.t_out_forecast_c else np.full(self.n_fc, row.t_out_c)
            tu = row.t_supply_c[self.i]
            # the command's v is the model input in every mode (v, or Tu minus any gains feed-forward)
            self.logic.replay(row.k, t[self.i], t[self.nb_idx], fc, row.v[self.i], tu)
            n += 1
        self.resynced_at.append(k)
        self.log.info("resynced from the plant's history: replayed %d steps before step %d", n, k)

    def loop(self) -> None:
        """Apply the deadline and serve the main thread's work until interrupted
        (KeyboardInterrupt from SIGINT/SIGTERM); re-raises an exception of a callback."""
        idle_s = min(1.0, self.deadline_s / 4)
        try:
            while True:
                rem = self.deadline - time.perf_counter()  # a racy read is fine: only a wake-up time
                try:
                    tag, item = self.q.get(timeout=min(idle_s, max(0.0, rem)))
                except queue.Empty:
                    with self._node.locked():
                        if self.waiting_k is not None and time.perf_counter() >= self.deadline:
                            self._finish_step()
                    continue
                if tag == "error":
                    raise NodeCrash(f"zone {self.zone}: a callback failed: {item!r}") from item
                self._main_state(*item)
                with self._node.lock:
                    if self.q.empty():  # the callbacks queue states under the lock: no race
                        self._main_busy = False
        finally:
            # a second Ctrl-C must not cut this short (the callbacks must stop before the stats)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            self._node.stop()

    def telemetry(self) -> None:
        self._node.put(self.tel_pub, json.dumps(self.stats()).encode())

    def stats(self) -> dict[str, Any]:
        return {
            "zone": self.zone,
            "building": self.b,
            "last_k": self.last_k,
            "steps": self.steps,
            "stale_plans": self.stale_plans,
            "resynced_at": self.resynced_at,
            "msgs_in": self.msgs_in,
            "msgs_out": self.msgs_out,
            "drops": self.drops.counts(),
            "peak_rss_mb": peak_rss_mb(),
            # CPU (all threads) and context switches over the steps between the first one and the
            # last sampled one (every USAGE_EVERY steps)
            "cpu_window": None
            if self._use0 is None or self._use1 is None
            else {
                "steps": self._use1[0] - self._use0[0],
                "cpu_s": self._use1[1] - self._use0[1],
                "ctx_switches": self._use1[2] - self._use0[2],
            },
        }


def run_zone(
    zone: str,
    cfg: zenoh.Config,
    *,
    building: str | None,
    scenario: str | None,
    deadline_s: float,
    scenario_timeout_s: float,
    stats_path: Path | None,
) -> dict[str, Any]:
    """Run one zone controller until SIGINT/SIGTERM; return its statistics."""
    log = logging.getLogger(f"zone.{zone}")
    keys.check_name(zone, "zone")
    scn = load_scenario(scenario) if scenario else None
    if scn is not None and zone not in scn.zone_names:  # before any connection attempt
        raise ZoneError(f"zone {zone!r} is not in scenario {scn.name} (zones: {', '.join(scn.zone_names)})")
    b = keys.check_name(building or (scn.name if scn else ""), "building") if (building or scn) else None
    if b is None:
        raise ZoneError("no building: give --building NAME (or ZONEMPC_BUILDING) or a scenario file")
    node: ZoneNode | None = None
    with bus.open_session(cfg) as session:
        try:
            if scn is None:
                log.info("getting the scenario of building %r from the plant", b)
                scn = fetch_scenario(session, b, scenario_timeout_s)
            node = ZoneNode(session, scn, zone, b, deadline_s=deadline_s, log=log)
            node.declare()
            log.info(
                "zone %s of %s ready (neighbours: %s); building %r",
                zone,
                scn.name,
                ", ".join(node.neighbours) or "none",
                b,
            )
            node.loop()
        except KeyboardInterrupt:
            pass
        finally:
            # a second Ctrl-C must not cut the clean-up short (the stats file, the session close)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            if node is not None:
                stats = node.stats()
                log.info(
                    "stopping after %d steps (last %d); stale plans %d; drops %s",
                    stats["steps"],
                    stats["last_k"],
                    stats["stale_plans"],
                    stats["drops"] or "none",
                )
                with contextlib.suppress(Exception):  # best effort at exit
                    node.telemetry()
                if stats_path is not None:
                    stats_path.parent.mkdir(parents=True, exist_ok=True)
                    stats_path.write_text(json.dumps(stats, indent=2) + "\n")
    return node.stats() if node is not None else {}


def zone_cmd(
    zone: Annotated[str, typer.Argument(help="Zone name (as in the scenario).", envvar="ZONEMPC_ZONE")],
    scenario: Annotated[
        str | None,
        typer.Argument(
            help="Scenario file or built-in name; default: ask the plant.", envvar="ZONEMPC_SCENARIO"
        ),
    ] = None,
    building: Annotated[
        str | None, typer.Option("--building", envvar=bus.ENV_BUILDING, help="Building name.")
    ] = None,
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Router endpoint(s) (env ZONEMPC_CONNECT).")
    ] = None,
    listen: Annotated[
        list[str] | None, typer.Option("--listen", help="Listen endpoint(s) (peer mode).")
    ] = None,
    deadline_s: Annotated[
        float, typer.Option("--deadline-s", help="How long to wait for a neighbour's plan (s).")
    ] = 2.0,
    scenario_timeout_s: Annotated[
        float, typer.Option("--scenario-timeout", help="How long to wait for the plant's scenario (s).")
    ] = 30.0,
    stats: Annotated[
        Path | None, typer.Option("--stats", help="Write drop counts etc. here at exit.")
    ] = None,
    zenoh_config: Annotated[
        Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file (env ZENOH_CONFIG).")
    ] = None,
    log_level: Annotated[str, typer.Option("--log-level")] = "INFO",
    nice: Annotated[
        int,
        typer.Option(
            "--nice",
            min=0,
            max=19,
            help="Lower this process's CPU priority by N (Unix nice; `zonempc run` gives 5 to the "
            "zones that are not hubs, so the hub everyone waits for runs first on a busy machine).",
        ),
    ] = 0,
) -> None:
    """Run one zone's GPC controller against a plant on the bus."""
    if nice:
        os.nice(nice)  # first, so that every thread started later inherits it
    setup_logging(f"zone.{zone}", log_level)
    signals_to_interrupt()
    log = logging.getLogger(f"zone.{zone}")
    if nice:
        log.info("CPU priority lowered by %d (nice)", nice)
    try:
        cfg = bus.node_config(connect, listen, zenoh_config, require_endpoint=True)
        if not bus.use_node_runtime(cfg):  # before the session: Zenoh reads it when it starts
            log.info("Zenoh thread pools: %s", os.environ.get(bus.ENV_RUNTIME) or "Zenoh's defaults (router)")
        run_zone(
            zone,
            cfg,
            building=building,
            scenario=scenario,
            deadline_s=deadline_s,
            scenario_timeout_s=scenario_timeout_s,
            stats_path=stats,
        )
    except (ScenarioError, ZoneError, bus.BusError, ValueError) as exc:
        log.error("%s", exc)
        raise typer.Exit(code=1) from None
    except KeyboardInterrupt:
        pass
