"""Zone hosts on the in-memory bus: one session running several zones (``ZoneHost``) is, for the plant
and for every other zone, the same as one node per zone: a host of all six zones, and a host of three
beside three single nodes, equal ``simulate`` to 1e-9; the host decodes each State once, and each plan
of another host's zone once (subscribed to once; none of its own zones' plans, which it hands over),
dropping a bad one for each reader; a host that dies leaves each of its zones to its own failsafe while
the rest of the building runs on; ``--part`` splits the zones into contiguous, near-equal slices."""

from __future__ import annotations

import numpy as np
import pytest
from test_node_machines import (
    PLANT_DEADLINE_S,
    STATE,
    STEPS,
    ZONE_DEADLINE_S,
    B,
    _reference,
    _scenario,
    _state_k,
    assert_equals_simulate,
)

from building.transport.memory import ManualClock, MemoryNetwork
from building.wire import keys
from building.wire.messages import Plan, State
from plant_sim.node import PlantNode, PlantOptions
from zone_controller.host import ZoneHost, part_of
from zone_controller.node import ZoneError, ZoneNode


class Campus:
    """A plant, zone hosts and single zone nodes on one in-memory network."""

    def __init__(self, groups: list[list[str]]) -> None:
        self.scn = _scenario()
        self.clock = ManualClock()
        self.net = MemoryNetwork(self.clock)
        self.hosts: list[ZoneHost] = []
        self.singles: dict[str, ZoneNode] = {}
        for i, g in enumerate(groups):
            if len(g) == 1:
                bus = self.net.session(g[0])
                n = ZoneNode(bus, self.scn, g[0], B, deadline_s=ZONE_DEADLINE_S, clock=self.clock)
                n.declare()
                n.announce()
                self.singles[g[0]] = n
            else:
                bus = self.net.session(f"host{i}")
                h = ZoneHost(bus, self.scn, g, B, deadline_s=ZONE_DEADLINE_S, clock=self.clock)
                h.declare()
                h.announce()
                self.hosts.append(h)
        opts = PlantOptions(B, deadline_s=PLANT_DEADLINE_S)
        self.plant = PlantNode(self.net.session("plant"), self.scn, opts, clock=self.clock)
        self.plant.declare()
        self.plant.announce()
        self.net.pump()
        assert self.plant.zones_up

    def settle(self) -> None:
        tickers = [
            t
            for t in (self.plant, *self.hosts, *self.singles.values())
            if t.bus.open  # type: ignore[attr-defined]
        ]
        self.net.settle(tickers, until=lambda: self.plant.finished)


@pytest.mark.parametrize(
    "groups",
    [
        [["central", "west", "east", "north", "above", "below"]],
        [["central", "west", "east"], ["north"], ["above"], ["below"]],
        [["west", "north"], ["central", "above"], ["east", "below"]],
    ],
    ids=["one-host", "host-and-singles", "three-hosts"],
)
def test_zone_hosts_equal_one_node_per_zone_and_simulate(groups: list[list[str]]) -> None:
    c = Campus(groups)
    c.plant.start()
    c.settle()
    assert c.plant.finished
    assert c.clock() == 0.0  # no deadline was ever needed: every plan and command in time
    assert_equals_simulate(c.plant.rec, _reference())
    for h in c.hosts:
        assert h.states_in == STEPS  # one State a step for the whole host
        for z, s in h.stats().items():
            assert s["steps"] == STEPS, z
            assert s["stale_plans"] == 0, z
            assert not s["drops"], (z, s["drops"])


def test_a_host_that_dies_leaves_its_zones_to_their_failsafe() -> None:
    c = Campus([["central", "west", "east"], ["north", "above", "below"]])
    k_gone = 30
    c.net.hold(STATE, where=_state_k(k_gone))
    c.plant.start()
    c.net.pump()
    dead = c.hosts.pop(1)
    dead.bus.close()  # type: ignore[attr-defined]  # the process is gone: its three tokens go
    c.net.release()
    c.settle()
    p = c.plant
    assert p.finished
    fs = p.rec.num["failsafe"]
    for z in ("north", "above", "below"):
        assert np.all(fs[k_gone:, c.scn.zone_index(z)] == 1), z
        assert p.lockstep.failsafe_steps[z] == STEPS - k_gone
    for z in ("central", "west", "east"):
        assert fs[:, c.scn.zone_index(z)].sum() == 0, z
    assert_equals_simulate(p.rec, _reference(), upto=k_gone)
    central = c.hosts[0].nodes["central"]
    assert central.stale_plans == 3 * (STEPS - k_gone)  # north's, above's and below's plans missing


def test_a_bad_state_is_dropped_by_each_zone_of_the_host() -> None:
    c = Campus([["central", "west", "east", "north", "above", "below"]])
    short = State(1, 0, 0.0, c.scn.zone_names, (21.0,) * 6, (5.0,) * 3)  # a forecast shorter than n_pred
    c.net.inject(STATE, short.to_bytes())
    c.net.inject(STATE, b"\x93garbage")
    c.net.pump()
    for z, s in c.hosts[0].stats().items():
        assert s["drops"] == {"bad state": 2}, (z, s["drops"])


def test_part_of_splits_in_order() -> None:
    names = [f"z{i}" for i in range(10)]
    parts = [part_of(names, f"{i}/3") for i in (1, 2, 3)]
    assert parts == [names[0:4], names[4:7], names[7:10]]
    assert part_of(names, "1/1") == names
    assert [len(part_of(names, f"{i}/20")) for i in range(1, 21)] == [1] * 10 + [0] * 10
    for bad in ("0/3", "4/3", "a/b", "3"):
        with pytest.raises(ValueError, match="--part"):
            part_of(names, bad)


def test_a_host_refuses_unknown_and_repeated_zones() -> None:
    net = MemoryNetwork(ManualClock())
    with pytest.raises(ZoneError, match=r"zone 'nope' is not in scenario"):
        ZoneHost(net.session("h"), _scenario(), ["central", "nope"], B)
    with pytest.raises(ZoneError, match="listed twice"):
        ZoneHost(net.session("h"), _scenario(), ["central", "central"], B)


def _plan_subscriptions(c: Campus, host: ZoneHost) -> list[str]:
    return [d.key for d in c.net._subs if d.bus is host.bus and d.key.endswith("/plan")]


def test_a_host_subscribes_once_to_each_plan_of_another_hosts_zone_and_hands_its_own_over() -> None:
    groups = [["west", "north"], ["central", "above"], ["east", "below"]]
    c = Campus(groups)
    for h, g in zip(c.hosts, groups, strict=True):
        remote = {n for z in g for n in h.nodes[z].neighbours} - set(g)
        subs = _plan_subscriptions(c, h)
        assert sorted(subs) == sorted(keys.zone_plan(B, n) for n in remote)  # each once, none of its own
    c.plant.start()
    c.settle()
    assert c.plant.finished
    assert_equals_simulate(c.plant.rec, _reference())
    h0, h1, h2 = c.hosts
    # west and north read central's plan: one delivery a step for both; nothing of theirs is read here
    assert (h0.plans_in, h0.plans_handed) == (STEPS, 0)
    # central reads west, east, north, below from elsewhere; central and above read each other here
    assert (h1.plans_in, h1.plans_handed) == (4 * STEPS, 2 * STEPS)
    assert (h2.plans_in, h2.plans_handed) == (STEPS, 0)
    for h in c.hosts:
        for z, node in h.nodes.items():
            assert node.stale_plans == 0, z
            assert node.msgs_in == STEPS * (1 + len(node.neighbours)), z  # a State and each plan, once


def test_a_bad_plan_from_another_host_is_dropped_by_each_of_its_readers() -> None:
    c = Campus([["west", "north"], ["central", "above"], ["east", "below"]])
    h0 = c.hosts[0]
    n_pred = c.scn.zones[c.scn.zone_index("central")].controller.n_pred
    central = keys.zone_plan(B, "central")
    c.net.inject(central, b"\x93garbage")
    c.net.inject(central, Plan(1, "east", 0, 21.0, (21.0,) * n_pred).to_bytes())  # east's on central's key
    c.net.inject(central, Plan(1, "central", 0, 21.0, (99.0,) * n_pred).to_bytes())  # beyond the air range
    c.net.inject(central, Plan(1, "central", 0, 21.0, (21.0,) * (n_pred + 1)).to_bytes())  # too long
    c.net.pump()
    assert h0.plans_in == 4  # each delivered once to the host
    for z in ("west", "north"):
        assert h0.nodes[z].drops.counts() == {"bad plan": 2, "foreign": 1, "implausible": 1}, z
        assert h0.nodes[z].msgs_in == 4, z


def test_a_host_drops_an_implausible_state_only_for_the_zones_that_read_the_bad_value() -> None:
    # the host checks a State's ranges once for all its zones; with one room out of the air range each
    # zone still checks its own room and its neighbours' (west: itself and central read it)
    c = Campus([["central", "west", "east", "north", "above", "below"]])
    h = c.hosts[0]
    names = c.scn.zone_names
    n_fc = max(z.controller.n_pred for z in c.scn.zones)
    rooms = tuple(99.0 if z == "west" else 21.0 for z in names)
    c.net.inject(STATE, State(7, 0, 0.0, names, rooms, (5.0,) * n_fc).to_bytes())
    c.net.pump()
    for z, node in h.nodes.items():
        if z in ("west", "central"):
            assert node.drops.counts() == {"implausible": 1}, z
            assert node.k_cur == -1, z
        else:
            assert not node.drops.counts(), (z, node.drops.counts())
            assert (node.run, node.k_cur) == (7, 0), z
    # a forecast out of the range: every zone drops it
    c2 = Campus([["central", "west", "east", "north", "above", "below"]])
    hot = (5.0,) * (n_fc - 1) + (99.0,)
    c2.net.inject(STATE, State(7, 0, 0.0, names, (21.0,) * len(names), hot).to_bytes())
    c2.net.pump()
    for z, node in c2.hosts[0].nodes.items():
        assert node.drops.counts() == {"implausible": 1}, z
