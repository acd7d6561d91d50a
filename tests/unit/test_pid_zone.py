"""The PID baseline inside the building: it reaches its setpoints, respects its limits, and the plan it
publishes to its neighbours is unbiased (at steady state it predicts the temperature it holds)."""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from building.scenario import load_scenario
from building.scenario.series import compile_series, horizon_extra
from orchestrator.simulate import simulate
from zone_controller.pid_zone import PidZone


def test_pid_zone_tracks_and_its_plan_is_unbiased() -> None:
    scn = load_scenario("paper-six-offices")
    wi = scn.zone_index("west")
    settings = {"west": dc.replace(scn.zones[wi].controller, kind="pid")}
    res = simulate(scn, settings=settings)
    rec = res.recorder
    t = rec.num["t_room_c"][:, wi]
    w = rec.num["setpoint_c"][:, wi]
    assert abs(t[-1] - w[-1]) < 1e-3  # integral action
    assert set(np.array(rec.text["mode"])[:, wi]) == {"pid"}
    tu = rec.num["t_supply_c"][:, wi]
    assert tu.min() >= 15.0
    assert tu.max() <= 35.0
    # rebuild the PID zone at the final state and check its published prediction
    se = compile_series(scn, horizon_extra(scn))
    pz = PidZone.from_scenario("west", scn, settings["west"])
    k = scn.n_steps - 1
    t_all = rec.num["t_room_c"][k]
    nb = [scn.zone_index(z) for z in pz.neighbours]
    pz.begin(k, k * scn.dt_s, t_all[wi], t_all[nb], se.t_out_c[k : k + 20])
    plan = pz.plan()
    # steady state: the plan stays where the room is (it used to drift by ~4 K over the horizon)
    assert np.max(np.abs(plan.t_pred_c - t_all[wi])) < 0.02
