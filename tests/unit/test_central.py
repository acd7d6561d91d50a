"""The centralised MPC: its one-step prediction is the plant's next state (exact model, known inputs),
its stacked predictor equals a step-by-step rollout, and it holds the limits."""

from __future__ import annotations

import numpy as np
import pytest

from building.scenario import Scenario, load_scenario
from building.scenario.series import compile_series, forecast_window, horizon_extra
from building.scenario.thermal import local_model, network_from_scenario
from building.scenario.zone_model import ZoneModel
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


def _second_order_models(scn: Scenario) -> tuple[ZoneModel, ...]:
    """The zones' physics as first-order ARX models (``central_arx.physical_arx``) times (1 − 0.5 q⁻¹)
    in every polynomial: the same dynamics, written as valid second-order models (B's zero at 0.5)."""
    from building.scenario.zone_model import model_from_arrays
    from orchestrator.central_arx import physical_arx

    net = network_from_scenario(scn)
    out = []
    f = np.array([1.0, -0.5])
    for z in scn.zone_names:
        m = physical_arx(local_model(net, z), scn.dt_s)
        out.append(
            model_from_arrays(
                z,
                m.dt_s,
                np.convolve(m.a, f),
                np.convolve(m.b, f),
                d={n: np.convolve(c, f) for n, c in m.d},
                coupling={n: np.convolve(c, f) for n, c in m.coupling},
                offset_c=0.5 * m.offset_c,
            )
        )
    return tuple(out)


def _bound_run(name: str, n_steps: int, models: bool = False) -> dict[str, float]:
    """Run the scenario's decoupled GPC zones with a centralised MPC in the shadow (same states, same
    forecast, closed with the zones' supply air and inputs): at every step the central QP's optimum
    against the cost of the zones' combined plan (their moves) in the same problem, with the central
    eq. 15 choice of references and with the zones' own shifts imposed. ``models``: both on the
    zones' identified-model path (``_second_order_models``)."""
    import dataclasses as dc

    from building.scenario import builtin_text, parse_scenario
    from orchestrator.central import CentralMpc
    from orchestrator.simulate import make_zones
    from plant_sim.lockstep import Lockstep
    from zone_controller.zone import ZoneLogic

    scn = parse_scenario(builtin_text(name), name)
    if models:
        scn = dc.replace(scn, models=_second_order_models(scn))
    series = compile_series(scn, horizon_extra(scn))
    zones = make_zones(scn)
    assert all(isinstance(z, ZoneLogic) for z in zones)
    central = CentralMpc(scn, series.setpoint_c, series.occupancy)
    names = scn.zone_names
    nb_idx = [np.array([names.index(n) for n in zl.neighbours], dtype=int) for zl in zones]
    lock = Lockstep(scn, series=series, n_forecast=max(zl.n_pred for zl in zones))
    plans_prev: dict = dict.fromkeys(names)
    out = {
        "steps": 0,
        "infeasible": 0,
        "worst_rel": -np.inf,
        "worst_violation_k": 0.0,
        "qp": 0,
        "dist": 0,
        "shifted": 0,
    }
    for _ in range(min(n_steps, scn.n_steps)):
        k, t_room, fc = lock.open()
        for zi, zl in enumerate(zones):
            zl.begin(k, k * scn.dt_s, t_room[zi], t_room[nb_idx[zi]], fc)
        plans = {zl.zone: zl.plan(plans_prev) for zl in zones}
        cmds = {zl.zone: zl.command(plans) for zl in zones}
        central.k, central.t_room_c, central.t_out_fc = k, t_room.copy(), np.asarray(fc, dtype=float)
        x_zones = np.column_stack([zl.moves for zl in zones]).ravel()  # time-major, zone fastest
        own = central.shadow()
        zone_shifts = np.array([cmds[z].shift for z in names])
        problems = (
            [own] if np.array_equal(zone_shifts, own.shifts) else [own, central.problem_of(zone_shifts)]
        )
        for p in problems:
            x_c, j_c, status = central.optimum(p)
            j_z, feasible = central.cost_of(p, x_zones)
            assert np.all(central.a_hard @ x_c <= p.b_hard + 1e-6), (name, k)
            j_c_check, _ = central.cost_of(p, x_c)  # the optimum's J recomputed independently
            assert j_c == pytest.approx(j_c_check, rel=1e-6, abs=1e-9)
            out["qp"] += status != "skipped"
            if not feasible:  # the plan leaves the limits in the coupled prediction: relax them to it
                out["infeasible"] += 1
                viol = central.a_hard @ x_zones - p.b_hard
                out["worst_violation_k"] = max(out["worst_violation_k"], float(viol.max()))
                p = dc.replace(p, b_hard=np.maximum(p.b_hard, p.b_hard + viol))
                x_c, j_c, status = central.optimum(p)
                j_z, feasible = central.cost_of(p, x_zones)
                assert feasible
            rel = (j_c - j_z) / max(j_z, 1e-300)
            assert j_c <= j_z * (1 + 1e-6) + 1e-12, (name, k, j_c, j_z)
            if j_z > 1e-9:  # below, J is rounding (the 1e-12 absolute slack)
                out["worst_rel"] = max(out["worst_rel"], rel)
        out["dist"] += bool(central.dist.any())
        out["shifted"] += bool(np.any(own.shifts != 0))
        out["steps"] += 1
        central.close_with(
            np.array([cmds[z].t_supply_c for z in names]), np.array([zl.gpc.u_prev for zl in zones])
        )
        lock.close(cmds)
        plans_prev = plans
    return out


@pytest.mark.parametrize(
    "name",
    ["office-day", "paper-compare", "paper-constrained", "paper-decoupling", "paper-disturbance",
     "paper-occupancy", "paper-six-offices", "paper-six-offices-mass", "winter-week"],
)  # fmt: skip
def test_central_optimum_bounds_the_decoupled_plan(name: str) -> None:
    """The centralised QP is an upper bound of the decoupled scheme: at every step its optimal J is at
    most the J the zones' combined plan has in the same problem (same J, limits and information), to
    1e-6 relative. 80 steps each (CI time; 40 of `paper-constrained`, whose steps solve QPs):
    `paper-compare` and `winter-week` from their start cover the first occupancy (the shift),
    `paper-disturbance` its outdoor step (eq. 11), `paper-constrained` the supply air at its limit.

    Where the zones' plan leaves a hard limit in the coupled prediction (their limits are computed
    with the neighbours' published plans, not the coupled model), the comparison is made in the
    problem with those rows relaxed to the plan — the plan is then a point of it — and the violation
    is bounded (measured: 0.0044 K on `paper-constrained`, 0.044 K on `winter-week`)."""
    from building.scenario import builtin_names

    assert name in builtin_names()
    n = 40 if name == "paper-constrained" else 80
    out = _bound_run(name, n)
    assert out["steps"] == n
    # the zones' limits use the neighbours' plans; with a mass node per office (air-only controllers
    # on a two-node plant) their plan and the coupled prediction part more: measured 0.111 K
    assert out["worst_violation_k"] < (0.15 if name == "paper-six-offices-mass" else 0.1)
    if name == "paper-disturbance":
        assert out["dist"] > 0
    if name in ("paper-compare", "winter-week"):
        assert out["shifted"] > 0
    if name == "paper-constrained":
        assert out["qp"] > 0


@pytest.mark.parametrize("name", ["paper-constrained", "winter-week"])
def test_central_on_models_bounds_the_decoupled_plan(name: str) -> None:
    """The bound on the identified-model path: the zones' GPC with second-order models and the
    generalised decoupling, the central MPC on the same models' joint predictor (40 steps each)."""
    out = _bound_run(name, 40, models=True)
    assert out["steps"] == 40
    assert out["worst_violation_k"] < 0.1
    if name == "paper-constrained":
        assert out["qp"] > 0
    else:
        assert out["shifted"] > 0


def test_every_builtin_is_in_the_bound_test() -> None:
    """Every built-in but the generated campuses (100 and 1,000 zones: one dense QP over all of them
    is no unit test; the bound is a property of the scheme, not of the building's size) and the
    EnergyPlus ones (their plant is EnergyPlus, the bound is on the controllers' model)."""
    from building.scenario import builtin_names, builtin_text, parse_scenario
    from building.scenario.spec import GENERATED_BUILTINS

    params = test_central_optimum_bounds_the_decoupled_plan.pytestmark[0].args[1]  # type: ignore[attr-defined]
    model_builtins = [
        n
        for n in builtin_names()
        if n not in GENERATED_BUILTINS
        and parse_scenario(builtin_text(n), n, weather=False).plant_engine == "model"
    ]
    assert sorted(params) == sorted(model_builtins)


def test_central_records_per_zone_modes_and_shifts() -> None:
    """office-day: the eq. 11 mode is per zone (the central office has no facade: never
    ``central-dist``; the outer offices are around the outdoor step), and so is the eq. 15 shift (the
    offices' shifts differ at some step before occupancy: west's setpoint schedule is not central's)."""
    rec = simulate(load_scenario("office-day"), central=True).recorder
    modes = np.array(rec.text["mode"])
    assert set(modes[:, 0]) == {"central"}  # zone order: central first
    assert all("central-dist" in set(modes[:, i]) for i in range(1, modes.shape[1]))
    shifts = rec.num["shift"]
    assert shifts.max() >= 2
    assert np.any(shifts.max(axis=1) != shifts.min(axis=1))
