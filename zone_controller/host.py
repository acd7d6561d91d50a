"""A zone host: many zone controllers in one process, on one bus session.

Each zone stays its own participant on the wire: its own ``ZoneNode`` with its own plan, command and
telemetry publishers, its own liveliness token (so the plant gives it its own failsafe when the host
dies), its own resync and drop counters. What the zones share:

* one subscriber to the plant's ``State``: decoded once per host, handed to every zone
  (``ZoneNode.on_state_msg``; each zone still checks its own forecast length), its forecast array and
  range checks worked out once for all of them (``ZoneNode._state_facts``);
* one watch of the zones' liveliness tokens, handed to the zones that have the token's zone as a
  neighbour;
* the session: a plan published by a zone is handed to its neighbours on the same host directly, as
  the ``Plan`` it built (its publisher is ``remote_only``: Zenoh's local delivery would run their
  callback inside the publisher's, under the node lock it holds, and decode it once per neighbour)
  and still goes out to the others;
* one subscriber per plan of a zone on another host that a zone here has as a neighbour (none for the
  zones of this host), decoded and checked once and handed to every zone here that reads it
  (``ZoneNode.take_plan``, ``plan_dropped``), its prediction converted to an array once for all
  of them;
* the main loop: ``next_deadline()`` is the earliest of the zones', ``tick()`` ticks each;
* the plan phase (``batch=True``): the zones that begin a step on a State are begun one by one and
  planned as one batch per shape (``zone_controller.batch.ZoneBatch.plan_zones``, equal to each
  zone's own ``plan``), then each publishes its plan as before; the zones whose neighbours' plans
  are then all in are commanded as batches too (``ZoneBatch.command_zones``), the others one by one
  as their last neighbour's plan arrives.

``ZoneHost`` is written against ``building.transport.base.Bus`` like ``ZoneNode`` (the unit tests run
it on the in-memory bus); ``run_zones`` runs it on Zenoh, ``zones_cmd`` is ``zonempc zones``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import zenoh

from building.scenario import Scenario, load_scenario
from building.transport import acl_audit, bus
from building.transport.base import Bus, Clock
from building.transport.zenohbus import ZenohBus
from building.wire import keys
from building.wire.messages import MessageError, Plan, State, decode
from zone_controller.batch import ZoneBatch, signature
from zone_controller.controller import NeighbourPlan
from zone_controller.node import ZoneError, ZoneNode, fetch_scenario, plan_problem
from zone_controller.zone import ZoneLogic

__all__ = ["ZoneHost", "part_of", "run_zones"]

_replace = msgspec.structs.replace


def part_of(names: Sequence[str], part: str) -> list[str]:
    """The zones of ``--part i/n``: the i-th of n contiguous slices of ``names`` (1-based, sizes
    differing by at most one, in scenario order, so a floor's neighbours tend to share a host).

    Raises
    ------
    ValueError
        for a malformed part or ``i`` outside ``1 … n``.
    """
    try:
        i_s, n_s = part.split("/")
        i, n = int(i_s), int(n_s)
    except ValueError:
        raise ValueError(f"--part must be i/n with integers (e.g. 2/4), got {part!r}") from None
    if not (n >= 1 and 1 <= i <= n):
        raise ValueError(f"--part {part}: need 1 <= i <= n and n >= 1")
    q, r = divmod(len(names), n)
    lo = (i - 1) * q + min(i - 1, r)
    return list(names[lo : lo + q + (1 if i <= r else 0)])


class ZoneHost:
    """Zone controllers for ``zones`` of ``scn`` on one ``Bus`` (see the module docstring).

    Parameters
    ----------
    bus : Bus
    scn : Scenario
    zones : sequence of str
        Zones of ``scn``, at least one, no repeats.
    building : str
    deadline_s, clock, wake : as for ``ZoneNode``.
    batch : bool
        Plan the zones of a State as batches (default); False: each zone alone.
    """

    def __init__(
        self,
        bus: Bus,
        scn: Scenario,
        zones: Sequence[str],
        building: str,
        *,
        deadline_s: float = 2.0,
        clock: Clock = time.perf_counter,
        wake: Any = None,
        batch: bool = True,
    ) -> None:
        if not zones:
            raise ZoneError("a zone host needs at least one zone")
        if len(set(zones)) != len(zones):
            raise ZoneError(f"a zone is listed twice: {', '.join(zones)}")
        unknown = [z for z in zones if z not in scn.zone_names]
        if unknown:
            raise ZoneError(
                f"zone {unknown[0]!r} is not in scenario {scn.name} (zones: {', '.join(scn.zone_names)})"
            )
        self.bus = bus
        self.b = building
        self.names = scn.zone_names  # one tuple for every zone here (ZoneNode._layout: compared by identity)
        self.nodes = {
            z: ZoneNode(
                bus,
                scn,
                z,
                building,
                deadline_s=deadline_s,
                clock=clock,
                wake=wake,
                log=logging.getLogger(f"zone.{z}"),
            )
            for z in zones
        }
        self._nodes = list(self.nodes.values())
        facts: list[Any] = [None, None]  # one State's facts for every zone (ZoneNode._state_facts)
        for node in self._nodes:
            node.names = self.names
            node._facts = facts
        self._clock = clock
        # a zone's token and its plans matter to the zones that have it as a neighbour
        self._watchers: dict[str, list[ZoneNode]] = {}
        for node in self._nodes:
            for n in node.neighbours:
                self._watchers.setdefault(n, []).append(node)
        # the plan length each zone's readers expect (the zone's own horizon, from the scenario)
        self._n_pred = {z: scn.zones[scn.zone_index(z)].controller.n_pred for z in self._watchers}
        # a zone's plan reaches its neighbours on this host directly, the others over the bus
        for z, node in self.nodes.items():
            if z in self._watchers:
                node.local_plan = self._hand_over
        self.states_in = 0
        self.plans_in = 0  # plans of zones on other hosts, as delivered by the bus (once per host)
        self.plans_handed = 0  # plans handed from a zone here to its neighbours here (no bus)
        # the plan phase as batches: the zones deferred during on_state, and a batch per set of zones
        self._pending: list[tuple[ZoneNode, tuple[Any, ...], dict[str, NeighbourPlan | None]]] | None = None
        self._batches: dict[tuple[str, ...], ZoneBatch] = {}
        # the zones ready to command as the batch's plans go out, by id (a set: 250 zones a host)
        self._ready: dict[int, ZoneNode] | None = None
        self.batched_plans = 0
        self.batched_commands = 0
        if batch and len(self._nodes) > 1:
            for node in self._nodes:
                node.plan_hook = self._defer
                node.finish_hook = self._defer_finish

    def _hand_over(self, z: str, plan: Plan) -> None:
        """Zone ``z`` (of this host) published ``plan``: its neighbours here take it as built."""
        self.plans_handed += 1
        self._deliver(z, plan)

    def _deliver(self, z: str, p: Plan | MessageError) -> None:
        """A plan of ``z`` (or why it could not be decoded) to each zone here that reads it: checked
        once (``plan_problem``), one ``NeighbourPlan`` for all of them."""
        readers = self._watchers[z]
        if isinstance(p, MessageError):
            for node in readers:
                node.plan_dropped("bad plan", str(p))
            return
        problem = plan_problem(self.b, z, p)
        if problem is not None:
            for node in readers:
                node.plan_dropped(*problem)
            return
        # the prediction as one array for every reader: each reads it in its plan and its command
        # phase (``ZoneLogic._neighbour_traj`` stacks its neighbours' plans: from arrays ~5x cheaper
        # than from tuples of floats); the same float64 values, so the same results
        t_pred = np.array(p.t_pred_c, dtype=float)
        t_pred.flags.writeable = False
        nb_plan = NeighbourPlan(p.k, p.t_room_c, t_pred)
        for node in readers:
            node.take_plan(z, p, nb_plan)

    def declare(self) -> None:
        """Each zone's publishers; the host's State subscriber, zones' watch and subscribers to the
        plans of the neighbours on other hosts."""
        for node in self._nodes:
            node.declare(shared=True)
        self.bus.watch(keys.all_alive(self.b, "zone"), self.on_zone)
        for z in sorted(set(self._watchers) - set(self.nodes)):
            self.bus.subscribe(keys.zone_plan(self.b, z), self.on_plan)
        # every zone's step and its plan and command: on the host's main thread, not Zenoh's
        self.bus.subscribe(keys.plant_state(self.b), self.on_state, main=True)

    def announce(self) -> None:
        """Each zone's liveliness token (after ``declare``)."""
        for node in self._nodes:
            node.announce()

    def on_state(self, key: str, payload: bytes) -> None:
        """A State: decoded once, taken by every zone (or dropped by each, as it would alone)."""
        self.states_in += 1
        st: State | MessageError
        try:
            msg = decode(State, payload)
        except MessageError as exc:
            st = exc
        else:  # the host's own tuple of names, compared here once instead of once per zone
            st = _replace(msg, zones=self.names) if msg.zones == self.names else msg
        self._pending = [] if isinstance(st, State) else None
        try:
            for node in self._nodes:
                node.on_state_msg(st)
        finally:
            pending, self._pending = self._pending, None
        if pending and isinstance(st, State):
            self._plan_batch(st, pending)

    def _defer(
        self,
        node: ZoneNode,
        st: State,
        begin_args: tuple[Any, ...],
        nb_plans: dict[str, NeighbourPlan | None],
    ) -> bool:
        """ZoneNode.plan_hook: while a State is handed out, the zones that begin it wait for the batch."""
        if self._pending is None:
            return False
        self._pending.append((node, begin_args, nb_plans))
        return True

    def _plan_batch(
        self, st: State, pending: list[tuple[ZoneNode, tuple[Any, ...], dict[str, NeighbourPlan | None]]]
    ) -> None:
        """Begin each deferred zone, plan them by batches of one shape, let each publish its plan."""
        by_sig: dict[tuple[object, ...] | None, list[int]] = {}
        for j, (node, args, _) in enumerate(pending):
            node.logic.begin(*args)
            by_sig.setdefault(_signature(node), []).append(j)
        plans: dict[int, NeighbourPlan] = {}
        for sig, members in by_sig.items():
            logics = [pending[j][0].logic for j in members]
            zls = [z for z in logics if isinstance(z, ZoneLogic)]
            if sig is None or len(members) < 2 or len(zls) != len(members):
                for j in members:
                    plans[j] = pending[j][0].logic.plan(pending[j][2])
                continue
            b = self._batch(zls)
            for j, p in zip(members, b.plan_zones(zls, [pending[j][2] for j in members]), strict=True):
                plans[j] = p
            self.batched_plans += len(members)
        self._ready = {}
        try:
            for j, (node, args, _) in enumerate(pending):
                node.planned[args[0]] = plans[j]
                node._start_step(st)
        finally:
            ready, self._ready = list(self._ready.values()), None
        if ready:
            self._command_batch(ready)

    def _defer_finish(self, node: ZoneNode) -> bool:
        """ZoneNode.finish_hook: while the batch's plans go out, the zones they complete wait."""
        if self._ready is None:
            return False
        self._ready.setdefault(id(node), node)  # a plan sent again may complete it a second time
        return True

    def _command_batch(self, ready: list[ZoneNode]) -> None:
        """Command the zones whose neighbours' plans all came in with the batch's, by batches of one
        shape (``ZoneBatch.command_zones``, equal to each zone's own ``command``); each publishes."""
        by_sig: dict[tuple[object, ...] | None, list[ZoneNode]] = {}
        for node in ready:
            if node.waiting_k is None:  # commanded meanwhile (not expected: nothing runs in between)
                continue
            by_sig.setdefault(_signature(node), []).append(node)
        for sig, nodes in by_sig.items():
            zls = [n.logic for n in nodes if isinstance(n.logic, ZoneLogic)]
            if sig is not None and len(nodes) > 1 and len(zls) == len(nodes):
                # the plans each node's _finish_step will hand its controller (without counting stale)
                plans: list[Mapping[str, NeighbourPlan | None]] = []
                for n in nodes:
                    k = n.waiting_k
                    assert k is not None
                    got = {z: n.plans[z].get(k) for z in n.neighbours}
                    plans.append({z: n._newest_before(z, k) if p is None else p for z, p in got.items()})
                b = self._batch(zls)
                for n, c in zip(nodes, b.command_zones(zls, plans), strict=True):
                    n.commanded[c.k] = c
                self.batched_commands += len(nodes)
            for n in nodes:
                n._finish_step()

    def _batch(self, zls: list[ZoneLogic]) -> ZoneBatch:
        """The batch of these zones (built once per set of zones; a few sets kept)."""
        names = tuple(z.zone for z in zls)
        b = self._batches.get(names)
        if b is None:
            if len(self._batches) >= 4:  # usually two sets (all zones; those commanded at once)
                self._batches.clear()
            nb_index = [np.arange(len(z.neighbours)) for z in zls]  # rows unused: plans by mapping
            b = ZoneBatch(zls, list(range(len(zls))), nb_index, own_state=False)
            self._batches[names] = b
        return b

    def on_plan(self, key: str, payload: bytes) -> None:
        """A plan of a zone on another host: decoded once, taken by each of its neighbours here."""
        self.plans_in += 1
        z = keys.zone_of(key)
        if z is None or z not in self._watchers:  # not subscribed to (a bus delivering what it should not)
            return
        try:
            p: Plan | MessageError = decode(Plan, payload, n_pred=self._n_pred[z])
        except MessageError as exc:
            p = exc
        self._deliver(z, p)

    def on_zone(self, key: str, state: bytes) -> None:
        for node in self._watchers.get(keys.zone_of(key) or "", ()):
            node.on_zone(key, state)

    def next_deadline(self) -> float:
        return min(map(ZoneNode.next_deadline, self._nodes))

    def tick(self) -> None:
        """Tick the zones with a deadline due (``ZoneNode.tick`` does nothing for the others)."""
        now = self._clock()
        for node in self._nodes:
            if node.next_deadline() <= now:
                node.tick()

    def stats(self) -> dict[str, dict[str, Any]]:
        """Each zone's statistics (``ZoneNode.stats``), by zone, each with the host's own under
        ``"host"`` (messages the bus delivered to the host: States, plans of other hosts' zones; plans
        handed between its zones)."""
        host = {
            "zones": len(self.nodes),
            "states_in": self.states_in,
            "plans_in": self.plans_in,
            "plans_handed": self.plans_handed,
        }
        return {z: {**node.stats(), "host": host} for z, node in self.nodes.items()}


def _signature(node: ZoneNode) -> tuple[object, ...] | None:
    """``batch.signature`` of the node's controller (once per controller: it does not change once
    the controller is built; a new run's new controller gets its own)."""
    logic = node.logic
    cached = node._sig
    if cached is not None and cached[0] is logic:
        return cached[1]
    sig = signature(logic, started_ok=True)
    node._sig = (logic, sig)
    return sig


def _never() -> bool:
    return False


def run_zones(
    zones: Sequence[str] | None,
    cfg: zenoh.Config,
    *,
    building: str | None,
    scenario: str | None,
    part: str | None,
    deadline_s: float,
    scenario_timeout_s: float,
    stats_dir: Path | None,
    allowed: Sequence[str] | None = None,
) -> dict[str, dict[str, Any]]:
    """Run a zone host on Zenoh until SIGINT/SIGTERM: ``zones`` (None: every zone of the scenario, or
    ``part`` of them); write each zone's statistics to ``stats_dir/zone-<z>.json`` at exit.
    ``allowed``: the zones this host's credentials speak for (secure); others are refused.

    Raises
    ------
    ZoneError, NodeCrash
        As ``run_zone``.
    """
    log = logging.getLogger("zones")
    scn = load_scenario(scenario, weather=False) if scenario else None
    b = keys.check_name(building or (scn.name if scn else ""), "building") if (building or scn) else None
    if b is None:
        raise ZoneError("no building: give --building NAME (or ZONEMPC_BUILDING) or a scenario file")
    for z in zones or ():
        keys.check_name(z, "zone")
    host: ZoneHost | None = None
    with bus.open_session(cfg) as session:
        zb = ZenohBus(session, "zone host")
        try:
            if scn is None:
                log.info("getting the scenario of building %r from the plant", b)
                scn = fetch_scenario(session, b, scenario_timeout_s)
            names = list(zones) if zones else list(scn.zone_names)
            if part is not None:
                names = part_of(names, part)
            if allowed is not None and not set(names) <= set(allowed):
                extra = sorted(set(names) - set(allowed))
                raise ZoneError(f"this host's credentials do not speak for zone(s) {', '.join(extra)}")
            host = ZoneHost(zb, scn, names, b, deadline_s=deadline_s, wake=zb.wake)
            host.declare()
            host.announce()
            log.info(
                "zone host of %s ready: %d zones (%s); building %r", scn.name, len(names), " ".join(names), b
            )
            zb.serve_until(host, _never, idle_s=min(1.0, deadline_s / 4))
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            zb.stop()
            if host is not None:
                stats = host.stats()
                denied = acl_audit.denials()  # refused by the access control here (the host's)
                for s in stats.values():
                    s["access_denied"] = denied
                steps = [s["steps"] for s in stats.values()]
                log.info("stopping: %d zones, %d .. %d steps", len(stats), min(steps), max(steps))
                for node in host.nodes.values():
                    with contextlib.suppress(Exception):  # best effort at exit
                        node.telemetry()
                if stats_dir is not None:
                    stats_dir.mkdir(parents=True, exist_ok=True)
                    for z, s in stats.items():
                        (stats_dir / f"zone-{z}.json").write_text(json.dumps(s, indent=2) + "\n")
    return host.stats() if host is not None else {}
