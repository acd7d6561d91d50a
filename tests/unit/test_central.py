"""The centralised MPC: its one-step prediction is the plant's next state (exact model, known inputs),
its stacked predictor equals a step-by-step rollout, and it holds the limits."""

from __future__ import annotations

import numpy as np

from building.scenario import load_scenario
from building.scenario.series import compile_series, forecast_window, horizon_extra
from building.scenario.thermal import network_from_scenario
from orchestrator.central import make_central_zones
from orchestrator.simulate import simulate
from plant_sim.thermal import CoupledPlant


def test_prediction_matches_the_plant_and_a_rollout() -> None:
    scn = load_scenario("paper-disturbance")  # no unknown gains: the model is exact
    series = compile_series(scn, horizon_extra(scn))
    zones = make_central_zones(scn, series.setpoint_c, series.occupancy)
    central = zones[0].central
    plant = CoupledPlant(network_from_scenario(scn), scn.dt_s, np.array([z.t_init_c for z in scn.zones]))
    worst = 0.0
    for k in range(80):
        t = plant.t_room_c.copy()
        for zl in zones:
            zl.begin(k, k * scn.dt_s, t[zl.i], t, forecast_window(series, scn, k, 20))
        plans = [zl.plan() for zl in zones]
        tu = np.array([zl.command().t_supply_c for zl in zones])
        pred1 = np.array([p.t_pred_c[0] for p in plans])
        if k == 40:  # the stacked predictor against a rollout of the same moves
            x_tu = central.t_supply_c
            roll = t.copy()
            e = (series.t_out_c[k] * central.net.g_facade_w_per_k + central.net.q_boundary_w) * central.inv_c
            roll = central.phi @ roll + central.gam_u @ x_tu + central.gam_e @ (e + central.d_hat)
            assert np.allclose(roll, pred1, atol=1e-10)
        plant.step(tu, float(series.t_out_c[k]), series.gains_w[k], series.facade_ua_w_per_k[k])
        worst = max(worst, float(np.max(np.abs(plant.t_room_c - pred1))))
    assert worst < 1e-9


def test_central_holds_the_supply_limits() -> None:
    rec = simulate(load_scenario("paper-constrained"), central=True).recorder
    tu = rec.num["t_supply_c"]
    assert tu.min() >= 15.0
    assert tu.max() <= 24.0
    assert np.isclose(tu.max(), 24.0)  # the limit was reached
    assert {m for row in rec.text["mode"] for m in row} <= {"central", "central-dist"}
