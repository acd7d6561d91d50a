"""The zone batch (zone_controller.batch) against the zones stepped one by one, in closed loop.

The oracle is an independent set of ZoneLogic objects, each stepped alone with the plans of its own
set; the plant is driven by the batch's commands and both sets get its state. At every step the
plans and every field of the commands must agree to 1e-12 (on this machine they agree bit for bit:
the stacked products run the per-zone BLAS kernels), on every built-in scenario that loads without
EnergyPlus, on zones forced to their QP (per zone, not the batch), with plans of mixed steps, off the
schedules' grid, and with PID zones mixed in; zone hosts planning their zones as batches
(``ZoneHost(batch=True)``) give the plant the record of every zone alone.
"""

from __future__ import annotations

import dataclasses as dc
from collections.abc import Mapping

import numpy as np
import pytest

from building.errors import ScenarioError
from building.scenario import ControllerSettings, Scenario, load_scenario
from building.scenario.series import compile_series
from building.scenario.spec import builtin_names
from building.transport.memory import ManualClock, MemoryNetwork
from building.wire.messages import Command
from orchestrator.simulate import horizon_extra, make_zones, simulate
from plant_sim.lockstep import Lockstep
from plant_sim.node import PlantNode, PlantOptions
from plant_sim.timeseries import Recorder
from zone_controller.batch import BatchStepper, ZoneBatch, signature
from zone_controller.controller import NeighbourPlan
from zone_controller.host import ZoneHost, part_of
from zone_controller.zone import ZoneLogic

TOL = 1e-12
_NUM = ("t_supply_c", "v", "v_min", "v_max")
_EXACT = ("zone", "k", "mode", "shift", "qp_status", "active", "stale")


def _load(name: str, steps: int) -> Scenario:
    try:
        scn = load_scenario(name)
    except ScenarioError as exc:  # the EnergyPlus built-ins need EnergyPlus installed
        pytest.skip(str(exc))
    return dc.replace(scn, duration_s=min(steps, scn.n_steps) * scn.dt_s)


def _cmp_cmd(a: Command, b: Command, where: str) -> float:
    for f in _EXACT:
        assert getattr(a, f) == getattr(b, f), f"{where}: {f} {getattr(a, f)!r} != {getattr(b, f)!r}"
    return max(abs(getattr(a, f) - getattr(b, f)) for f in _NUM)


def closed_loop(
    scn: Scenario,
    settings: dict[str, ControllerSettings] | None = None,
    *,
    t_offset_s: float = 0.0,
    copy_plans: bool = False,
    drop: tuple[str, int] | None = None,
) -> tuple[float, int, BatchStepper, list[ZoneLogic]]:
    """Batch and oracle side by side; returns (max |difference|, exact mismatches, stepper, oracle).

    ``t_offset_s``: the State's time off the grid; ``copy_plans``: hand the plans over as a fresh
    dict (the batch's mapping path); ``drop = (zone, every)``: that zone's plan is missing every
    ``every``-th step for both (its neighbours then hold mixed plans)."""
    names = scn.zone_names
    series = compile_series(scn, horizon_extra(scn, (settings or {}).values()))
    zones_b = make_zones(scn, settings)
    oracle = make_zones(scn, settings)
    stepper = BatchStepper(zones_b, names)
    idx = {z: i for i, z in enumerate(names)}
    nb_idx = [np.array([idx[n] for n in zl.neighbours], dtype=int) for zl in oracle]
    lock = Lockstep(scn, series=series, n_forecast=max(zl.n_pred for zl in oracle))
    prev_b: Mapping[str, NeighbourPlan | None] = dict.fromkeys(names)
    prev_o: Mapping[str, NeighbourPlan | None] = dict.fromkeys(names)
    worst, inexact = 0.0, 0
    while not lock.done:
        k, t_room, fc = lock.open()
        t_s = k * scn.dt_s + t_offset_s
        stepper.begin(k, t_s, t_room, fc)
        for zi, zo in enumerate(oracle):
            zo.begin(k, t_s, t_room[zi], t_room[nb_idx[zi]], fc)
        pb = stepper.plan(prev_b)
        po = {zo.zone: zo.plan(prev_o) for zo in oracle}
        for z in names:
            d = np.abs(np.asarray(pb[z].t_pred_c) - np.asarray(po[z].t_pred_c))
            worst = max(worst, float(d.max()))
            inexact += not np.array_equal(pb[z].t_pred_c, po[z].t_pred_c)
            assert pb[z].k == po[z].k == k
        hand_b: Mapping[str, NeighbourPlan | None] = dict(pb) if copy_plans else pb
        hand_o: dict[str, NeighbourPlan | None] = dict(po)
        if drop is not None and k % drop[1] == 1:
            hand_b = dict(pb)
            hand_b[drop[0]] = prev_b[drop[0]]  # the previous plan: stale for its neighbours
            hand_o[drop[0]] = prev_o[drop[0]]
        cb = stepper.command(hand_b)
        co = {zo.zone: zo.command(hand_o) for zo in oracle}
        for z in names:
            e = _cmp_cmd(cb[z], co[z], f"step {k} zone {z}")
            worst = max(worst, e)
            inexact += e != 0.0
        lock.close(cb)
        lock.record()
        prev_b, prev_o = pb, po
    lock.finish()
    return worst, inexact, stepper, [z for z in oracle if isinstance(z, ZoneLogic)]


@pytest.mark.parametrize("name", [n for n in builtin_names() if n != "campus-1000"])
def test_batch_equals_zones_on_every_builtin(name: str) -> None:
    scn = _load(name, 24 if name.startswith("campus") else 48 if name.startswith("eplus") else 150)
    worst, inexact, stepper, _ = closed_loop(scn)
    assert stepper.batches, "no zone was batched"
    assert worst <= TOL
    assert inexact == 0  # bit for bit (same BLAS kernels, same element-wise order)


def test_fallback_is_per_zone_and_exact() -> None:
    """Two zones with a supply-air ceiling below what they need solve their QP alone; the rest of the
    batch never does, and everything equals the oracle."""
    scn = _load("campus-100", 16)
    tight = scn.zone_names[:2]
    settings = {
        z.name: dc.replace(z.controller, t_supply_max_c=z.controller.t_supply_min_c + 3.0, t_room_min_c=None)
        for z in scn.zones
        if z.name in tight
    }
    others = {z.name: dc.replace(z.controller, t_supply_max_c=80.0, t_supply_min_c=-50.0) for z in scn.zones}
    others.update(settings)
    worst, inexact, stepper, oracle = closed_loop(scn, others)
    assert worst <= TOL
    assert inexact == 0
    (batch,) = stepper.batches
    qp = {zl.zone: zl.qp_calls for zl in batch.zones}
    assert all(qp[z] > 0 for z in tight)
    assert sum(qp[z] for z in scn.zone_names if z not in tight) == 0
    assert {zl.zone: zl.qp_calls for zl in oracle} == qp  # the same QPs, one by one
    assert batch.fallbacks == sum(qp.values())


def test_mapping_path_mixed_plans_and_off_grid_times() -> None:
    scn = _load("paper-six-offices", 80)
    worst, inexact, stepper, _ = closed_loop(scn, copy_plans=True, t_offset_s=0.25)
    assert worst <= TOL
    assert inexact == 0
    victim = scn.zone_names[1]
    worst, inexact, stepper, _ = closed_loop(scn, drop=(victim, 3))
    assert worst <= TOL
    assert inexact == 0
    assert stepper.batches[0].fallbacks > 0  # the mixed plans went through each zone's own fill


def test_pid_zones_stay_alone_and_simulate_is_unchanged() -> None:
    scn = _load("paper-six-offices", 100)
    pid = {z: dc.replace(scn.zones[scn.zone_index(z)].controller, kind="pid") for z in scn.zone_names[:2]}
    worst, inexact, stepper, _ = closed_loop(scn, pid)
    assert worst <= TOL
    assert inexact == 0
    assert sorted(stepper.solo) == [0, 1]
    assert [b.nz for b in stepper.batches] == [4]
    a, b = simulate(scn, settings=pid, batch=False), simulate(scn, settings=pid)
    for f in ("t_room_c", "t_supply_c", "v"):
        assert np.array_equal(a.recorder.num[f], b.recorder.num[f])
    assert a.plans is not None
    assert b.plans is not None
    assert all(np.array_equal(a.plans[key], b.plans[key]) for key in a.plans)


def test_batch_refuses_mixed_or_started_zones() -> None:
    scn = _load("paper-six-offices", 4)
    zones = [z for z in make_zones(scn) if isinstance(z, ZoneLogic)]
    pid = dc.replace(scn.zones[0].controller, shift=not scn.zones[0].controller.shift)
    other = ZoneLogic.from_scenario(scn.zone_names[0], scn, pid)
    assert signature(other) != signature(zones[1])
    with pytest.raises(ValueError, match="one signature"):
        ZoneBatch([other, zones[1]], [0, 1], [np.zeros(0, int), np.zeros(0, int)])
    zones[0]._started = True
    assert signature(zones[0]) is None


def test_every_limit_kind_mixed_in_one_batch() -> None:
    """Per zone: output-rate and level limits (soft), |Tu − T| and the air handler's heating-only and
    cooling-only modes, the rate limit, none: one batch (the absent limits as ±inf), equal to the
    oracle, the QP solved where the skip test fails."""
    scn = _load("campus-100", 16)
    kinds: list[dict[str, object]] = [
        {"dt_room_max_c": 0.05, "dt_supply_max_c": 2.0},
        {"dt_room_max_c": 0.3, "t_room_min_c": 20.5, "t_room_max_c": 23.0},
        {"dt_room_max_c": 0.2, "dt_supply_room_max_c": 6.0, "hvac_mode": "heating"},
        {"dt_room_max_c": 0.2, "dt_supply_room_max_c": 4.0, "hvac_mode": "cooling", "t_room_max_c": 21.0},
        {"dt_room_max_c": 1.0, "dt_supply_max_c": None, "hvac_mode": "both", "dt_supply_room_max_c": 10.0},
    ]
    settings = {z.name: dc.replace(z.controller, **kinds[i % len(kinds)]) for i, z in enumerate(scn.zones)}
    worst, inexact, stepper, oracle = closed_loop(scn, settings)
    assert worst <= TOL
    assert inexact == 0
    assert [b.nz for b in stepper.batches] == [100]
    (batch,) = stepper.batches
    assert batch.level.all() or batch.has_ylim.any()
    solved = [zl.qp_calls for zl in oracle]
    assert sum(solved) > 0
    assert min(solved) == 0
    assert [zl.qp_calls for zl in batch.zones] == solved


def test_generated_grid_of_facade_offices() -> None:
    """A 1 × 2 × 3 grid: every office has a facade (every zone's forecast moves at once)."""
    from building.scenario import parse_scenario
    from building.scenario.generate import generate_building

    text = generate_building(1, 2, 3, name="grid-6", dt_s=600.0, days=1.0)
    scn = parse_scenario(text, "test:grid-6")
    worst, inexact, stepper, _ = closed_loop(scn)
    assert worst <= TOL
    assert inexact == 0
    assert [b.nz for b in stepper.batches] == [6]


def _hosts_run(scn: Scenario, groups: list[list[str]], batch: bool) -> tuple[Recorder, list[ZoneHost]]:
    """Zone hosts of ``groups`` and the plant on the in-memory bus, to the end: (recorder, hosts)."""
    clock = ManualClock()
    net = MemoryNetwork(clock)
    hosts = []
    for i, g in enumerate(groups):
        h = ZoneHost(net.session(f"host{i}"), scn, g, "b", deadline_s=1e6, clock=clock, batch=batch)
        h.declare()
        h.announce()
        hosts.append(h)
    plant = PlantNode(net.session("plant"), scn, PlantOptions("b", deadline_s=1e6), clock=clock)
    plant.declare()
    plant.announce()
    net.pump()
    plant.start()
    net.settle([plant, *hosts], until=lambda: plant.finished)
    assert plant.finished
    return plant.rec, hosts


@pytest.mark.parametrize(
    ("name", "steps", "split", "pid"),
    [("paper-six-offices", 60, 1, 0), ("paper-six-offices", 40, 1, 2), ("campus-100", 12, 2, 0)],
    ids=["six-one-host", "six-with-pid", "campus-two-hosts"],
)
def test_host_batch_plans_equal_zones_alone(name: str, steps: int, split: int, pid: int) -> None:
    """Zone hosts planning their zones as batches: the plant's record equals simulate with every zone
    alone, bit for bit, and the batch planned every GPC zone-step."""
    scn = _load(name, steps)
    if pid:
        zs = [
            dc.replace(z, controller=dc.replace(z.controller, kind="pid")) if i < pid else z
            for i, z in enumerate(scn.zones)
        ]
        scn = dc.replace(scn, zones=tuple(zs))
    names = list(scn.zone_names)
    groups = [part_of(names, f"{i + 1}/{split}") for i in range(split)]
    rec, hosts = _hosts_run(scn, groups, batch=True)
    ref = simulate(scn, batch=False).recorder
    for f in ("t_room_c", "t_supply_c", "v", "v_min", "v_max", "shift", "active", "stale"):
        assert np.array_equal(rec.num[f][: ref.n_done], ref.num[f]), f
    for f, rows in ref.text.items():
        assert rec.text[f][: ref.n_done] == rows, f
    assert sum(h.batched_plans for h in hosts) == (len(names) - pid) * ref.n_done
    assert sum(h.batched_commands for h in hosts) > 0
