"""The real plant and zone state machines (``PlantNode``, ``ZoneNode``: what the processes run) driven
over the in-memory bus, in this process, with a manual clock: a normal run, a second run, late and
duplicated messages, a lost plan, a zone restarted mid-run, the plant gone, a zone gone, malformed
payloads, States past the scenario's end (a gateway that never stops), zones in another order. Every
run that should match ``orchestrator.simulate.simulate`` is compared with it to 1e-9 on every recorded
column but the compute time.
"""

from __future__ import annotations

import dataclasses as dc
import functools
import logging
import re
from collections.abc import Callable
from typing import Any

import msgpack
import msgspec
import numpy as np
import pytest

from building.scenario import Scenario, builtin_text, parse_scenario
from building.scenario.series import compile_series, forecast_window, horizon_extra
from building.transport.memory import ManualClock, MemoryBus, MemoryNetwork
from building.wire import keys
from building.wire.messages import SCHEMA_VERSION, Command, History, HistoryRow, Plan, State
from orchestrator.simulate import simulate
from plant_sim.node import PlantNode, PlantOptions
from plant_sim.timeseries import NUM_FIELDS, Recorder
from zone_controller.controller import NeighbourPlan
from zone_controller.node import ZoneNode

B = "unit"
STEPS = 96  # 13.3 h of the default building at dt = 500 s: the morning's occupancy starts included
ZONE_DEADLINE_S = 1.0
PLANT_DEADLINE_S = 2.0
STATE = keys.plant_state(B)


@functools.cache
def _scenario() -> Scenario:
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {STEPS * 500.0:.1f}", builtin_text("paper-six-offices")
    )
    return parse_scenario(text, "unit")


@functools.cache
def _reference() -> Recorder:
    return simulate(_scenario()).recorder


def _step_of(payload: bytes) -> int:
    """k of a State ``[tag, run, k, ...]``, Plan or Command ``[tag, run, zone, k, ...]``."""
    doc = msgpack.unpackb(payload)
    return int(doc[2] if doc[0].startswith("state/") else doc[3])


def _state_k(k: int, run: int | None = None) -> Callable[[bytes], bool]:
    def where(payload: bytes) -> bool:
        st = State.from_bytes(payload)
        return st.k == k and (run is None or st.run == run)

    return where


def assert_equals_simulate(rec: Recorder, ref: Recorder, upto: int | None = None) -> None:
    """Every recorded column but compute_s and rejected (what the plant refused: see the tests of it)
    equal to 1e-9 (steps < ``upto``, default all)."""
    n = ref.n_done if upto is None else upto
    assert rec.n_done >= n
    np.testing.assert_allclose(rec.t_out_c[:n], ref.t_out_c[:n], rtol=0, atol=1e-9)
    for f in NUM_FIELDS:
        if f not in ("compute_s", "rejected"):
            np.testing.assert_allclose(rec.num[f][:n], ref.num[f][:n], rtol=0, atol=1e-9, err_msg=f)
    for f, rows in rec.text.items():
        assert rows[:n] == ref.text[f][:n], f


class Building:
    """A plant and the six zone nodes on one in-memory network with a manual clock."""

    def __init__(
        self,
        order: tuple[str, ...] | None = None,
        before_zone: Callable[[MemoryNetwork, str], None] | None = None,
    ) -> None:
        """The zones come up in ``order`` (default the scenario's), ``before_zone(net, z)`` called
        before each (to set faults up)."""
        self.scn = _scenario()
        self.clock = ManualClock()
        self.net = MemoryNetwork(self.clock)
        self.zones = {}
        for z in order or self.scn.zone_names:
            if before_zone is not None:
                before_zone(self.net, z)
            self.zones[z] = self.zone(z)
        self.plant: PlantNode | None = None
        self.n_plants = 0

    def zone(self, z: str, name: str | None = None) -> ZoneNode:
        n = ZoneNode(
            self.net.session(name or z), self.scn, z, B, deadline_s=ZONE_DEADLINE_S, clock=self.clock
        )
        n.declare()
        n.announce()
        return n

    def new_plant(self, *, start: bool = True, scn: Scenario | None = None, **opts: Any) -> PlantNode:
        """A plant of ``scn`` (default the zones' scenario: a longer one, or its zones in another
        order, is what a gateway may run); ``opts`` go to its ``PlantOptions``."""
        self.n_plants += 1
        p = PlantNode(
            self.net.session(f"plant{self.n_plants}"),
            scn or self.scn,
            PlantOptions(B, deadline_s=PLANT_DEADLINE_S, **opts),
            clock=self.clock,
        )
        p.declare()
        p.announce()
        self.net.pump()  # the zones' tokens (history)
        assert p.zones_up
        self.plant = p
        if start:
            p.start()
        return p

    def nodes(self) -> list[PlantNode | ZoneNode]:
        return [n for n in (self.plant, *self.zones.values()) if n is not None and n.bus.open]  # type: ignore[attr-defined]

    def settle(self) -> None:
        """Run until the plant has finished (or nothing is left to do), applying deadlines."""
        p = self.plant
        self.net.settle(self.nodes(), until=(lambda: p.finished) if p is not None else None)

    def drops(self) -> dict[str, dict[str, int]]:
        out = {z: n.drops.counts() for z, n in self.zones.items()}
        if self.plant is not None:
            out["plant"] = self.plant.drops.counts()
        return out


def test_a_plan_that_missed_a_neighbour_not_yet_known_is_resent_when_its_token_comes() -> None:
    """West publishes Plan(0) before its session knows that central listens (central's token, which
    follows central's subscriptions, reaches west late; the plan is lost on the way): when the token
    comes, west re-sends the plan, and central commands step 0 without waiting for its deadline."""

    def faults(net: MemoryNetwork, z: str) -> None:
        if z == "central":
            net.hold(keys.alive(B, "zone", "central"), to="west")
            net.drop(keys.zone_plan(B, "west"), to="central", where=lambda d: _step_of(d) == 0)

    bld = Building(order=("west", "central", "east", "north", "above", "below"), before_zone=faults)
    p = bld.new_plant()
    bld.net.pump()
    central, west = bld.zones["central"], bld.zones["west"]
    assert central.waiting_k == 0
    assert 0 not in central.plans["west"]  # west's Plan(0) was lost
    assert bld.net.release() == 1  # central's token reaches west
    bld.settle()
    assert p.finished
    assert bld.clock() == 0.0  # no deadline was needed
    assert (west.plans_resent, central.stale_plans) == (1, 0)
    assert sum(n.plans_resent for n in bld.zones.values()) == 1
    assert_equals_simulate(p.rec, _reference())


def test_a_resent_plan_that_had_arrived_is_no_drop() -> None:
    """The same with west's Plan(0) delivered after all (a router knew central's subscriber): the
    re-sent copy is counted as ``plans_again`` at central, not as a dropped duplicate."""

    def faults(net: MemoryNetwork, z: str) -> None:
        if z == "central":
            net.hold(keys.alive(B, "zone", "central"), to="west")

    bld = Building(order=("west", "central", "east", "north", "above", "below"), before_zone=faults)
    p = bld.new_plant()
    bld.net.pump()
    assert bld.net.release() == 1
    bld.settle()
    central, west = bld.zones["central"], bld.zones["west"]
    assert (west.plans_resent, central.plans_again) == (1, 1)
    assert not any(bld.drops().values())
    assert_equals_simulate(p.rec, _reference())


def test_normal_run_equals_simulate() -> None:
    bld = Building()
    p = bld.new_plant()
    bld.settle()
    assert p.finished
    assert bld.clock() == 0.0  # no deadline was ever needed
    assert_equals_simulate(p.rec, _reference())
    assert not any(bld.drops().values())
    assert all(z.steps == STEPS and z.stale_plans == 0 and z.run == p.run_id for z in bld.zones.values())


def test_second_run_resets_the_zones_and_equals_simulate(caplog: pytest.LogCaptureFixture) -> None:
    bld = Building()
    p1 = bld.new_plant()
    bld.settle()
    p1.bus.close()  # type: ignore[attr-defined]
    p2 = bld.new_plant(start=False)
    assert p2.run_id != p1.run_id
    # west sees run 2's first State last: central's Plan(0) of run 2 reaches it first and is kept
    bld.net.hold(STATE, to="west", where=_state_k(0, p2.run_id))
    with caplog.at_level(logging.INFO):
        p2.start()
        bld.net.pump()
        assert bld.zones["west"].run == p1.run_id
        bld.net.release()
        bld.settle()
    assert p2.finished
    assert bld.clock() == 0.0  # west did not wait for central's Plan(0): it had kept it
    assert_equals_simulate(p2.rec, _reference())
    assert not any(bld.drops().values())
    for z, n in bld.zones.items():
        assert (n.run, n.runs_seen, n.steps, n.stale_plans) == (p2.run_id, 2, 2 * STEPS, 0), z
    assert sum("resetting" in r.getMessage() for r in caplog.records) == 6


def test_a_new_run_forgets_a_zone_hosts_batch_results_of_the_run_before() -> None:
    """A zone host's batch leaves a zone its plan and command of step k (``planned``, ``commanded``,
    keyed by k only); one left behind (a host that failed between the batch and the zone's step) must
    not be taken for step k of the next run, which starts at 0 again."""
    bld = Building()
    p1 = bld.new_plant()
    bld.settle()
    p1.bus.close()  # type: ignore[attr-defined]
    west = bld.zones["west"]
    west.planned[0] = NeighbourPlan(k=0, t_room_c=99.0, t_pred_c=np.full(west.logic.n_pred, 99.0))
    west.commanded[0] = Command(p1.run_id, "west", 0, 60.0, 60.0, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0)
    p2 = bld.new_plant()
    bld.settle()
    assert p2.finished
    assert_equals_simulate(p2.rec, _reference())
    assert not west.planned
    assert not west.commanded


def test_late_and_duplicated_messages_are_dropped_and_change_nothing() -> None:
    bld = Building()
    seen: list[bytes] = []
    spy = bld.net.session("spy")
    spy.subscribe(STATE, lambda k, p: seen.append(p))
    bld.net.duplicate(STATE, where=_state_k(5))
    bld.net.duplicate(keys.zone_plan(B, "central"), where=lambda p: _step_of(p) == 7)
    bld.net.duplicate(keys.zone_command(B, "north"), where=lambda p: _step_of(p) == 9)
    p = bld.new_plant()
    state3_sent = False

    def replay_state3(key: str, payload: bytes) -> None:  # at step 12, State(3) comes again
        nonlocal state3_sent
        if _step_of(payload) == 12 and not state3_sent:
            state3_sent = True
            bld.net.inject(STATE, seen[3])

    spy.subscribe(STATE, replay_state3)
    bld.settle()
    assert_equals_simulate(p.rec, _reference())
    for z, n in bld.zones.items():
        assert n.drops.counts() == {"duplicate": 1, "late": 1}, z  # State(5) twice, State(3) late
        # central's plan twice, the same plan: every other zone is its neighbour and holds it once
        assert n.plans_again == int(z != "central"), z
    assert p.drops.counts() == {"duplicate": 1}
    rej = p.rec.num["rejected"][:STEPS]
    assert rej.sum() == 1
    assert rej[9, p.idx["north"]] == 1
    assert p.stats()["rejected_messages"] == {z: int(z == "north") for z in p.names}


def test_a_lost_plan_is_replaced_at_the_deadline_and_counted_stale() -> None:
    bld = Building()
    k_lost = 40
    bld.net.drop(keys.zone_plan(B, "central"), to="west", where=lambda p: _step_of(p) == k_lost)
    p = bld.new_plant()
    bld.settle()
    assert p.finished
    assert bld.clock() == ZONE_DEADLINE_S  # west waited once, for its deadline (not the plant's)
    west = bld.zones["west"]
    assert west.stale_plans == 1
    wi = bld.scn.zone_index("west")
    stale = p.rec.num["stale"]
    assert stale[k_lost, wi] == 1
    assert stale.sum() == 1
    assert not p.rec.num["failsafe"].any()
    assert_equals_simulate(p.rec, _reference(), upto=k_lost)  # the same run up to the lost plan


@pytest.mark.parametrize("n_lost", [1, 2])
def test_after_lost_plans_the_newest_earlier_plan_is_shifted_on(n_lost: int) -> None:
    """Plans of central for steps K (and K+1) lost on their way to west: west uses central's Plan(K−1),
    shifted, in every phase until a plan of central arrives again (never "no plan at all")."""
    bld = Building()
    k_lost = 40
    lost = set(range(k_lost, k_lost + n_lost))
    bld.net.drop(keys.zone_plan(B, "central"), to="west", n=n_lost, where=lambda p: _step_of(p) in lost)
    west = bld.zones["west"]
    seen: list[tuple[str, int, int | None]] = []
    plan0, command0 = west.logic.plan, west.logic.command

    def plan(nb: Any) -> Any:
        seen.append(("plan", west.k_cur, None if nb["central"] is None else nb["central"].k))
        return plan0(nb)

    def command(nb: Any) -> Any:
        seen.append(("command", west.k_cur, None if nb["central"] is None else nb["central"].k))
        return command0(nb)

    west.logic.plan, west.logic.command = plan, command  # type: ignore[method-assign]
    bld.new_plant()
    bld.settle()
    used = {(phase, k): nb_k for phase, k, nb_k in seen if k_lost <= k <= k_lost + n_lost}
    for k in range(k_lost, k_lost + n_lost):
        assert used[("command", k)] == k_lost - 1, (k, used)  # its own plan lost: the one before
        assert used[("plan", k + 1)] == k_lost - 1, (k, used)  # the previous step's: lost too
    assert used[("command", k_lost + n_lost)] == k_lost + n_lost  # the plans come again
    assert west.stale_plans == n_lost


def _spy_plans(bld: Building, zone: str) -> list[tuple[int, tuple[float, ...]]]:
    out: list[tuple[int, tuple[float, ...]]] = []
    bld.net.session(f"spy-{zone}").subscribe(
        keys.zone_plan(B, zone), lambda k, p: out.append((Plan.from_bytes(p).k, Plan.from_bytes(p).t_pred_c))
    )
    return out


def test_a_zone_restarted_mid_run_replays_the_history_and_commands_as_if_never_gone() -> None:
    """A new west process starts between two steps, while the old one still holds the token (a
    restart faster than the lease): it gets its neighbours' plans of step K−1, then State(K) of a
    run under way, resyncs from the plant's history, and its plans and commands are those of an
    uninterrupted run (the run stays equal to simulate)."""
    ref_bld = Building()
    ref_plans = _spy_plans(ref_bld, "west")
    ref_bld.new_plant()
    ref_bld.settle()

    bld = Building()
    plans = _spy_plans(bld, "west")
    k_join = 30
    bld.net.hold(STATE, where=_state_k(k_join - 1))
    p = bld.new_plant()
    bld.net.pump()  # up to State(K−1), held
    west2 = bld.zone("west", "west2")  # subscribed now: gets the plans of K−1, not State(K−1)
    bld.net.hold(STATE, where=_state_k(k_join))
    bld.net.release()
    bld.net.pump()  # step K−1 done by the old west; State(K) held
    old = bld.zones["west"]
    assert old.last_k == k_join - 1
    assert list(west2._ahead[p.run_id]["central"]) == [k_join - 1]  # kept for a run not begun here
    old.bus.close()  # type: ignore[attr-defined]
    bld.zones["west"] = west2
    bld.net.release()
    bld.settle()
    assert p.finished
    assert west2.resynced_at == [k_join]
    assert west2.steps == STEPS - k_join
    assert not p.rec.num["failsafe"].any()
    assert_equals_simulate(p.rec, _reference())
    assert plans == ref_plans  # old west's up to K−1, then west2's: bit for bit
    assert not any(bld.drops().values())


def test_resync_waits_for_a_lost_query_and_refuses_another_runs_history(
    caplog: pytest.LogCaptureFixture,
) -> None:
    scn = _scenario()
    names = scn.zone_names
    series = compile_series(scn, horizon_extra(scn))
    n_fc = max(z.controller.n_pred for z in scn.zones)
    ref = _reference()

    def state(run: int, k: int) -> bytes:
        fc = forecast_window(series, scn, k, n_fc)
        return State(
            run, k, k * scn.dt_s, names, tuple(ref.num["t_room_c"][k].tolist()), tuple(fc.tolist())
        ).to_bytes()

    def history(run: int, k_end: int) -> bytes:
        rows = tuple(
            HistoryRow(
                k,
                tuple(ref.num["t_room_c"][k].tolist()),
                float(ref.t_out_c[k]),
                tuple(ref.num["t_supply_c"][k].tolist()),
                tuple(ref.num["v"][k].tolist()),
                tuple(ref.text["mode"][k]),
                tuple(forecast_window(series, scn, k, n_fc).tolist()),
            )
            for k in range(k_end)
        )
        return History(run, names, rows).to_bytes()

    clock = ManualClock()
    net = MemoryNetwork(clock)
    fake = net.session("fake-plant")
    served: list[int] = []
    fake.serve(keys.plant_history(B), lambda q: q.reply(history(served[0], 3)))
    plans: list[Plan] = []
    fake.subscribe(keys.all_plans(B), lambda k, p: plans.append(Plan.from_bytes(p)))
    zone = ZoneNode(net.session("west"), scn, "west", B, deadline_s=ZONE_DEADLINE_S, clock=clock)
    zone.declare()
    zone.announce()
    pub = fake.publisher(STATE)
    # 1. a history of another run: start cold at once, with a warning
    served.append(999)
    with caplog.at_level(logging.WARNING):
        pub.put(state(7, 3))
        net.pump()
    assert "is of run 999, not 7" in caplog.text
    assert zone.resynced_at == []
    assert [(x.run, x.k) for x in plans] == [(7, 3)]
    # 2. a new run whose first history query is lost: the query times out, the zone asks again
    served[0] = 8
    net.drop(keys.plant_history(B))
    pub.put(state(8, 3))
    net.settle([zone], until=lambda: len(plans) == 2)
    assert clock() >= 2.0  # the query's timeout, then one retry
    assert zone.resynced_at == [3]
    assert (plans[-1].run, plans[-1].k) == (8, 3)


def test_the_plant_gone_zones_keep_serving_and_reset_on_the_next_run() -> None:
    bld = Building()
    seen: list[bytes] = []
    bld.net.session("spy").subscribe(STATE, lambda k, p: seen.append(p))
    central_plans: list[bytes] = []
    bld.net.session("spy2").subscribe(keys.zone_plan(B, "central"), lambda k, p: central_plans.append(p))
    k_gone = 20
    bld.net.hold(STATE, where=_state_k(k_gone))
    p1 = bld.new_plant()
    bld.net.pump()
    p1.bus.close()  # type: ignore[attr-defined]  # the plant dies with State(K) on the wire
    bld.net.release()
    bld.settle()  # the zones answer State(K) (to nobody), then wait
    assert all(n.last_k == k_gone for n in bld.zones.values())
    p2 = bld.new_plant()
    bld.settle()
    assert p2.finished
    assert_equals_simulate(p2.rec, _reference())
    bld.net.inject(STATE, seen[5])  # a State and a Plan of the dead plant's run, arriving late
    bld.net.inject(keys.zone_plan(B, "central"), central_plans[5])
    bld.net.pump()
    for z, n in bld.zones.items():
        assert (n.run, n.runs_seen, n.stale_plans) == (p2.run_id, 2, 0), z
        assert n.drops.counts() == {"other run": 1 if z == "central" else 2}, z


def test_a_zone_gone_is_held_by_the_plant_failsafe() -> None:
    bld = Building()
    k_gone = 25
    bld.net.hold(STATE, where=_state_k(k_gone))
    p = bld.new_plant()
    bld.net.pump()
    bld.zones["east"].bus.close()  # type: ignore[attr-defined]  # east dies: its token goes
    del bld.zones["east"]
    bld.net.release()
    bld.settle()
    assert p.finished
    assert bld.clock() == 0.0  # nobody waits for a zone that is gone
    ei = bld.scn.zone_index("east")
    fs = p.rec.num["failsafe"]
    assert fs[:k_gone].sum() == 0
    assert np.all(fs[k_gone:, ei] == 1)
    assert np.delete(fs, ei, axis=1).sum() == 0
    assert p.lockstep.failsafe_steps["east"] == STEPS - k_gone
    held = p.rec.num["t_supply_c"][k_gone - 1, ei]
    np.testing.assert_array_equal(p.rec.num["t_supply_c"][k_gone:, ei], held)
    assert set(p.rec.text["mode"][k][ei] for k in range(k_gone, STEPS)) == {"failsafe"}
    assert bld.zones["central"].stale_plans == STEPS - k_gone  # east's plan missing every step
    assert_equals_simulate(p.rec, _reference(), upto=k_gone)


def _junk(run: int, k: int) -> list[tuple[str, bytes]]:
    """Malformed and foreign payloads for step k of run ``run``, with the key each arrives on."""
    zones = list(_scenario().zone_names)
    rng = np.random.default_rng(k)
    st = State(run, k, 0.0, tuple(zones), (21.0,) * 6, (5.0,) * 20)
    doc = msgpack.unpackb(st.to_bytes())  # [tag, run, k, t_s, zones, t_room_c, t_out_forecast_c]
    plan = Plan(run, "west", k, 21.0, (21.0,) * 20)
    pdoc = msgpack.unpackb(plan.to_bytes())
    cmd = Command(run, "west", k, 35.0, 35.0, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0)
    cdoc = msgpack.unpackb(cmd.to_bytes())
    pk = msgpack.packb
    return [
        (STATE, rng.bytes(40)),
        (STATE, pk([f"state/{SCHEMA_VERSION + 1}", *doc[1:]])),
        (STATE, pk([*doc[:5], [float("nan")] * 6, doc[6]])),
        (STATE, pk([*doc[:4], ["a", "b", "c", "d", "e", "f"], *doc[5:]])),  # another building's zones
        (STATE, b""),
        (keys.zone_plan(B, "central"), rng.bytes(17)),
        (keys.zone_plan(B, "central"), pk([*pdoc[:5], [21.0] * 19])),  # a horizon too short
        (keys.zone_plan(B, "east"), plan.to_bytes()),  # west's plan on east's key: foreign
        (keys.zone_command(B, "east"), cmd.to_bytes()),  # west's command on east's key: foreign
        (keys.zone_command(B, "central"), pk([*cdoc[:2], "central", cdoc[3], float("nan"), *cdoc[5:]])),
        (keys.zone_command(B, "north"), pk([99, *cdoc[1:]])),
        (keys.zone_command(B, "north"), rng.bytes(64)),
    ]


def test_malformed_payloads_are_dropped_counted_and_change_nothing() -> None:
    bld = Building()
    sent = 0

    def inject(key: str, payload: bytes) -> None:
        nonlocal sent
        try:
            st = State.from_bytes(payload)
        except ValueError:
            return  # our own junk
        if st.zones == bld.scn.zone_names and st.k % 3 == 0:
            for k, data in _junk(st.run, st.k):
                bld.net.inject(k, data)
                sent += 1

    bld.net.session("stranger").subscribe(STATE, inject)
    p = bld.new_plant()
    bld.settle()
    assert sent > 300
    assert_equals_simulate(p.rec, _reference())
    assert bld.clock() == 0.0
    drops = bld.drops()
    assert set(drops["plant"]) == {"bad command", "foreign"}
    n = STEPS // 3
    for z in bld.scn.zone_names:
        assert drops[z]["bad state"] == 4 * n, z
        # the other building's state; central also listens to east's key (west's plan on it)
        assert drops[z]["foreign"] == (2 * n if z == "central" else n), z
        assert drops[z].get("bad plan", 0) == (0 if z == "central" else 2 * n), z  # central's plan
    assert drops["plant"] == {"bad command": 3 * n, "foreign": n}


def test_messages_without_a_run_id_are_dropped() -> None:
    """Run id 0 (NO_RUN) is never a plant's: a fresh zone takes no such State nor Plan."""
    scn = _scenario()
    net = MemoryNetwork()
    zone = ZoneNode(net.session("west"), scn, "west", B, clock=net.clock)
    zone.declare()
    zone.announce()
    net.inject(STATE, State(0, 0, 0.0, scn.zone_names, (21.0,) * 6, (5.0,) * 20).to_bytes())
    net.inject(keys.zone_plan(B, "central"), Plan(0, "central", 0, 21.0, (21.0,) * 20).to_bytes())
    net.pump()
    assert zone.drops.counts() == {"other run": 2}
    assert zone.steps == 0
    assert zone.stats()["run"] is None


def test_plans_for_far_future_steps_are_dropped_and_the_books_stay_small() -> None:
    """A stranger floods central's plan key with 10,000 plans of the current run for steps beyond the
    window (k_cur + PLAN_AHEAD) and 10,000 plans of runs never begun: the zones' books stay at a
    handful of entries, the drops are counted ("future", "other run") and the run equals simulate."""
    from zone_controller.node import AHEAD_PLANS, AHEAD_RUNS, PLAN_AHEAD

    bld = Building()
    k_flood, n_flood = 10, 10_000
    sizes: list[int] = []
    flooded = False

    def books(n: ZoneNode) -> int:
        ahead = sum(len(b) for run in n._ahead.values() for b in run.values())
        return sum(len(b) for b in n.plans.values()) + ahead

    def flood(key: str, payload: bytes) -> None:
        nonlocal flooded
        st = State.from_bytes(payload)
        sizes.append(max(books(n) for n in bld.zones.values()))
        if st.k != k_flood or flooded:
            return
        flooded = True
        central = keys.zone_plan(B, "central")
        pred = (21.0,) * 20
        for j in range(n_flood):
            bld.net.inject(
                central, Plan(st.run, "central", k_flood + PLAN_AHEAD + 1 + j, 21.0, pred).to_bytes()
            )
            bld.net.inject(central, Plan(10**9 + j, "central", j, 21.0, pred).to_bytes())

    bld.net.session("stranger").subscribe(STATE, flood)
    p = bld.new_plant()
    bld.settle()
    assert flooded
    assert p.finished
    assert_equals_simulate(p.rec, _reference())
    n_nb = max(len(n.neighbours) for n in bld.zones.values())
    assert max(sizes) <= n_nb * (PLAN_AHEAD + 2) + AHEAD_RUNS * AHEAD_PLANS
    for z, n in bld.zones.items():
        if z == "central":
            assert not n.drops.counts(), z
            continue
        # the newest AHEAD_RUNS strangers' runs are still kept aside (one plan each)
        assert n.drops.counts() == {"future": n_flood, "other run": n_flood - AHEAD_RUNS}, z
        assert sum(len(b) for run in n._ahead.values() for b in run.values()) <= AHEAD_RUNS * AHEAD_PLANS
        assert all(len(b) <= PLAN_AHEAD + 2 for b in n.plans.values()), z


def test_a_zone_restarted_late_resyncs_from_the_bounded_history_window_in_chunks(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """The plant keeps only the last 24 steps (n_pred + 4) and serves at most 5 rows per reply: a west
    restarted at step 80 asks from 0, gets the window's oldest rows, asks again from where it got to
    until it reaches step 80, and its plans and commands are those of an uninterrupted run."""
    ref_bld = Building()
    ref_plans = _spy_plans(ref_bld, "west")
    ref_bld.new_plant()
    ref_bld.settle()

    bld = Building()
    plans = _spy_plans(bld, "west")
    asked: list[int] = []
    bld.net.session("spy-history").serve(  # sees every query, answers none
        keys.plant_history(B), lambda q: asked.append(keys.parse_since(q.parameters))
    )
    k_join, window, per_reply = 80, 24, 5
    bld.net.hold(STATE, where=_state_k(k_join - 1))
    p = bld.new_plant(history_steps=window, history_reply_rows=per_reply)
    bld.net.pump()
    west2 = bld.zone("west", "west2")
    bld.net.hold(STATE, where=_state_k(k_join))
    bld.net.release()
    bld.net.pump()
    assert len(p._history) == window
    assert p._history[0][0] == k_join - window
    bld.zones["west"].bus.close()  # type: ignore[attr-defined]
    bld.zones["west"] = west2
    bld.net.release()
    with caplog.at_level(logging.INFO):
        bld.settle()
    assert p.finished
    assert west2.resynced_at == [k_join]
    assert f"replayed {window} steps before step {k_join}" in caplog.text
    k0 = k_join - window
    assert asked == [0, *range(k0 + per_reply, k_join, per_reply)]  # 0, then from where it got to
    assert len(p._history) == window
    assert not p.rec.num["failsafe"].any()
    assert_equals_simulate(p.rec, _reference())
    assert plans == ref_plans
    assert not any(bld.drops().values())


def test_history_replies_carry_the_kept_rows_from_since_at_most_so_many() -> None:
    net = MemoryNetwork()
    scn = _scenario()
    p = PlantNode(net.session("plant"), scn, PlantOptions(B, history_steps=10, history_reply_rows=4))
    p.declare()
    z = net.session("zone")
    replies: list[History] = []
    errors: list[tuple[str, ...]] = []
    p.start()
    for _ in range(25):  # steps 0 … 24 closed with every zone held (none alive)
        p._next_step()
    assert [r[0] for r in p._history] == list(range(15, 25))
    for since in (0, 15, 17, 23, 24, 25, 10**9):
        z.query(
            keys.history_selector(B, since),
            lambda b: replies.append(History.from_bytes(b)),
            errors.append,
            timeout_s=1.0,
        )
    net.pump()
    got = [[row.k for row in h.rows] for h in replies]
    assert got == [[15, 16, 17, 18], [15, 16, 17, 18], [17, 18, 19, 20], [23, 24], [24], [], []]
    assert errors == [()] * 7
    ref = p.rec
    row = replies[2].rows[0]
    assert row.t_room_c == tuple(ref.num["t_room_c"][17].tolist())
    assert row.t_out_forecast_c == tuple(p.lockstep.forecasts[17].tolist())
    assert row.mode == ("failsafe",) * 6


# ---- a gateway that never stops; zones matched by name (issue 13) ----------------------------------


def test_zones_run_for_as_long_as_states_arrive() -> None:
    """A plant that goes on for 3x the scenario's duration: every State is commanded, never a
    failsafe; over the scenario's span the run equals simulate, and beyond it equals simulate of a
    scenario that long (the zones read their schedules at each State's t_s, at any k)."""
    bld = Building()
    longer = dc.replace(bld.scn, duration_s=3 * bld.scn.duration_s)
    p = bld.new_plant(scn=longer)
    bld.settle()
    assert p.finished
    assert p.rec.n_done == 3 * STEPS
    assert not p.rec.num["failsafe"].any()
    assert bld.clock() == 0.0  # nobody waited for a deadline
    assert_equals_simulate(p.rec, _reference(), upto=STEPS)
    assert_equals_simulate(p.rec, simulate(longer).recorder)
    assert not any(bld.drops().values())
    assert all(z.steps == 3 * STEPS and z.last_k == 3 * STEPS - 1 for z in bld.zones.values())


def _gateway(zones: list[str] | None = None) -> tuple[MemoryNetwork, dict[str, ZoneNode], MemoryBus]:
    scn = _scenario()
    net = MemoryNetwork(ManualClock())
    nodes = {}
    for z in zones or scn.zone_names:
        n = ZoneNode(net.session(z), scn, z, B, deadline_s=ZONE_DEADLINE_S, clock=net.clock)
        n.declare()
        n.announce()
        nodes[z] = n
    return net, nodes, net.session("gateway")


def test_a_state_far_beyond_the_scenario_is_commanded() -> None:
    """k = 10^6 (t_s = k·dt_s, 15.9 years in): every zone starts cold (no history) and commands it,
    and the next step too."""
    scn = _scenario()
    net, zones, gw = _gateway()
    cmds: list[Command] = []
    gw.subscribe(keys.all_commands(B), lambda key, p: cmds.append(Command.from_bytes(p)))
    pub = gw.publisher(STATE)
    k0 = 10**6
    t_room = tuple(21.0 + 0.1 * i for i in range(6))
    pub.put(State(42, k0, k0 * scn.dt_s, scn.zone_names, t_room, (5.0,) * 20).to_bytes())
    net.settle(list(zones.values()), until=lambda: len(cmds) == 6)
    pub.put(State(42, k0 + 1, (k0 + 1) * scn.dt_s, scn.zone_names, t_room, (5.0,) * 20).to_bytes())
    net.settle(list(zones.values()), until=lambda: len(cmds) == 12)
    assert sorted((c.zone, c.k) for c in cmds) == sorted((z, k) for z in scn.zone_names for k in (k0, k0 + 1))
    for c in cmds:
        assert c.mode.startswith("gpc"), c
        cs = scn.zones[scn.zone_index(c.zone)].controller
        assert cs.t_supply_min_c <= c.t_supply_c <= cs.t_supply_max_c
    for z, node in zones.items():
        assert (node.steps, node.last_k, node.resynced_at) == (2, k0 + 1, []), z  # started cold
        assert not node.drops.counts(), z


def _history_and_state(order: list[str], k: int, run: int = 5) -> tuple[bytes, bytes]:
    """History of steps 0 … k−1 and State(k) of the reference run, per-zone lists in ``order``
    (a zone not in the scenario: 19 °C, its other values copied from the first zone)."""
    scn = _scenario()
    ref = _reference()
    series = compile_series(scn, horizon_extra(scn))
    n_fc = max(z.controller.n_pred for z in scn.zones)
    ix = [scn.zone_names.index(z) if z in scn.zone_names else -1 for z in order]

    def pick(row: np.ndarray, extra: float | None = None) -> tuple[float, ...]:
        return tuple(float(row[j]) if j >= 0 or extra is None else extra for j in ix)

    rows = tuple(
        HistoryRow(
            kk,
            pick(ref.num["t_room_c"][kk], 19.0),
            float(ref.t_out_c[kk]),
            pick(ref.num["t_supply_c"][kk], 19.0),
            pick(ref.num["v"][kk], 19.0),
            tuple(ref.text["mode"][kk][j] if j >= 0 else "gpc" for j in ix),
            tuple(forecast_window(series, scn, kk, n_fc).tolist()),
        )
        for kk in range(k)
    )
    fc = tuple(forecast_window(series, scn, k, n_fc).tolist())
    state = State(run, k, k * scn.dt_s, tuple(order), pick(ref.num["t_room_c"][k], 19.0), fc)
    return History(run, tuple(order), rows).to_bytes(), state.to_bytes()


def _resync_west(order: list[str], k: int) -> tuple[ZoneNode, list[Plan], list[Command]]:
    net, zones, gw = _gateway(["west"])
    history, state = _history_and_state(order, k)
    gw.serve(keys.plant_history(B), lambda q: q.reply(history))
    plans: list[Plan] = []
    cmds: list[Command] = []
    gw.subscribe(keys.all_plans(B), lambda key, p: plans.append(Plan.from_bytes(p)))
    gw.subscribe(keys.all_commands(B), lambda key, p: cmds.append(Command.from_bytes(p)))
    gw.publisher(STATE).put(state)
    west = zones["west"]
    net.settle([west], until=lambda: bool(cmds))
    return west, plans, cmds


def test_state_and_history_zones_are_matched_by_name_in_any_order() -> None:
    """The same State and History with the zones reversed, or with a zone the scenario does not
    have: west resyncs (matching the History's rows by name), plans and commands bit for bit as
    with the scenario's order."""
    names = list(_scenario().zone_names)
    k = 30
    runs = [_resync_west(order, k) for order in (names, names[::-1], ["lobby", *names[::-1]])]
    wi = names.index("west")
    ref = _reference()
    for west, plans, cmds in runs:
        assert west.resynced_at == [k]
        assert not west.drops.counts()
        assert [(p.k, p.zone) for p in plans] == [(k, "west")]
        assert [c.k for c in cmds] == [k]
        # alone on the network, west commands with its neighbours' plans missing (stale): close to,
        # not equal to, the reference's command
        assert cmds[0].stale == len(west.neighbours)
        assert cmds[0].t_supply_c == pytest.approx(ref.num["t_supply_c"][k, wi], abs=1e-6)
    for _, plans, cmds in runs[1:]:
        assert plans == runs[0][1]
        assert msgspec.structs.replace(cmds[0], compute_s=0.0) == msgspec.structs.replace(
            runs[0][2][0], compute_s=0.0
        )


def test_a_state_without_the_zone_or_a_neighbour_is_foreign() -> None:
    scn = _scenario()
    net, zones, gw = _gateway(["west"])
    west = zones["west"]
    pub = gw.publisher(STATE)
    for missing in ("west", *west.neighbours):
        order = [z for z in scn.zone_names if z != missing]
        pub.put(State(5, 0, 0.0, tuple(order), (21.0,) * len(order), (5.0,) * 20).to_bytes())
    net.pump()
    assert west.drops.counts() == {"foreign": 1 + len(west.neighbours)}
    assert west.steps == 0


def test_a_plant_with_its_zones_in_another_order_is_controlled_as_in_the_scenarios_order() -> None:
    """A whole run with a plant whose zones (and so every State and History) are reversed:
    the same run as simulate, zone by zone (matched by name)."""
    bld = Building()
    rev = dc.replace(bld.scn, zones=tuple(reversed(bld.scn.zones)))
    p = bld.new_plant(scn=rev)
    bld.settle()
    assert p.finished
    assert not p.rec.num["failsafe"].any()
    assert not any(bld.drops().values())
    ref = _reference()
    perm = [rev.zone_names.index(z) for z in bld.scn.zone_names]  # the plant's column of each zone
    np.testing.assert_allclose(p.rec.t_out_c, ref.t_out_c, rtol=0, atol=1e-9)
    for f in NUM_FIELDS:
        if f not in ("compute_s", "rejected"):
            np.testing.assert_allclose(p.rec.num[f][:, perm], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    for f, rows in p.rec.text.items():
        assert [[r[j] for j in perm] for r in rows] == [list(r) for r in ref.text[f]], f
