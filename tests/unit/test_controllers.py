"""Every zone controller is a ``ZoneController``: GPC, PID and the centralised MPC's per-zone face offer
the same attributes and methods with the same signatures; each is built from its own inputs, and
``from_scenario`` only extracts them. The centralised MPC, replayed from a run's history, resumes with
the state of the uninterrupted run (as the zones do: tests/unit/test_replay.py). Any step k works:
the schedules are read at the step's time t_s."""

from __future__ import annotations

import dataclasses as dc
import inspect
from typing import Any

import msgspec
import numpy as np
import pytest

from building.scenario import load_scenario
from building.scenario.series import ZoneSchedule, compile_series, forecast_window, horizon_extra
from building.scenario.thermal import local_model, network_from_scenario
from building.wire.messages import Command
from orchestrator.central import CentralZone, make_central_zones
from orchestrator.simulate import simulate
from plant_sim.lockstep import Lockstep
from plant_sim.thermal import CoupledPlant
from zone_controller.controller import ZoneController
from zone_controller.factory import make_zone_controller
from zone_controller.pid_zone import PidZone
from zone_controller.zone import ZoneLogic

_METHODS = ("begin", "plan", "command", "replay")


def _as_protocol(gpc: ZoneLogic, pid: PidZone, central: CentralZone) -> list[ZoneController]:
    """The static half of the check: a type checker (mypy) accepts each as a ZoneController."""
    return [gpc, pid, central]


def _controllers() -> list[ZoneController]:
    scn = load_scenario("paper-six-offices")
    se = compile_series(scn, horizon_extra(scn))
    zi = scn.zone_index("west")
    pid = dc.replace(scn.zones[zi].controller, kind="pid")
    gpc = ZoneLogic.from_scenario("west", scn)
    assert type(make_zone_controller("west", scn)) is ZoneLogic
    ctrl = make_zone_controller("west", scn, pid)
    assert isinstance(ctrl, PidZone)
    return _as_protocol(gpc, ctrl, make_central_zones(scn, se.setpoint_c, se.occupancy)[zi])


def test_every_controller_is_a_zone_controller_with_the_protocols_signatures() -> None:
    ctrls = _controllers()
    assert [type(c) for c in ctrls] == [ZoneLogic, PidZone, CentralZone]
    for c in ctrls:
        assert isinstance(c, ZoneController), type(c).__name__
        assert c.zone == "west"
        assert isinstance(c.neighbours, tuple)
        assert c.n_pred == 20
        for m in _METHODS:
            want = inspect.signature(getattr(ZoneController, m))
            assert inspect.signature(getattr(type(c), m)) == want, f"{type(c).__name__}.{m}"


def test_from_scenario_only_extracts_the_inputs() -> None:
    scn = load_scenario("paper-compare")  # shift with delays, gains feed-forward
    se = compile_series(scn, horizon_extra(scn))
    zi = scn.zone_index("central")
    zspec = scn.zones[zi]
    local = local_model(network_from_scenario(scn), "central")
    sched = ZoneSchedule(zspec.setpoint_c, zspec.occupancy, scn.dt_s)
    built = [
        ZoneLogic.from_scenario("central", scn),
        ZoneLogic(local, scn.dt_s, zspec.controller, sched, zspec.occupant_gain_w),
    ]
    t_nb = np.full(len(local.neighbours), 20.0)
    for k in range(30):
        fc = forecast_window(se, scn, k, 20)
        cmds = []
        for zl in built:
            zl.begin(k, k * scn.dt_s, 20.0 + 0.05 * k, t_nb, fc)
            zl.plan()
            cmds.append(zl.command())
        assert msgspec.structs.replace(cmds[0], compute_s=0.0) == msgspec.structs.replace(
            cmds[1], compute_s=0.0
        )


def test_central_replay_rebuilds_the_mpc_state() -> None:
    scn = load_scenario("paper-compare")  # gains feed-forward, the shift, an outdoor step (eq. 11)
    series = compile_series(scn, horizon_extra(scn))
    names = scn.zone_names
    plant = CoupledPlant(network_from_scenario(scn), scn.dt_s, np.array([z.t_init_c for z in scn.zones]))
    live = make_central_zones(scn, series.setpoint_c, series.occupancy)
    nb_idx = [np.array([names.index(n) for n in zl.neighbours], dtype=int) for zl in live]

    def step(zones: list[CentralZone], k: int, t: np.ndarray, fc: np.ndarray) -> np.ndarray:
        for zl in zones:
            zl.begin(k, k * scn.dt_s, t[zl.i], t[nb_idx[zl.i]], fc)
        for zl in zones:
            zl.plan()
        return np.array([zl.command().t_supply_c for zl in zones])

    rows = []
    modes = set()
    k_stop, n_after = 150, 5  # past the eq. 11 window of the outdoor step at k = 79, back in "normal"
    for k in range(k_stop + n_after):
        t = plant.t_room_c.copy()
        fc = forecast_window(series, scn, k, 20)
        tu = step(live, k, t, fc)
        rows.append((k, t, fc, tu))
        modes.add(live[0].central.mode)
        plant.step(tu, float(series.t_out_c[k]), series.gains_w[k], series.facade_ua_w_per_k[k])
    assert modes == {"normal", "dist"}
    fresh = make_central_zones(scn, series.setpoint_c, series.occupancy)
    for k, t, fc, tu in rows[:k_stop]:
        for zl in reversed(fresh):  # any order within a step
            zl.replay(k, k * scn.dt_s, t[zl.i], t[nb_idx[zl.i]], fc, tu[zl.i], tu[zl.i])
    assert fresh[0].central.k_solved == k_stop - 1
    cold = make_central_zones(scn, series.setpoint_c, series.occupancy)
    worst_cold = 0.0
    for k, t, fc, tu in rows[k_stop:]:
        np.testing.assert_allclose(step(fresh, k, t, fc), tu, rtol=0, atol=1e-9)
        worst_cold = max(worst_cold, float(np.abs(step(cold, k, t, fc) - tu).max()))
    assert worst_cold > 1e-6  # without the replay the MPC would not have resumed where it was


@pytest.mark.parametrize("kind", ["gpc", "pid"])
def test_any_step_the_schedule_follows_t_s(kind: str) -> None:
    """A controller at k = 10^6 and weeks later (on the step grid or off it) commands as one at the
    start of the run with the same time of week: the schedules (weekly occupancy and setpoint, the
    occupancy shift with delays, the gains feed-forward) are read at t_s, k is only a label."""
    scn = load_scenario("paper-compare")
    cs = dc.replace(scn.zones[scn.zone_index("west")].controller, kind=kind)
    week = 7 * 86400.0
    t1 = 50 * scn.dt_s  # 06:56 on Monday: the occupancy starts at 08:00, within 40 steps
    fc = np.full(20, 5.0)
    near = make_zone_controller("west", scn, cs)
    fars = {off: make_zone_controller("west", scn, cs) for off in (10 * week, 52 * week, 2000 * week)}
    t_nb = np.full(len(near.neighbours), 20.0)
    shifts: set[int] = set()
    night = make_zone_controller("west", scn, cs)  # 12 h later: another schedule, other commands
    differ = 0
    for j in range(40):
        y = 20.0 + 0.05 * j
        near.begin(j, t1 + j * scn.dt_s, y, t_nb, fc)
        near.plan()
        want = msgspec.structs.replace(near.command(), compute_s=0.0)
        for off, far in fars.items():
            far.begin(10**6 + j, t1 + j * scn.dt_s + off, y, t_nb, fc)
            far.plan()
            got = msgspec.structs.replace(far.command(), compute_s=0.0, k=j)
            assert got == want, (off / week, j)
        shifts.add(want.shift)
        night.begin(10**6 + j, t1 + j * scn.dt_s + 10 * week + 43200.0, y, t_nb, fc)
        night.plan()
        differ += msgspec.structs.replace(night.command(), compute_s=0.0, k=j) != want
    assert differ > 0
    if kind == "gpc":
        assert len(shifts) > 1  # the occupancy start was in the horizon: the shift search moved


@pytest.mark.parametrize("kind", ["gpc", "pid", "central"])
@pytest.mark.parametrize("rate_limit", [False, True])
def test_commands_carry_plain_python_values(
    monkeypatch: pytest.MonkeyPatch, kind: str, rate_limit: bool
) -> None:
    """What a controller returns goes on the wire as it is: every field a plain int, float or str (a
    numpy scalar cannot be encoded; with a supply-air rate limit GPC's v-limits once were numpy's)."""
    scn = load_scenario("paper-constrained")
    extra = {"dt_supply_max_c": 1.0} if rate_limit else {}
    own = "gpc" if kind == "central" else kind
    zones = tuple(dc.replace(z, controller=dc.replace(z.controller, kind=own, **extra)) for z in scn.zones)
    scn = dc.replace(scn, duration_s=30 * scn.dt_s, zones=zones)
    seen: list[Command] = []
    close = Lockstep.close

    def spy(self: Lockstep, commands: Any, required: Any = frozenset()) -> None:
        seen.extend(commands.values())
        close(self, commands, required)

    monkeypatch.setattr(Lockstep, "close", spy)
    simulate(scn, central=kind == "central")
    assert len(seen) == 30 * len(scn.zones)
    for c in seen:
        for f in c.__struct_fields__:
            assert type(getattr(c, f)) in (int, float, str), (kind, f, type(getattr(c, f)))
        assert Command.from_bytes(c.to_bytes()) == c
