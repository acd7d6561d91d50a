"""Plant integration and decoupling law against independent computations.

- The exact ZOH step of the coupled plant equals a fine-step ODE integration (scipy solve_ivp).
- The default building's derived discrete model reproduces the paper's eq. 9–10 to 0.5 %.
- With the decoupling law, a zone of the coupled plant follows its first-order model (a_d, b_d, d_d)
  whatever its neighbours do, when their trajectories inside the step are as predicted (linear).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from building.scenario import DEFAULT_SCENARIO, load_scenario
from building.scenario.thermal import local_model, network_from_scenario
from plant_sim.thermal import CoupledPlant
from zone_controller.decoupling import coupled_model, make_decoupler


@pytest.fixture(scope="module")
def scn():  # type: ignore[no-untyped-def]
    return load_scenario(DEFAULT_SCENARIO)


def test_plant_step_equals_ode_integration(scn) -> None:  # type: ignore[no-untyped-def]
    net = network_from_scenario(scn)
    rng = np.random.default_rng(3)
    t0 = rng.uniform(18, 24, net.n_zones)
    tu = rng.uniform(15, 35, net.n_zones)
    gains = rng.uniform(0, 300, net.n_zones)
    g_fac = net.g_facade_w_per_k + np.array([0, 20.0, 0, 0, 0, 0])  # an open window in one office
    t_out = -3.0
    plant = CoupledPlant(net, scn.dt_s, t0)
    got = plant.step(tu, t_out, gains, g_fac).copy()

    a = net.system_matrix(g_fac)
    bu = net.g_flow_w_per_k / net.c_j_per_k
    e = (gains + g_fac * t_out + net.q_boundary_w) / net.c_j_per_k

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        return a @ x + bu * tu + e

    ref = solve_ivp(rhs, (0.0, scn.dt_s), t0, rtol=1e-11, atol=1e-11, method="DOP853").y[:, -1]
    assert np.max(np.abs(got - ref)) < 1e-8
    assert np.max(np.abs(got - t0)) > 0.1  # it moved


def test_default_building_reproduces_eq_9_10(scn) -> None:  # type: ignore[no-untyped-def]
    net = network_from_scenario(scn)
    for z in scn.zone_names:
        cs = scn.zones[scn.zone_index(z)].controller
        m = make_decoupler(local_model(net, z), scn.dt_s, cs.tc_s, cs.kc).model
        a, b, d = -m.a[1], m.b[0], m.d[0]
        assert abs(a - 0.7476) / 0.7476 < 0.005, (z, a)
        assert abs(b - 0.2524) / 0.2524 < 0.005, (z, b)
        if z != "central":  # the central office has no facade: no outdoor disturbance
            assert abs(d - 0.02384) / 0.02384 < 0.005, (z, d)
        else:
            assert d == 0.0


def test_decoupled_zone_follows_first_order_model(scn) -> None:  # type: ignore[no-untyped-def]
    """One step of `central` integrated by an ODE solver, its neighbours prescribed as linear ramps
    (the shape the law assumes), Tu from the decoupling law: the result equals the first-order model."""
    net = network_from_scenario(scn)
    z = "central"
    loc = local_model(net, z)
    cs = scn.zones[scn.zone_index(z)].controller
    dec = make_decoupler(loc, scn.dt_s, cs.tc_s, cs.kc)
    rng = np.random.default_rng(11)
    t_c = 21.3
    t_nb = rng.uniform(18, 25, len(loc.neighbours))
    dt_nb = rng.uniform(-1, 1, len(loc.neighbours))
    v = 23.7
    t_out = 4.0
    tu = dec.t_supply(v, t_c, t_nb, dt_nb)
    c = loc.c_j_per_k

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        tj = t_nb + dt_nb * t / scn.dt_s
        q = (
            loc.g_flow_w_per_k * (tu - x[0])
            + loc.g_facade_w_per_k * (t_out - x[0])
            + loc.g_neighbour_w_per_k @ (tj - x[0])
            + (
                loc.q_boundary_w
                - (
                    loc.g_loss_w_per_k
                    - loc.g_flow_w_per_k
                    - loc.g_facade_w_per_k
                    - loc.g_neighbour_w_per_k.sum()
                )
                * x[0]
            )
        )
        return np.array([q / c])

    ref = solve_ivp(rhs, (0.0, scn.dt_s), [t_c], rtol=1e-12, atol=1e-12, method="DOP853").y[0, -1]
    m = dec.model
    # the model plus the known constant (fixed-temperature surfaces) that the integral action handles
    alpha = loc.g_loss_w_per_k / c
    gam = (1 - np.exp(-alpha * scn.dt_s)) / alpha
    pred = -m.a[1] * t_c + m.b[0] * v + m.d[0] * t_out + gam * loc.q_boundary_w / c
    assert abs(ref - pred) < 1e-8
    # and the inverse map recovers v
    assert dec.v_of(tu, t_c, t_nb, dt_nb) == pytest.approx(v, abs=1e-12)


def test_coupled_model_is_the_isolated_zone(scn) -> None:  # type: ignore[no-untyped-def]
    loc = local_model(network_from_scenario(scn), "west")
    m = coupled_model(loc, scn.dt_s)
    tau = loc.c_j_per_k / loc.g_loss_w_per_k
    assert -m.a[1] == pytest.approx(np.exp(-scn.dt_s / tau), rel=1e-12)
    # static gain of Tu is g_flow / g_loss
    assert m.b[0] / (1 + m.a[1]) == pytest.approx(loc.g_flow_w_per_k / loc.g_loss_w_per_k, rel=1e-12)
