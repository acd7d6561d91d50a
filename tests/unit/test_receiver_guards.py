"""Defence at the receivers (issue 14), with the real plant and zone state machines on the in-memory bus:
the plant clips supply-air commands to the scenario's limits and records what it clipped or rejected,
zones refuse States and plans with implausible temperatures or far-off steps (and still follow a plant
that went on without them), a flood of queries is answered "busy" without touching the lockstep, and a
fuzz of 10,000 messages (malformed, foreign, and well-formed with absurd values) crashes nothing,
leaves every applied Tu within its limits and is accounted for message by message at the plant.
"""

from __future__ import annotations

import math

import numpy as np
from test_node_machines import STATE, STEPS, B, Building, _reference, _state_k, assert_equals_simulate

from building.wire import keys
from building.wire.messages import SCHEMA_VERSION, Command, Plan, State
from plant_sim.lockstep import CLIP_TOL_C
from plant_sim.node import QUERY_BURST
from zone_controller.node import STARVED_S, STATE_AHEAD


def _cmd(run: int, zone: str, k: int, tu: float, mode: str = "gpc") -> Command:
    return Command(run, zone, k, tu, tu, mode, 0, "skipped", 15.0, 35.0, 0, 0, 0.0)


def _limits(bld: Building) -> tuple[np.ndarray, np.ndarray]:
    cs = [z.controller for z in bld.scn.zones]
    return np.array([c.t_supply_min_c for c in cs]), np.array([c.t_supply_max_c for c in cs])


def test_commands_outside_the_supply_limits_are_clipped_and_recorded() -> None:
    """West's real commands are lost; a well-formed impostor answers every State with an absurd Tu."""
    bld = Building()
    absurd = [60.0, -40.0, 1e308, -1e308, 1e6, 35.5]
    bld.net.drop(keys.zone_command(B, "west"), n=10**9, where=lambda p: Command.from_bytes(p).mode != "fake")
    fake = bld.net.session("impostor")
    pub = fake.publisher(keys.zone_command(B, "west"))

    def answer(key: str, payload: bytes) -> None:
        st = State.from_bytes(payload)
        pub.put(_cmd(st.run, "west", st.k, absurd[st.k % len(absurd)], "fake").to_bytes())

    fake.subscribe(STATE, answer)
    p = bld.new_plant()
    bld.settle()
    assert p.finished
    wi = p.idx["west"]
    lo, hi = _limits(bld)
    tu = p.rec.num["t_supply_c"][:STEPS]
    expect = np.clip(np.array([absurd[k % len(absurd)] for k in range(STEPS)]), lo[wi], hi[wi])
    np.testing.assert_array_equal(tu[:, wi], expect)  # clipped to the limit exactly
    assert np.all(tu >= lo - CLIP_TOL_C)
    assert np.all(tu <= hi + CLIP_TOL_C)
    assert np.isfinite(p.rec.num["t_room_c"][:STEPS]).all()
    assert p.rec.num["t_room_c"][:STEPS].max() < 40.0  # 35 °C supply air at most
    clipped = p.rec.num["clipped"][:STEPS]
    assert clipped[:, wi].sum() == STEPS
    assert np.delete(clipped, wi, axis=1).sum() == 0
    assert p.stats()["clipped_steps"] == {z: STEPS if z == "west" else 0 for z in p.names}


def test_commands_of_another_zone_run_or_step_are_rejected_counted_and_change_nothing() -> None:
    bld = Building()
    sent = {"west": 0, "ghost": 0}

    def inject(key: str, payload: bytes) -> None:
        st = State.from_bytes(payload)
        west = keys.zone_command(B, "west")
        for data in (
            _cmd(st.run, "east", st.k, 20.0),  # east's name on west's key
            _cmd(st.run + 1, "west", st.k, 20.0),  # another run
            _cmd(st.run, "west", st.k + 10**6, 20.0),  # a step far ahead
        ):
            bld.net.inject(west, data.to_bytes())
            sent["west"] += 1
        bld.net.inject(keys.zone_command(B, "ghost"), _cmd(st.run, "ghost", st.k, 20.0).to_bytes())
        sent["ghost"] += 1

    bld.net.session("stranger").subscribe(STATE, inject)
    p = bld.new_plant()
    bld.settle()
    assert_equals_simulate(p.rec, _reference())
    assert p.drops.counts() == {"foreign": 2 * STEPS + STEPS, "other run": STEPS}
    rej = p.rec.num["rejected"][:STEPS]
    wi = p.idx["west"]
    # the impostors arrive before west's own command: all three in the open step's row
    np.testing.assert_array_equal(rej[:, wi], np.full(STEPS, 3.0))
    assert np.delete(rej, wi, axis=1).sum() == 0  # ghost is no zone: counted in drops only
    assert p.stats()["rejected_messages"] == {z: sent["west"] if z == "west" else 0 for z in p.names}


def test_zones_drop_implausible_and_far_off_states_and_plans() -> None:
    bld = Building()
    scn = bld.scn
    hot = keys.zone_plan(B, "central")

    def inject(key: str, payload: bytes) -> None:
        st = State.from_bytes(payload)
        if st.k % 4:
            return
        t = list(st.t_room_c)
        t[scn.zone_index("central")] = 1e6  # a temperature every zone reads: its own or a neighbour's
        bld.net.inject(
            STATE, State(st.run, st.k + 1, st.t_s, st.zones, tuple(t), st.t_out_forecast_c).to_bytes()
        )
        bld.net.inject(
            STATE, State(st.run, st.k + 1, st.t_s, st.zones, st.t_room_c, (-1e308,) * 20).to_bytes()
        )
        far = st.k + STATE_AHEAD + 2  # beyond the window even of a zone at step k + 1
        bld.net.inject(
            STATE, State(st.run, far, st.t_s, st.zones, st.t_room_c, st.t_out_forecast_c).to_bytes()
        )
        bld.net.inject(hot, Plan(st.run, "central", st.k, 21.0, (1e308,) * 20).to_bytes())

    bld.net.session("stranger").subscribe(STATE, inject)
    p = bld.new_plant()
    bld.settle()
    assert_equals_simulate(p.rec, _reference())
    n = STEPS // 4
    for z, node in bld.zones.items():
        want = {"implausible": 2 * n, "future": n}
        if z != "central":
            want["implausible"] += n  # central's plan: every other zone is its neighbour
        assert node.drops.counts() == want, z
        assert node.steps == STEPS


def test_a_zone_cut_off_for_long_follows_the_plant_again_through_a_resync() -> None:
    """West loses States 10 … 29 (the plant goes on, holding it); State 30 is far ahead of west's
    step 9, but nothing came for longer than STARVED_S: west resyncs from the history and commands."""
    bld = Building()
    bld.net.drop(STATE, n=20, to="west", where=lambda p: 10 <= State.from_bytes(p).k < 30)
    p = bld.new_plant()
    bld.settle()
    assert p.finished
    west = bld.zones["west"]
    assert bld.clock() >= STARVED_S
    assert west.resynced_at == [30]
    assert west.last_k == STEPS - 1
    fs = p.rec.num["failsafe"][:STEPS, p.idx["west"]]
    assert fs[10:30].all()
    assert not fs[30:].any()
    assert not fs[:10].any()


def test_a_flood_of_queries_is_answered_busy_and_the_run_goes_on() -> None:
    bld = Building()
    flood = bld.net.session("flood")
    ok: list[bytes] = []
    errors: list[str] = []

    def on_state(key: str, payload: bytes) -> None:
        if State.from_bytes(payload).k == 3:
            for i in range(500):
                sel = keys.history_selector(B, 0) if i % 2 else keys.scenario(B)
                flood.query(sel, ok.append, lambda e: errors.extend(e), timeout_s=1.0)

    flood.subscribe(STATE, on_state)
    bld.net.hold(STATE, where=_state_k(4))  # nothing else happens while the flood is answered
    p = bld.new_plant()
    bld.net.pump()
    bld.net.release()
    bld.settle()
    assert_equals_simulate(p.rec, _reference())
    assert len(ok) == QUERY_BURST  # the clock did not move: no refill
    assert errors.count("busy: too many queries, ask again later") == 500 - QUERY_BURST
    assert p.drops.counts() == {"query flood": 500 - QUERY_BURST}
    assert p.queries == 500


def test_fuzz_of_ten_thousand_messages() -> None:
    """10,000 messages on the plant's and the zones' keys while the building runs: random bytes,
    truncated and retagged messages, and well-formed ones with absurd values (k = 10^6, ±1e308, NaN,
    inf, runs that are not the plant's). Nothing crashes; every applied Tu is within its limits; every
    command the plant received was either used for a step or rejected, and counted."""
    bld = Building()
    scn = bld.scn
    zones = scn.zone_names
    rng = np.random.default_rng(14)
    absurd = [1e308, -1e308, math.nan, math.inf, -math.inf, 1e6, -273.15, 21.0, 35.0, 15.0]
    steps_big = [10**6, 2**62, 0]
    n_sent = {"command": 0, "other": 0}
    total = 10_000
    per_state = total // STEPS + 1

    def pick(seq: list[float]) -> float:
        return seq[int(rng.integers(len(seq)))]

    def fuzz(key: str, payload: bytes) -> None:
        try:
            st = State.from_bytes(payload)
        except ValueError:
            return  # our own junk
        if bld.plant is None or st.run != bld.plant.run_id or st.t_s != st.k * scn.dt_s:
            return  # our own (well-formed) fakes
        for _ in range(per_state):
            if sum(n_sent.values()) >= total:
                return
            kind = int(rng.integers(4))
            z = zones[int(rng.integers(len(zones)))]
            run = [st.run, st.run, 0, int(rng.integers(1, 2**53))][int(rng.integers(4))]
            k = [st.k, st.k + 1, max(0, st.k - 1), *steps_big][int(rng.integers(6))]
            if kind == 0:
                key_out = keys.zone_command(B, z if rng.random() < 0.9 else "ghost")
                data = _raw_command(run, z, k, pick(absurd), pick(absurd))
                n_sent["command"] += 1
            elif kind == 1:
                key_out = keys.zone_plan(B, z)
                data = _raw_plan(run, z, k, pick(absurd), [pick(absurd)] * 20)
                n_sent["other"] += 1
            elif kind == 2:
                key_out = STATE
                t = [pick(absurd) if rng.random() < 0.5 else 21.0 for _ in zones]
                data = _raw_state(
                    run if rng.random() < 0.7 else st.run, k, list(zones), t, [pick(absurd)] * 20
                )
                n_sent["other"] += 1
            else:
                key_out = [STATE, keys.zone_command(B, z), keys.zone_plan(B, z)][int(rng.integers(3))]
                data = rng.bytes(int(rng.integers(0, 200)))
                n_sent["command" if "command" in key_out else "other"] += 1
            if rng.random() < 0.05:
                data = data[: int(rng.integers(len(data) + 1))]  # truncated
            bld.net.inject(key_out, data)

    bld.net.session("fuzzer").subscribe(STATE, fuzz)
    p = bld.new_plant()
    bld.settle()  # an exception in any node's callback would propagate here
    assert p.finished
    assert sum(n_sent.values()) == total
    lo, hi = _limits(bld)
    tu = p.rec.num["t_supply_c"][:STEPS]
    assert np.all(tu >= lo - CLIP_TOL_C)
    assert np.all(tu <= hi + CLIP_TOL_C)
    assert np.isfinite(p.rec.num["t_room_c"][:STEPS]).all()
    # the plant's books balance: every message on a command key used for a step or rejected
    used = STEPS * len(zones) - sum(p.lockstep.failsafe_steps.values())
    drops = p.drops.counts()
    queries_refused = drops.pop("query flood", 0)  # hijacked zones resyncing: queries are no commands
    assert p.msgs_in == used + sum(drops.values())
    assert queries_refused <= p.queries
    assert p.msgs_in >= n_sent["command"]  # the fuzz's commands, and the zones' own
    assert sum(p.stats()["rejected_messages"].values()) + drops.get("foreign", 0) >= 1
    for z, node in bld.zones.items():
        assert node.drops.total > 0, z


def _raw_command(run: int, zone: str, k: int, tu: float, v: float) -> bytes:
    import msgpack

    return msgpack.packb(
        [f"command/{SCHEMA_VERSION}", run, zone, k, tu, v, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0]
    )


def _raw_plan(run: int, zone: str, k: int, t: float, pred: list[float]) -> bytes:
    import msgpack

    return msgpack.packb([f"plan/{SCHEMA_VERSION}", run, zone, k, t, pred])


def _raw_state(run: int, k: int, zones: list[str], t: list[float], fc: list[float]) -> bytes:
    import msgpack

    return msgpack.packb([f"state/{SCHEMA_VERSION}", run, k, 500.0 * k, zones, t, fc])
