"""The zone node: one office's GPC controller as its own process on the bus.

``ZoneNode`` is the zone's state machine, written against ``building.transport.base.Bus``: the
processes run it on Zenoh (``building.transport.zenohbus.ZenohBus``, via ``run_zone``), the unit tests
on the in-memory bus (``building.transport.memory``). It never blocks: messages arrive as callbacks,
the history query of a resync is issued and its replies come back as callbacks, and deadlines are
applied by ``tick()``, which the main loop (or a test) calls at ``next_deadline()`` on an injectable
clock.

Start-up (``run_zone``): open a session; get the scenario (a local file, or the plant's
``keys.scenario`` queryable, retried until a deadline); build the ``ZoneNode``; ``declare()`` the
subscribers (state, the neighbours' plans, the zones' liveliness) and publishers, then
``announce()`` the liveliness token ``keys.alive(b, "zone", z)`` — the readiness signal.

Per ``State(k)`` (docs/protocol.md, "One step"): ``begin`` with the State's time ``t_s`` (the
schedules' time: any k works) and the own and the neighbours' temperatures (found by name in the
State's ``zones``, in any order; other zones are ignored), ``plan`` with the neighbours' previous
plans, publish ``Plan(k)``; wait for each alive neighbour's ``Plan(k)`` up to a deadline (else its
previous plan, shifted by the controller: stale); ``command``; publish ``Command(k)`` (REAL_TIME,
BLOCK, express).

Runs (docs/protocol.md, "The run id"). Every lockstep message carries the plant's run id:

* a ``State`` of a run this zone has not seen starts that run: a reset (a new controller; the plans
  already received for that run are kept, every other plan is dropped as ``"other run"``); if its
  step is k > 0 the zone *resyncs*: it queries the plant's history of the run (``History.run`` must
  match, else it starts cold with a warning), replays every step before the newest ``State`` it has
  by then, and begins that step — with the controller state of an uninterrupted run;
* a ``State`` of the current run with k <= the step taken on is dropped (``"duplicate"``,
  ``"late"``), one of a run left behind as ``"other run"``;
* a neighbour's ``Plan`` of another run is kept if that run has not been seen yet (a neighbour that
  got the next run's first ``State`` first), else dropped (``"other run"``).
  One of the current run is kept only for steps ``k_cur … k_cur + PLAN_AHEAD`` (else ``"late"``,
  ``"future"``), so the books hold a handful of plans per neighbour whatever arrives.
* a ``State`` of the current run is taken on only up to ``k_cur + STATE_AHEAD`` (else ``"future"``),
  unless none was taken on for ``STARVED_S`` (or twice the deadline): then the plant went on without
  this zone, which follows it again through a resync from ``k_cur + 1``;
* a ``State`` or ``Plan`` whose temperatures (the zone's own, its neighbours', the forecast, the
  prediction) lie outside the air range ``T_AIR_MIN_C … T_AIR_MAX_C`` is dropped (``"implausible"``).

Bad or foreign messages are dropped, counted (``DropCounter``) and logged once; the counts are logged,
published as telemetry and written to ``--stats`` at exit. SIGINT/SIGTERM end the main loop and the
``with`` block closes the session (no hang at exit).
"""

from __future__ import annotations

import collections
import contextlib
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Final, NamedTuple

import msgspec
import numpy as np
import typer
import zenoh

from building.errors import ScenarioError
from building.scenario import Scenario, load_scenario, parse_scenario
from building.scenario.spec import T_AIR_MAX_C, T_AIR_MIN_C
from building.transport import acl_audit, bus
from building.transport.base import ALIVE, Bus, Clock
from building.transport.credentials import zone_node
from building.transport.proc import peak_rss_mb, setup_logging, signals_to_interrupt, usage
from building.transport.zenohbus import ZenohBus
from building.wire import keys
from building.wire.drops import DropCounter
from building.wire.messages import (
    NO_RUN,
    Command,
    History,
    MessageError,
    Plan,
    ScenarioReply,
    State,
    decode,
    try_decode,
)
from zone_controller.controller import NeighbourPlan
from zone_controller.factory import ZoneController, make_zone_controller

__all__ = ["ZoneError", "ZoneNode", "fetch_scenario", "plan_problem", "zone_cmd"]

_replace = msgspec.structs.replace

TELEMETRY_EVERY: Final = 100  # steps between two telemetry messages (best effort, DROP)
USAGE_EVERY: Final = 32  # steps between two samples of the CPU used (a system call)
HISTORY_TIMEOUT_S: Final = 2.0  # timeout of one history query [s]
HISTORY_RETRY_S: Final = 0.05  # pause before asking again when no history came [s]
LAYOUTS: Final = 8  # zone orders of States and Histories remembered (matched by name)
LEFT_RUNS: Final = 8  # runs left behind that are remembered (their messages: "other run")
AHEAD_RUNS: Final = 2  # runs not begun yet whose plans are kept
AHEAD_PLANS: Final = 4  # plans kept per neighbour of such a run
# a neighbour's plans are kept for steps k_cur − 1 … k_cur + PLAN_AHEAD only (others: "late", "future"):
# in lockstep a neighbour is at most one step ahead (it got State(k+1) first), in real time a step or two
PLAN_AHEAD: Final = 4
# a State of the current run is taken on only for steps k_cur + 1 … k_cur + STATE_AHEAD (others:
# "late", "future"), unless no State was taken on for STARVED_S (or twice the deadline, if longer): a
# zone cut off from a plant that went on then follows it again (through a resync)
STATE_AHEAD: Final = 8
STARVED_S: Final = 5.0
_NO_RUN_YET: Final = -1  # the zone's run before its first State: equal to no message's run id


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
                # no weather file here: the State's forecast is the zone's outdoor temperature
                return parse_scenario(rep.toml, f"zenoh:{keys.scenario(building)}", weather=False)
            except (MessageError, ScenarioError) as exc:
                last = f"bad scenario reply: {exc}"
        if not replies:
            # the token is up but the queryable's declaration may still be on its way (it is
            # declared first, so this is rare): back off a little instead of spinning
            threading.Event().wait(0.05)
    raise ZoneError(f"no scenario from {keys.scenario(building)} after {timeout_s:g} s ({last})")


class _Resync:
    """A resync under way: the history replayed so far, towards the newest ``State`` of the run."""

    __slots__ = ("gen", "got", "next_k", "progress", "replayed", "retry_at", "target", "until", "wrong_run")

    def __init__(self, target: State, gen: int, until: float) -> None:
        self.target = target  # the newest State of the run: the step to begin once replayed
        self.gen = gen  # tells this resync's replies from an abandoned one's
        self.until = until  # clock time after which the zone starts with what it has
        self.next_k = 0  # the next step to replay
        self.replayed = 0
        self.progress = False  # the last query replayed something
        self.got = False  # some history of the run arrived
        self.wrong_run: int | None = None  # the run of a history of another run
        self.retry_at = float("inf")  # clock time to ask again (nothing came; the plant may be late)


class ZoneNode:
    """One zone controller's state machine on a ``Bus``. Call ``declare()``, ``announce()``, then
    drive it: the bus calls the ``on_*`` handlers, the main loop calls ``tick()`` at
    ``next_deadline()`` (see the module docstring; ``building.transport.base.Ticking``).

    Parameters
    ----------
    bus : building.transport.base.Bus
    scn : Scenario
    zone : str
        The zone this node controls (a zone of ``scn``).
    building : str
        The building name: the second chunk of every key.
    deadline_s : float
        How long to wait for the neighbours' plans of a step [s].
    clock : callable
        Time source of the deadlines [s] (default ``time.perf_counter``).
    wake : callable, optional
        Called when the next deadline moved earlier outside ``tick()`` (the Zenoh main loop's
        ``wake``); the deadline of a step just begun needs no wake-up (the loop polls).
    log : logging.Logger, optional
    """

    def __init__(
        self,
        bus: Bus,
        scn: Scenario,
        zone: str,
        building: str,
        *,
        deadline_s: float = 2.0,
        clock: Clock = time.perf_counter,
        wake: Callable[[], None] | None = None,
        log: logging.Logger | None = None,
    ) -> None:
        if zone not in scn.zone_names:
            raise ZoneError(
                f"zone {zone!r} is not in scenario {scn.name} (zones: {', '.join(scn.zone_names)})"
            )
        self.bus = bus
        self.scn = scn
        self.zone = zone
        self.b = building
        self.deadline_s = deadline_s
        self.clock = clock
        self._wake = wake or _nothing
        self.log = log or logging.getLogger(f"zone.{zone}")
        self.drops = DropCounter(self.log)
        self.names = scn.zone_names
        self.n_zones = len(self.names)
        self.i = scn.zone_index(zone)
        self.dt_s = scn.dt_s
        self.logic = self._new_logic()
        self._used = False  # the controller has state (a step begun or replayed): a new run needs a new one
        self.neighbours: tuple[str, ...] = tuple(self.logic.neighbours)
        self.nb_idx = np.array([scn.zone_index(n) for n in self.neighbours], dtype=int)
        self.nb_list = [int(j) for j in self.nb_idx]
        # State and History zones are matched by name: zones tuple -> (own index, neighbours' indices)
        self._layouts: dict[tuple[str, ...], tuple[int, list[int]] | None] = {}
        self.nb_npred = {n: scn.zones[scn.zone_index(n)].controller.n_pred for n in self.neighbours}
        self.n_fc = max(z.controller.n_pred for z in scn.zones)
        self.run = _NO_RUN_YET  # the run under way (of the last State taken on)
        self.runs_seen = 0
        self._left: collections.deque[int] = collections.deque(maxlen=LEFT_RUNS)  # runs left behind
        self.plans: dict[str, dict[int, NeighbourPlan]] = {n: {} for n in self.neighbours}
        # plans of runs not begun yet: run -> neighbour -> step -> plan (a neighbour may begin first)
        self._ahead: dict[int, dict[str, dict[int, NeighbourPlan]]] = {}
        self.alive_nb: set[str] = set()
        self.seen_nb: set[str] = set()
        self.last_k = -1  # the last step commanded
        self.k_cur = -1  # the newest step of the run taken on (begun, or the target of a resync)
        self.waiting_k: int | None = None  # the step whose neighbour plans are awaited
        self._blocking: set[str] = set()  # neighbours whose plan of waiting_k was missing (_try_finish)
        self.deadline = float("inf")  # clock time when waiting_k is commanded regardless
        self._resync: _Resync | None = None
        self._resync_gen = 0
        self.local_plan: Callable[[str, Plan], None] | None = None  # set by a zone host
        # a zone host's batch (ZoneHost): plan_hook(node, state, begin_args, nb_plans) True = deferred: the
        # host begins and plans the zone with its others and calls _start_step again with planned[k]
        self.plan_hook: (
            Callable[[ZoneNode, State, tuple[Any, ...], dict[str, NeighbourPlan | None]], bool] | None
        ) = None
        self.planned: dict[int, NeighbourPlan] = {}
        # and the command phase: finish_hook(node) True = deferred, the host calls _finish_step with
        # commanded[k] (the zones whose neighbours' plans are all in when the host's plans are out)
        self.finish_hook: Callable[[ZoneNode], bool] | None = None
        self.commanded: dict[int, Command] = {}
        self._sent: tuple[int, int, bytes] | None = None  # (run, k, payload) of the last plan published
        self.plans_resent = 0
        self.plans_again = 0  # copies of a plan already held (a neighbour's re-send), not drops
        self.steps = 0
        self.msgs_in = 0
        self.msgs_out = 0
        self.stale_plans = 0
        self.resynced_at: list[int] = []
        self._state_at = float("-inf")  # clock time the last State was taken on
        self._starved_s = max(STARVED_S, 2.0 * deadline_s)
        # (steps done, CPU [s], context switches) at the first step and at the last one sampled
        self._use0: tuple[int, float, int] | None = None
        self._use1: tuple[int, float, int] | None = None
        # what every zone reads alike from one State, worked out once per State: a zone host gives
        # its zones one shared cache (``_state_facts``)
        self._facts: list[Any] = [None, None]
        self._sig: tuple[object, tuple[object, ...] | None] | None = None  # (logic, batch signature)

    def _new_logic(self) -> ZoneController:
        return make_zone_controller(self.zone, self.scn)

    def _layout(self, zones: tuple[str, ...]) -> tuple[int, list[int]] | None:
        """Where this zone and its neighbours are in a message's ``zones`` (any order, other zones
        ignored): ``(own index, neighbours' indices)``, or None if one of them is missing."""
        # a zone host hands its zones one State whose zones are its own tuple of names: no compare of
        # a thousand names per zone
        if zones is self.names or zones == self.names:
            return self.i, self.nb_list
        if zones in self._layouts:
            return self._layouts[zones]
        where = {z: j for j, z in enumerate(zones)}
        i = where.get(self.zone)
        nb = [where.get(n) for n in self.neighbours]
        out = None if i is None or None in nb else (i, [int(j) for j in nb if j is not None])
        if len(self._layouts) >= LAYOUTS:  # a stranger's zone lists: keep the cache small
            self._layouts.clear()
        self._layouts[zones] = out
        return out

    # ---------------------------------------------------------------------------------- setup
    def declare(self, *, shared: bool = False) -> None:
        """Declare the publishers and subscribers (the token comes last: ``announce``).

        ``shared``: the subscribers are a zone host's, shared by its zones (``zone_controller.host``):
        the State's, the zones' liveliness watch and the plans of the neighbours on other hosts, which
        it hands on decoded (``on_state_msg``, ``on_zone``, ``take_plan``), with the plans of the
        neighbours on the same host."""
        bus, b = self.bus, self.b
        self.plan_key = keys.zone_plan(b, self.zone)
        # a host's zones publish in bursts (every zone's plan, then commands): batched, not express
        self.plan_pub = bus.publisher(self.plan_key, remote_only=shared, express=not shared)
        self.cmd_pub = bus.publisher(
            keys.zone_command(b, self.zone), priority="real_time", express=not shared
        )
        self.tel_pub = bus.publisher(keys.zone_telemetry(b, self.zone), priority="data_low", block=False)
        if shared:
            return
        bus.watch(keys.all_alive(b, "zone"), self.on_zone)
        for n in self.neighbours:
            bus.subscribe(keys.zone_plan(b, n), self.on_plan)
        bus.subscribe(keys.plant_state(b), self.on_state)

    def announce(self) -> None:
        """Declare the liveliness token: "ready" (after ``declare``)."""
        self.token = self.bus.declare_token(keys.alive(self.b, "zone", self.zone))

    # ---------------------------------------------------------------------------------- callbacks
    def on_state(self, key: str, payload: bytes) -> None:
        """A State: begin its step; a new run resets (and may resync) first."""
        self.msgs_in += 1
        try:
            st = decode(State, payload, n_pred=self.logic.n_pred)
        except MessageError as exc:
            self.drops.drop("bad state", str(exc))
            return
        self._take_state(st)

    def on_state_msg(self, st: State | MessageError) -> None:
        """A State decoded once for a zone host's zones (without this zone's forecast length check),
        or why it could not be: as ``on_state``."""
        self.msgs_in += 1
        try:
            if isinstance(st, MessageError):
                raise st
            st.check(None, self.logic.n_pred)
        except MessageError as exc:
            self.drops.drop("bad state", str(exc))
            return
        self._take_state(st)

    def _state_facts(self, st: State) -> _StateFacts:
        """``st``'s forecast as a read-only array and whether its temperatures are all in the air
        range, once per State (shared by a zone host's zones, which take the same State object)."""
        facts = self._facts
        if facts[0] is st:
            out: _StateFacts = facts[1]
            return out
        fc = st.t_out_forecast_c  # finite (decode checked): the range in two C calls
        tr = st.t_room_c
        fc_arr = np.array(fc, dtype=float)
        fc_arr.flags.writeable = False  # one array for every zone of a host: nobody writes it
        out = _StateFacts(
            fc_arr,
            min(fc) >= T_AIR_MIN_C and max(fc) <= T_AIR_MAX_C,
            min(tr) >= T_AIR_MIN_C and max(tr) <= T_AIR_MAX_C,
        )
        facts[0], facts[1] = st, out
        return out

    def _take_state(self, st: State) -> None:
        at = self._layout(st.zones)
        if at is None:
            self.drops.drop("foreign", f"state without zone {self.zone} or a neighbour: zones {st.zones}")
            return
        i, nb = at
        tr = st.t_room_c
        facts = self._state_facts(st)
        if not facts.fc_ok or not (
            facts.rooms_ok or (_plausible(tr[i]) and all(_plausible(tr[j]) for j in nb))
        ):
            self.drops.drop("implausible", f"state of step {st.k} with a temperature outside the air range")
            return
        if st.run != self.run:
            self._state_at = self.clock()
            self._new_run(st)
            return
        k = st.k
        if k <= self.k_cur:
            if k == self.k_cur:
                self.drops.drop("duplicate", f"second state of step {k}")
            else:
                self.drops.drop("late", f"state of step {k} after {self.k_cur}")
            return
        now = self.clock()
        if k > self.k_cur + STATE_AHEAD:
            if now - self._state_at < self._starved_s:
                self.drops.drop("future", f"state of step {k} (now {self.k_cur})")
                return
            # nothing taken on for a while: the plant went on without this zone; follow it, with
            # the controller state of the steps missed rebuilt from the plant's history
            self.log.warning(
                "no state for %.1f s; taking on step %d (was %d)", now - self._state_at, k, self.k_cur
            )
            self._state_at = now
            if self._resync is None:
                if self.waiting_k is not None:
                    self._finish_step()
                self._start_resync(st, from_k=self.k_cur + 1)
                return
        self._state_at = now
        if self._resync is not None:  # the run moved on while resyncing: aim at this step
            self._resync.target = st
            self.k_cur = k
            return
        self._start_step(st)

    def on_plan(self, key: str, payload: bytes) -> None:
        """A neighbour's plan: store it; the last one awaited commands the step."""
        self.msgs_in += 1
        z = keys.zone_of(key)
        book = self.plans.get(z) if z is not None else None
        if z is None or book is None:
            self.drops.drop("foreign", f"plan on unexpected key {key}")
            return
        try:
            p = decode(Plan, payload, n_pred=self.nb_npred[z])
        except MessageError as exc:
            self.drops.drop("bad plan", str(exc))
            return
        problem = plan_problem(self.b, z, p)
        if problem is not None:
            self.drops.drop(*problem)
            return
        self._take_plan(z, book, p, None)

    # a zone host's path: each plan decoded and checked once for all its readers (zone_controller.host)
    def plan_dropped(self, reason: str, detail: str) -> None:
        """A neighbour's plan the zone host dropped for this zone (``plan_problem``, or undecodable)."""
        self.msgs_in += 1
        self.drops.drop(reason, detail)

    def take_plan(self, z: str, p: Plan, nb_plan: NeighbourPlan) -> None:
        """A plan of neighbour ``z`` that passed ``plan_problem``, and ``nb_plan`` of it (shared by
        the zone host's readers of ``z``: treated as immutable): as ``on_plan``."""
        self.msgs_in += 1
        self._take_plan(z, self.plans[z], p, nb_plan)

    def _take_plan(
        self, z: str, book: dict[int, NeighbourPlan], p: Plan, nb_plan: NeighbourPlan | None
    ) -> None:
        k = p.k
        if p.run != self.run:
            self._plan_of_other_run(z, p)
        elif k < self.k_cur:
            self.drops.drop("late", f"plan of {z} for step {k} (now {self.k_cur})")
        elif k > self.k_cur + PLAN_AHEAD:
            self.drops.drop("future", f"plan of {z} for step {k} (now {self.k_cur})")
        elif k in book:
            old = book[k]
            if old.t_room_c == p.t_room_c and tuple(old.t_pred_c) == tuple(p.t_pred_c):
                self.plans_again += 1  # the same plan re-sent (``_resend_plan``): nothing new
            else:
                self.drops.drop("duplicate", f"second plan of {z} for step {k}")
        else:
            # t_pred_c a tuple of floats: see NeighbourPlan
            book[k] = nb_plan if nb_plan is not None else NeighbourPlan(k, p.t_room_c, p.t_pred_c)
            if k == self.waiting_k:
                blocking = self._blocking
                blocking.discard(z)
                if not blocking:  # the last one it waited for (the check itself: _try_finish)
                    self._try_finish()

    def on_zone(self, key: str, state: bytes) -> None:
        """A zone's token came or went: a neighbour gone is no longer waited for."""
        z = keys.zone_of(key)
        if z in self.plans:
            self.seen_nb.add(z)
            if state == ALIVE:
                if z not in self.alive_nb:
                    self._resend_plan(z)
                self.alive_nb.add(z)
            else:
                self.alive_nb.discard(z)
                self._try_finish()  # no longer waiting for its plan

    def _resend_plan(self, z: str) -> None:
        """Publish the plan of the step under way again for neighbour ``z``, whose token arrives now.

        Its token was declared after its subscriptions and comes on the same links, so until now this
        session may not have known that ``z`` listens: a plan published before could have missed it
        (zenoh-notes §7.9; the plant's token wait does not cover zone-to-zone paths). A copy ``z``
        already has is counted there as ``plans_again``, not as a drop.
        """
        sent = self._sent
        if sent is not None and sent[0] == self.run and sent[1] == self.k_cur:
            self.plan_pub.put(sent[2])
            self.msgs_out += 1
            self.plans_resent += 1
            self.log.info("re-sent the plan of step %d for %s, whose token came after it", sent[1], z)

    # ---------------------------------------------------------------------------------- runs
    def _plan_of_other_run(self, z: str, p: Plan) -> None:
        """Keep a plan of a run not seen yet (for when it begins here); drop one of a run left behind."""
        run = p.run
        if run == NO_RUN or run in self._left:
            self.drops.drop("other run", f"plan of {z} for run {run} (this run: {self.run})")
            return
        ahead = self._ahead.get(run)
        if ahead is None:
            if len(self._ahead) >= AHEAD_RUNS:  # a stranger's run ids: keep the newest few only
                old = next(iter(self._ahead))
                self._count_dropped(self._ahead.pop(old), old)
            ahead = self._ahead[run] = {n: {} for n in self.neighbours}
        book = ahead[z]
        book[p.k] = NeighbourPlan(p.k, p.t_room_c, p.t_pred_c)
        if len(book) > AHEAD_PLANS:
            del book[min(book)]
            self.drops.drop("other run", f"too many plans of {z} for run {run}, not begun here")

    def _count_dropped(self, books: dict[str, dict[int, NeighbourPlan]], run: int) -> None:
        for z, book in books.items():
            for _ in book:
                self.drops.drop("other run", f"plan of {z} for run {run}, never begun here")

    def _new_run(self, st: State) -> None:
        """Take on the run of ``st``: reset, keep that run's plans, begin (k = 0) or resync (k > 0)."""
        run, k = st.run, st.k
        if run == NO_RUN or run in self._left:
            self.drops.drop("other run", f"state of run {run}, step {k} (this run: {self.run})")
            return
        if self.run != _NO_RUN_YET:
            self._left.append(self.run)
            abandoned = "" if self.waiting_k is None else f"; step {self.waiting_k} of it abandoned"
            self.log.info(
                "new run %d at step %d after run %d (last step %d%s): resetting",
                run, k, self.run, self.k_cur, abandoned,
            )  # fmt: skip
        if self._used:
            self.logic = self._new_logic()
            self._used = False
        self.run = run
        self.runs_seen += 1
        books = self._ahead.pop(run, None)
        for other, dropped in self._ahead.items():
            self._count_dropped(dropped, other)
        self._ahead.clear()
        self.plans = books if books is not None else {n: {} for n in self.neighbours}
        for z, book in self.plans.items():  # kept aside: only those within the window of this step
            for kk in [kk for kk in book if kk > k + PLAN_AHEAD]:
                del book[kk]
                self.drops.drop("future", f"plan of {z} for step {kk} (run {run} begins at {k})")
        self.k_cur = self.last_k = -1
        self.waiting_k = None
        self.deadline = float("inf")
        self._resync = None
        self.planned.clear()  # a zone host's batch results are keyed by step only: not for this run
        self.commanded.clear()
        if k == 0:
            self._start_step(st)
        else:
            self._start_resync(st)

    # ---------------------------------------------------------------------------------- resync
    def _start_resync(self, st: State, from_k: int = 0) -> None:
        self.k_cur = st.k
        self._resync_gen += 1
        self._resync = _Resync(st, self._resync_gen, self.clock() + max(5.0, 2 * self.deadline_s))
        self._resync.next_k = from_k
        self.log.info("run %d is at step %d: resyncing from the plant's history", st.run, st.k)
        self._ask_history()

    def _ask_history(self) -> None:
        rs = self._resync
        assert rs is not None
        gen = rs.gen
        rs.retry_at = float("inf")
        rs.progress = False
        self.bus.query(
            keys.history_selector(self.b, rs.next_k),
            lambda payload: self._on_history(gen, payload),
            lambda errors: self._on_history_done(gen, errors),
            timeout_s=HISTORY_TIMEOUT_S,
        )

    def _on_history(self, gen: int, payload: bytes) -> None:
        """A history reply: replay its steps before the target (in order, each once)."""
        rs = self._resync
        if rs is None or rs.gen != gen:
            return  # of a resync given up or superseded
        hist = try_decode(History, payload, self.drops, n_pred=self.logic.n_pred)
        if hist is None:
            return
        at = self._layout(hist.zones)
        if at is None:
            self.drops.drop("foreign", f"history without zone {self.zone} or a neighbour: zones {hist.zones}")
            return
        i, nb = at
        if hist.run != self.run:
            rs.wrong_run = hist.run
            return
        rs.got = True
        target_k = rs.target.k
        target_t = rs.target.t_s
        for row in hist.rows:
            if row.k < rs.next_k:
                continue
            if row.k >= target_k:
                break
            t = row.t_room_c
            fc = np.array(row.t_out_forecast_c) if row.t_out_forecast_c else np.full(self.n_fc, row.t_out_c)
            t_s = target_t - (target_k - row.k) * self.dt_s  # a row's time: steps are dt_s apart
            # the command's v is the model input in every mode (v, or Tu minus any gains feed-forward)
            t_nb = np.array([t[j] for j in nb], dtype=float)
            self.logic.replay(row.k, t_s, t[i], t_nb, fc, row.v[i], row.t_supply_c[i])
            self._used = True
            rs.next_k = row.k + 1
            rs.replayed += 1
            rs.progress = True

    def _on_history_done(self, gen: int, errors: tuple[str, ...]) -> None:
        """The history query ended: begin the target step, ask again, or start with what there is."""
        rs = self._resync
        if rs is None or rs.gen != gen:
            return
        if errors:
            self.log.warning("history query: %s", "; ".join(errors))
        if rs.next_k >= rs.target.k:
            self._end_resync()
        elif rs.wrong_run is not None and not rs.got:
            self.log.warning(
                "the plant's history is of run %d, not %d: starting cold at step %d",
                rs.wrong_run, self.run, rs.target.k,
            )  # fmt: skip
            self._end_resync(cold=True)
        elif rs.progress:  # the run moved on since the plant answered: ask for the rest at once
            self._ask_history()
        elif self.clock() < rs.until:
            rs.retry_at = self.clock() + HISTORY_RETRY_S
            self._wake()
        else:
            self._end_resync(cold=not rs.got)

    def _end_resync(self, *, cold: bool = False) -> None:
        rs = self._resync
        assert rs is not None
        self._resync = None
        k = rs.target.k
        if not cold and rs.replayed == 0:  # the plant answered for this run, with no step before k
            cold = True
        if cold:
            self.log.warning("no history from the plant: starting cold at step %d", k)
        else:
            self.resynced_at.append(k)
            self.log.info(
                "resynced from the plant's history: replayed %d steps before step %d", rs.replayed, k
            )
        self._start_step(rs.target)

    # ---------------------------------------------------------------------------------- steps
    def _newest_before(self, z: str, k: int) -> NeighbourPlan | None:
        """The newest plan of ``z`` from before step k (the controller shifts it on); None if none."""
        book = self.plans[z]
        p = book.get(k - 1)  # the usual case: the previous step's plan
        if p is not None:
            return p
        older = [kk for kk in book if kk < k]
        return book[max(older)] if older else None

    def _start_step(self, st: State) -> None:
        """Begin step k: solve with the neighbours' previous plans, publish this zone's plan."""
        if self.waiting_k is not None:  # a newer state while waiting: command the old step now
            self._finish_step()
        k = st.k
        self.k_cur = k
        if self._use0 is None:
            self._use0 = (self.steps, *usage())
        logic = self.logic
        self._used = True
        pre = self.planned.pop(k, None) if self.planned else None
        if pre is not None:  # begun and planned by the zone host's batch
            mine = pre
        else:
            at = self._layout(st.zones)
            assert at is not None  # checked in on_state
            i, nb = at
            tr = st.t_room_c  # a tuple of floats, in the order of st.zones
            t_nb = np.array([tr[j] for j in nb], dtype=float)
            begin_args = (k, st.t_s, tr[i], t_nb, self._state_facts(st).fc)
            books = self.plans
            nb_plans: dict[str, NeighbourPlan | None] = {}
            for n in self.neighbours:  # the usual case inline: the previous step's plan (_newest_before)
                p = books[n].get(k - 1)
                nb_plans[n] = p if p is not None else self._newest_before(n, k)
            if self.plan_hook is not None and self.plan_hook(self, st, begin_args, nb_plans):
                return
            logic.begin(*begin_args)
            mine = logic.plan(nb_plans)
        plan = Plan(self.run, self.zone, k, mine.t_room_c, tuple(np.asarray(mine.t_pred_c).tolist()))
        data = plan.to_bytes()
        self.plan_pub.put(data)
        self._sent = (self.run, k, data)
        self.msgs_out += 1
        if self.local_plan is not None:  # a zone host's neighbours of this zone: handed over directly
            self.local_plan(self.zone, plan)
        self.waiting_k = k
        self.deadline = self.clock() + self.deadline_s
        self._try_finish()

    def _try_finish(self) -> None:
        """Command the awaited step once every alive neighbour's plan of it is in (else keep the
        neighbours it waits for in ``_blocking``: a plan of one of them comes back here when it was
        the last)."""
        k = self.waiting_k
        if k is None:
            return
        plans, alive, seen = self.plans, self.alive_nb, self.seen_nb
        self._blocking = {n for n in self.neighbours if k not in plans[n] and (n in alive or n not in seen)}
        if self._blocking:
            return
        if self.finish_hook is not None and self.finish_hook(self):
            return  # deferred: the zone host commands it with others, then calls _finish_step
        self._finish_step()

    def _finish_step(self) -> None:
        """Command the awaited step with the plans at hand (a missing one: its previous plan, stale)."""
        k = self.waiting_k
        assert k is not None
        self.waiting_k = None
        self.deadline = float("inf")
        books = self.plans
        c = self.commanded.pop(k, None) if self.commanded else None  # commanded by a zone host's batch
        if c is None:
            plans: dict[str, NeighbourPlan | None] = {}
            for n in self.neighbours:
                p = books[n].get(k)
                if p is None:
                    p = self._newest_before(n, k)
                    self.stale_plans += 1
                plans[n] = p
            c = self.logic.command(plans)
        else:  # the batch took the same plans (ZoneHost._command_batch): count the missing ones
            self.stale_plans += sum(1 for book in books.values() if k not in book)
        self.cmd_pub.put(_replace(c, run=self.run).to_bytes())
        self.msgs_out += 1
        for book in books.values():  # forget what is no longer needed (usually: step k−1) …
            if k in book:
                book.pop(k - 1, None)
                if len(book) > 1:
                    for kk in [kk for kk in book if kk < k]:
                        del book[kk]
            else:  # … but a lost plan's predecessor stays: the next step shifts it on (stale)
                older = [kk for kk in book if kk < k]
                if len(older) > 1:
                    keep = max(older)
                    for kk in older:
                        if kk != keep:
                            del book[kk]
        self.last_k = k
        self.steps += 1
        if self.steps % USAGE_EVERY == 0:
            self._use1 = (self.steps, *usage())
        if self.steps % TELEMETRY_EVERY == 0:
            self.telemetry()

    # ---------------------------------------------------------------------------------- deadlines
    def next_deadline(self) -> float:
        """The clock time of the next deadline: the awaited plans', or the resync's (``inf``: none)."""
        rs = self._resync
        if rs is None:
            return self.deadline
        return min(self.deadline, rs.retry_at, rs.until + HISTORY_TIMEOUT_S)

    def tick(self) -> None:
        """Command a step whose plans are overdue; ask for the history again, or give up on it."""
        now = self.clock()
        if self.waiting_k is not None and now >= self.deadline:
            self._finish_step()
        rs = self._resync
        if rs is not None:
            if now >= rs.until + HISTORY_TIMEOUT_S:  # the query never ended: go on without it
                self._end_resync(cold=not rs.got)
            elif now >= rs.retry_at:
                self._ask_history()

    # ---------------------------------------------------------------------------------- reporting
    def telemetry(self) -> None:
        self.tel_pub.put(json.dumps(self.stats()).encode())

    def stats(self) -> dict[str, Any]:
        return {
            "zone": self.zone,
            "building": self.b,
            "run": self.run if self.run != _NO_RUN_YET else None,
            "runs": self.runs_seen,
            "last_k": self.last_k,
            "steps": self.steps,
            "stale_plans": self.stale_plans,
            "plans_resent": self.plans_resent,
            "plans_again": self.plans_again,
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


class _StateFacts(NamedTuple):
    """What every zone reads alike from one ``State`` (``ZoneNode._state_facts``)."""

    fc: np.ndarray  # (n_fc,) the forecast, read-only
    fc_ok: bool  # every forecast value in the air range
    rooms_ok: bool  # every room temperature in the air range (else each zone checks its own)


def _nothing() -> None:
    pass


def plan_problem(building: str, z: str, p: Plan) -> tuple[str, str] | None:
    """Why a decoded plan arriving on neighbour ``z``'s key is dropped whatever the receiver's state
    (``(reason, detail)``: another zone's plan, a temperature outside the air range), or None."""
    if p.zone != z:
        return "foreign", f"plan of zone {p.zone!r} on key {keys.zone_plan(building, z)}"
    if not _plausible(p.t_room_c) or not (min(p.t_pred_c) >= T_AIR_MIN_C and max(p.t_pred_c) <= T_AIR_MAX_C):
        return "implausible", f"plan of {z} for step {p.k} with a temperature outside the air range"
    return None


def _plausible(t_c: float) -> bool:
    """An air temperature a real room or outdoor sensor can report (``T_AIR_MIN_C`` … ``T_AIR_MAX_C``)."""
    return T_AIR_MIN_C <= t_c <= T_AIR_MAX_C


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
    """Run one zone controller on Zenoh until SIGINT/SIGTERM; return its statistics.

    Raises
    ------
    NodeCrash
        When a callback raised (a bug), with its traceback.
    """
    log = logging.getLogger(f"zone.{zone}")
    keys.check_name(zone, "zone")
    scn = load_scenario(scenario, weather=False) if scenario else None
    if scn is not None and zone not in scn.zone_names:  # before any connection attempt
        raise ZoneError(f"zone {zone!r} is not in scenario {scn.name} (zones: {', '.join(scn.zone_names)})")
    b = keys.check_name(building or (scn.name if scn else ""), "building") if (building or scn) else None
    if b is None:
        raise ZoneError("no building: give --building NAME (or ZONEMPC_BUILDING) or a scenario file")
    node: ZoneNode | None = None
    with bus.open_session(cfg) as session:
        zb = ZenohBus(session, f"zone {zone}")
        try:
            if scn is None:
                log.info("getting the scenario of building %r from the plant", b)
                scn = fetch_scenario(session, b, scenario_timeout_s)
            node = ZoneNode(zb, scn, zone, b, deadline_s=deadline_s, wake=zb.wake, log=log)
            node.declare()
            node.announce()
            log.info(
                "zone %s of %s ready (neighbours: %s); building %r",
                zone,
                scn.name,
                ", ".join(node.neighbours) or "none",
                b,
            )
            zb.serve_until(node, _never, idle_s=min(1.0, deadline_s / 4))
        except KeyboardInterrupt:
            pass
        finally:
            # a second Ctrl-C must not cut the clean-up short (the stats file, the session close);
            # the callbacks stop before the stats are read
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            zb.stop()
            if node is not None:
                stats = node.stats()
                stats["access_denied"] = acl_audit.denials()  # refused by the access control here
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


def _never() -> bool:
    return False


# the options a zone process and a zone host (``zone_controller.zones``) share
BuildingOpt = Annotated[
    str | None, typer.Option("--building", envvar=bus.ENV_BUILDING, help="Building name.")
]
ConnectOpt = Annotated[
    list[str] | None, typer.Option("--connect", help="Router endpoint(s) (env ZONEMPC_CONNECT).")
]
ListenOpt = Annotated[list[str] | None, typer.Option("--listen", help="Listen endpoint(s) (peer mode).")]
DeadlineOpt = Annotated[
    float, typer.Option("--deadline-s", help="How long to wait for a neighbour's plan (s).")
]
ScenarioTimeoutOpt = Annotated[
    float, typer.Option("--scenario-timeout", help="How long to wait for the plant's scenario (s).")
]
ZenohConfigOpt = Annotated[
    Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file (env ZENOH_CONFIG).")
]
LogLevelOpt = Annotated[str, typer.Option("--log-level")]
KeysOpt = Annotated[
    Path | None,
    typer.Option(
        "--keys",
        help="The building's credentials (`zonempc keys init`; env ZONEMPC_KEYS): mutual TLS and "
        "access control, tls/ endpoints; the building defaults to theirs.",
        show_default=False,
    ),
]
InsecureOpt = Annotated[
    bool, typer.Option("--insecure", help="No credentials, and listening beyond loopback allowed.")
]


def zone_cmd(
    zone: Annotated[str, typer.Argument(help="Zone name (as in the scenario).", envvar="ZONEMPC_ZONE")],
    scenario: Annotated[
        str | None,
        typer.Argument(
            help="Scenario file or built-in name; default: ask the plant.", envvar="ZONEMPC_SCENARIO"
        ),
    ] = None,
    building: BuildingOpt = None,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    deadline_s: DeadlineOpt = 2.0,
    scenario_timeout_s: ScenarioTimeoutOpt = 30.0,
    stats: Annotated[
        Path | None, typer.Option("--stats", help="Write drop counts etc. here at exit.")
    ] = None,
    zenoh_config: ZenohConfigOpt = None,
    log_level: LogLevelOpt = "INFO",
    keys_dir: KeysOpt = None,
    insecure: InsecureOpt = False,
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
        creds = bus.load_credentials(keys_dir, insecure, count_refusals=True)  # in --stats
        if creds is not None and building is None:
            building = creds.building
        cfg = bus.node_config(connect, listen, zenoh_config, require_endpoint=True)
        bus.apply_security(cfg, creds, zone_node(keys.check_name(zone, "zone")), building, insecure=insecure)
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
