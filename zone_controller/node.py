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

Threading: Zenoh callbacks only enqueue ``(tag, key, payload)``; decoding and the logic run on the
main thread. SIGINT/SIGTERM end the loop and the ``with`` block closes the session (no hang at exit).
Bad or foreign messages are dropped, counted (``DropCounter``) and logged once; the counts are logged,
published as telemetry and written to ``--stats`` at exit.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import signal
import threading
import time
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
import zenoh

from building import bus, keys
from building.errors import ScenarioError
from building.messages import (
    Command,
    DropCounter,
    History,
    MessageError,
    Plan,
    ScenarioReply,
    State,
    try_decode,
)
from building.proc import peak_rss_mb, setup_logging, signals_to_interrupt
from building.profiles import compile_series, horizon_extra
from building.scenario import Scenario, load_scenario, parse_scenario
from zone_controller.factory import ZoneController, make_zone_controller
from zone_controller.zone import NeighbourPlan

__all__ = ["ZoneError", "ZoneNode", "fetch_scenario", "zone_cmd"]

TELEMETRY_EVERY = 100  # steps between two telemetry messages (best effort, DROP)


def subscribe_direct(
    session: zenoh.Session, key: str, q: queue.SimpleQueue[Any], tag: str
) -> zenoh.Subscriber[None]:
    """Like ``bus.subscribe_queue`` but the callback runs on Zenoh's own receive thread
    (``indirect=False``): one thread hand-off less per message on the lockstep path. Safe because
    the callback only enqueues (``put_nowait`` into an unbounded queue: never blocks, no Zenoh call).
    """
    put = q.put_nowait
    put_kind = zenoh.SampleKind.PUT

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.kind == put_kind:
            put((tag, str(sample.key_expr), sample.payload.to_bytes()))

    return session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))


class ZoneError(RuntimeError):
    """The zone cannot run: no scenario, unknown zone, no history."""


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
    """One zone controller on an open session. Call ``declare()`` then ``loop()``."""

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
        self.i = scn.zone_index(zone)
        self.series = compile_series(scn, horizon_extra(scn))
        self.logic = self._new_logic()
        self.neighbours: tuple[str, ...] = tuple(self.logic.neighbours)
        self.nb_idx = np.array([scn.zone_index(n) for n in self.neighbours], dtype=int)
        self.nb_npred = {n: scn.zones[scn.zone_index(n)].controller.n_pred for n in self.neighbours}
        self.n_fc = max(z.controller.n_pred for z in scn.zones)
        self.q: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()  # C-level hand-off
        self.plans: dict[str, dict[int, NeighbourPlan]] = {n: {} for n in self.neighbours}
        self.alive_nb: set[str] = set()
        self.seen_nb: set[str] = set()
        self.plant_gone = False
        self.last_k = -1
        self.k_cur = -1
        self.pending: list[tuple[str, str, bytes]] = []
        self.steps = 0
        self.msgs_in = 0
        self.msgs_out = 0
        self.stale_plans = 0
        self.resynced_at: list[int] = []
        self._decls: list[Any] = []

    def _new_logic(self) -> ZoneController:
        s = self.series
        return make_zone_controller(self.zone, self.scn, s.setpoint_c[:, self.i], s.occupancy[:, self.i])

    # ---------------------------------------------------------------------------------- setup
    def declare(self) -> None:
        s, b, q, d = self.s, self.b, self.q, self.drops
        self._decls.append(subscribe_direct(s, keys.plant_state(b), q, "state"))
        for n in self.neighbours:
            self._decls.append(subscribe_direct(s, keys.zone_plan(b, n), q, "plan"))
        self._decls.append(bus.subscribe_liveliness_queue(s, keys.all_alive(b, "zone"), q, "alive", drops=d))
        self._decls.append(bus.subscribe_liveliness_queue(s, keys.all_alive(b, "plant"), q, "plant", drops=d))
        self.plan_pub = bus.declare_pub(s, keys.zone_plan(b, self.zone))
        self.cmd_pub = bus.declare_pub(s, keys.zone_command(b, self.zone), priority="real_time")
        self.tel_pub = bus.declare_pub(s, keys.zone_telemetry(b, self.zone), priority="data_low", block=False)
        self.token = bus.declare_alive(s, b, "zone", self.zone)  # last: "ready"

    # ---------------------------------------------------------------------------------- events
    def _next(self, timeout: float | None) -> tuple[str, str, bytes] | None:
        if self.pending:
            return self.pending.pop(0)
        try:
            item = self.q.get(timeout=timeout)
        except queue.Empty:
            return None
        self.msgs_in += 1
        return item

    def _on_plan(self, key: str, payload: bytes) -> None:
        z = keys.zone_of(key)
        if z not in self.plans:
            self.drops.drop("foreign", f"plan on unexpected key {key}")
            return
        p = try_decode(Plan, payload, self.drops, n_pred=self.nb_npred[z])
        if p is None:
            return
        if p.zone != z:
            self.drops.drop("foreign", f"plan of zone {p.zone!r} on key {key}")
            return
        if p.k < self.k_cur:
            self.drops.drop("late", f"plan of {z} for step {p.k} (now {self.k_cur})")
            return
        book = self.plans[z]
        if p.k in book:
            self.drops.drop("duplicate", f"second plan of {z} for step {p.k}")
            return
        book[p.k] = NeighbourPlan(p.k, p.t_room_c, np.array(p.t_pred_c))

    def _on_alive(self, tag: str, key: str, payload: bytes) -> None:
        if tag == "plant":
            if payload == bus.GONE:
                self.log.info("plant is gone (%s); waiting for a plant (a new run resets this zone)", key)
                self.plant_gone = True
            return
        z = keys.zone_of(key)
        if z in self.plans:
            self.seen_nb.add(z)
            if payload == bus.ALIVE:
                self.alive_nb.add(z)
            else:
                self.alive_nb.discard(z)

    def _newest_before(self, z: str, k: int) -> NeighbourPlan | None:
        """The newest plan of ``z`` from before step k (the controller shifts it on); None if none."""
        book = self.plans[z]
        older = [kk for kk in book if kk < k]
        return book[max(older)] if older else None

    # ---------------------------------------------------------------------------------- steps
    def resync(self, k: int) -> None:
        """Replay the plant's history of steps < k (restart in the middle of a run)."""
        t_end = time.monotonic() + max(5.0, 2 * self.deadline_s)
        hist: History | None = None
        while hist is None and time.monotonic() < t_end:
            try:
                replies = bus.get_replies(self.s, keys.history_selector(self.b, 0), timeout_s=2.0)
            except bus.BusError as exc:
                self.log.warning("history query failed: %s", exc)
                continue
            for data in replies:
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

    def step(self, st: State) -> None:
        k = st.k
        if self.last_k >= 0 and k != self.last_k + 1 and (self.plant_gone or k <= self.last_k):
            self.log.info("new run or restarted plant (step %d after %d): resetting", k, self.last_k)
            self.logic = self._new_logic()
            self.plans = {n: {} for n in self.neighbours}
            self.last_k = -1
        self.plant_gone = False
        if self.last_k < 0 and k > 0:
            self.resync(k)
        self.k_cur = k
        logic = self.logic
        t_room = np.array(st.t_room_c)
        logic.begin(k, t_room[self.i], t_room[self.nb_idx], np.array(st.t_out_forecast_c))
        prev = {n: self._newest_before(n, k) for n in self.neighbours}
        mine = logic.plan(prev)
        self.plan_pub.put(Plan(self.zone, k, mine.t_room_c, mine.t_pred_c).to_bytes())
        self.msgs_out += 2  # this plan and the command below

        deadline = time.perf_counter() + self.deadline_s
        expect = [n for n in self.neighbours if n in self.alive_nb or n not in self.seen_nb]
        while expect:
            expect = [
                n for n in expect if k not in self.plans[n] and (n in self.alive_nb or n not in self.seen_nb)
            ]
            if not expect:
                break
            rem = deadline - time.perf_counter()
            if rem <= 0:
                break
            item = self._next(rem)
            if item is None:
                break
            tag = item[0]
            if tag == "plan":
                self._on_plan(item[1], item[2])
            elif tag == "state":
                st = self._check_state(item[2])
                if st is not None:  # a valid newer state: stop waiting, answer it next
                    self.pending.append(("valid-state", "", st))  # type: ignore[arg-type]
                    break
            else:
                self._on_alive(tag, item[1], item[2])
        plans: dict[str, NeighbourPlan | None] = {}
        for n in self.neighbours:
            p = self.plans[n].get(k)
            if p is None:
                p = self._newest_before(n, k)
                self.stale_plans += 1
            plans[n] = p
        c = logic.command(plans)
        self.cmd_pub.put(
            Command(
                zone=self.zone,
                k=k,
                t_supply_c=c.t_supply_c,
                v=c.v,
                mode=c.mode,
                shift=c.shift,
                qp_status=c.qp_status,
                v_min=c.v_min,
                v_max=c.v_max,
                active=c.active,
                stale=c.stale,
                compute_s=c.compute_s,
            ).to_bytes()
        )
        for n in self.neighbours:  # forget what is no longer needed
            book = self.plans[n]
            for kk in [kk for kk in book if kk < k]:
                del book[kk]
        self.last_k = k
        self.steps += 1
        if self.steps % TELEMETRY_EVERY == 0:
            self.telemetry()

    def telemetry(self) -> None:
        self.tel_pub.put(json.dumps(self.stats()).encode())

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
        }

    def _check_state(self, payload: bytes) -> State | None:
        """Decode and validate a State; None (counted as a drop) if bad, foreign or old."""
        st = try_decode(State, payload, self.drops, n_zones=len(self.names), n_pred=self.logic.n_pred)
        if st is None:
            return None
        if st.zones != self.names:
            self.drops.drop("foreign", f"state with zones {st.zones}")
            return None
        if st.k <= self.last_k and not self.plant_gone:
            self.drops.drop("late", f"state of step {st.k} after {self.last_k}")
            return None
        return st

    def loop(self) -> None:
        """Serve states until interrupted (KeyboardInterrupt from SIGINT/SIGTERM)."""
        while True:
            item = self._next(1.0)
            if item is None:
                continue
            tag, key, payload = item
            if tag == "state":
                st = self._check_state(payload)
                if st is not None:
                    self.step(st)
            elif tag == "valid-state":
                self.step(payload)  # type: ignore[arg-type]
            elif tag == "plan":
                self._on_plan(key, payload)
            else:
                self._on_alive(tag, key, payload)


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
) -> None:
    """Run one zone's GPC controller against a plant on the bus."""
    setup_logging(f"zone.{zone}", log_level)
    signals_to_interrupt()
    log = logging.getLogger(f"zone.{zone}")
    try:
        cfg = bus.node_config(connect, listen, zenoh_config, require_endpoint=True)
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
