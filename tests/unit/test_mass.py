"""The plant with thermal mass (2R2C per zone) against independent computations.

- One exact ZOH step of the building with mass nodes equals a fine-step ODE integration of the heat
  balances written out here node by node from the scenario's fields (not from ``state_space``).
- ``paper-six-offices-mass``: each office's supply-air step response has a slow mode of a few hours
  holding ~40 % of the gain (the eigen-decomposition of the zone's 2 × 2 model, neighbours held).
- Bad ``mass`` tables end in one-line errors naming the file and the field.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from building.errors import ScenarioError
from building.scenario import builtin_text, load_scenario, parse_scenario
from building.scenario.thermal import local_model, network_from_scenario
from plant_sim.lockstep import Lockstep
from plant_sim.thermal import CoupledPlant

MASS = "paper-six-offices-mass"


@pytest.fixture(scope="module")
def scn():  # type: ignore[no-untyped-def]
    return load_scenario(MASS)


def _heat_balances(scn, tu, t_out, gains, extra_fac):  # type: ignore[no-untyped-def]
    """dx/dt of air and mass nodes, each term from the scenario's tables (x = [air..., mass...])."""
    names = scn.zone_names
    n = len(names)
    rc = scn.physics.rho_kg_per_m3 * scn.physics.cp_j_per_kgk
    mass_of = [i for i, z in enumerate(scn.zones) if z.mass is not None]

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        q = np.zeros(n + len(mass_of))
        for i, z in enumerate(scn.zones):
            q[i] += gains[i] + rc * z.airflow_m3_per_h / 3600.0 * (tu[i] - x[i])
        for w in scn.walls:
            i, j = names.index(w.zones[0]), names.index(w.zones[1])
            f = w.area_m2 * w.u_w_per_m2k * (x[j] - x[i])
            q[i] += f
            q[j] -= f
        for b in scn.boundaries:
            i = names.index(b.zone)
            q[i] += b.area_m2 * b.u_w_per_m2k * (b.t_c - x[i])
        for f in scn.facades:
            i = names.index(f.zone)
            q[i] += f.area_m2 * f.u_w_per_m2k * (t_out - x[i])
        for i in range(n):
            q[i] += extra_fac[i] * (t_out - x[i])
        caps = [rc * z.volume_m3 for z in scn.zones]
        for m, i in enumerate(mass_of):
            ms = scn.zones[i].mass
            flow = ms.ua_air_w_per_k * (x[n + m] - x[i])
            q[i] += flow
            q[n + m] += -flow + ms.ua_out_w_per_k * (t_out - x[n + m])
            caps.append(ms.c_j_per_k)
        return q / np.array(caps)

    return rhs


def test_mass_plant_step_equals_ode_integration(scn) -> None:  # type: ignore[no-untyped-def]
    net = network_from_scenario(scn)
    n = net.n_zones
    assert net.mass_zones.tolist() == list(range(n))
    rng = np.random.default_rng(5)
    t_air = rng.uniform(18, 24, n)
    t_mass = rng.uniform(15, 25, n)
    tu = rng.uniform(15, 35, n)
    gains = rng.uniform(0, 300, n)
    extra = np.array([0, 20.0, 0, 0, 0, 0])  # an open window in west
    t_out = -3.0
    plant = CoupledPlant(net, scn.dt_s, t_air, t_mass)
    got_air = plant.step(tu, t_out, gains, net.g_facade_w_per_k + extra).copy()
    got_mass = plant.t_mass_c.copy()
    rhs = _heat_balances(scn, tu, t_out, gains, extra)
    x0 = np.concatenate([t_air, t_mass])
    ref = solve_ivp(rhs, (0.0, scn.dt_s), x0, rtol=1e-11, atol=1e-11, method="DOP853").y[:, -1]
    assert np.max(np.abs(got_air - ref[:n])) < 1e-8
    assert np.max(np.abs(got_mass - ref[n:])) < 1e-8
    assert np.max(np.abs(got_mass - t_mass)) > 0.01
    assert np.max(np.abs(got_air - t_air)) > 0.1

    # a day of steps (cached matrices reused) against one long integration with the same held inputs
    p2 = CoupledPlant(net, scn.dt_s, t_air, t_mass)
    for _ in range(20):
        p2.step(tu, t_out, gains, net.g_facade_w_per_k)
    rhs0 = _heat_balances(scn, tu, t_out, gains, np.zeros(n))
    ref2 = solve_ivp(rhs0, (0.0, 20 * scn.dt_s), x0, rtol=1e-11, atol=1e-11, method="DOP853").y[:, -1]
    assert np.max(np.abs(p2.x - ref2)) < 1e-7


def test_builtin_mass_modes(scn) -> None:  # type: ignore[no-untyped-def]
    """Per office, neighbours held: slow mode 3.5–5 h holding 37–47 % of the Tu → T gain, fast < 15 min."""
    net = network_from_scenario(scn)
    for i, z in enumerate(scn.zone_names):
        loc = local_model(net, z)
        c_a, c_m = net.c_j_per_k[i], net.c_mass_j_per_k[i]
        g_am, g_mo = net.g_air_mass_w_per_k[i], net.g_mass_out_w_per_k[i]
        a = np.array([[-loc.g_loss_w_per_k / c_a, g_am / c_a], [g_am / c_m, -(g_am + g_mo) / c_m]])
        b = np.array([loc.g_flow_w_per_k / c_a, 0.0])
        lam, vec = np.linalg.eig(a)
        w = np.linalg.solve(vec, b)
        gains = vec[0] * w / -lam  # each mode's share of the DC gain c A⁻¹ B
        dc = float(-np.linalg.solve(a, b)[0])
        assert abs(gains.sum() - dc) < 1e-12
        slow, fast = int(np.argmax(-1 / lam)), int(np.argmin(-1 / lam))
        tau_slow_h, tau_fast_min = -1 / lam[slow] / 3600, -1 / lam[fast] / 60
        share = gains[slow] / dc
        assert 3.5 < tau_slow_h < 5.0, (z, tau_slow_h)
        assert 0.37 < share < 0.47, (z, share)
        assert tau_fast_min < 15.0, (z, tau_fast_min)


def test_lockstep_starts_the_mass_at_its_initial_temperature() -> None:
    text = builtin_text(MASS).replace(
        "mass = { c_j_per_k = 350000.0, ua_air_w_per_k = 35.0, ua_out_w_per_k = 0.0 }",
        "mass = { c_j_per_k = 350000.0, ua_air_w_per_k = 35.0, ua_out_w_per_k = 0.0, t_init_c = 12.5 }",
    )
    s = parse_scenario(text, "m.toml")
    lock = Lockstep(s)
    plant = lock.engine.plant  # type: ignore[attr-defined]  # the model engine's coupled plant
    assert plant.t_mass_c[0] == 12.5
    assert plant.t_mass_c[1] == s.zones[1].t_init_c == 19.0


@pytest.mark.parametrize(
    ("mass", "msg"),
    [
        (
            "{ c_j_per_k = -1.0, ua_air_w_per_k = 3.0 }",
            "m.toml: zones[0].mass.c_j_per_k: must be > 0, got -1.0",
        ),
        ("{ ua_air_w_per_k = 35.0 }", "m.toml: zones[0].mass: missing required key 'c_j_per_k'"),
        (
            "{ c_j_per_k = 1e5, ua_air_w_per_k = 0 }",
            "m.toml: zones[0].mass.ua_air_w_per_k: must be > 0, got 0",
        ),
        (
            "{ c_j_per_k = 1e5, ua_air_w_per_k = 3.0, ua_out_w_per_k = -2.0 }",
            "m.toml: zones[0].mass.ua_out_w_per_k: must be >= 0, got -2.0",
        ),
        ("{ c_j_per_k = 1e11, ua_air_w_per_k = 3 }", "m.toml: zones[0].mass.c_j_per_k: must be <= 1e+10 J/K"),
        ("{ c_j_per_k = 1e5, ua_air = 3.0 }", "m.toml: zones[0].mass.ua_air: unknown key 'ua_air'"),
        (
            "{ c_j_per_k = 1e5, ua_air_w_per_k = 3.0, t_init_c = 95.0 }",
            "m.toml: zones[0].mass.t_init_c: must be within [-60, 80] °C (air), got 95",
        ),
        ("3.0", "m.toml: zones[0].mass: expected a table, got float (3.0)"),
    ],
)
def test_bad_mass_fields(mass: str, msg: str) -> None:
    text = builtin_text(MASS).replace(
        "mass = { c_j_per_k = 350000.0, ua_air_w_per_k = 35.0, ua_out_w_per_k = 0.0 }", f"mass = {mass}"
    )
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(text, "m.toml")
    assert str(exc.value).startswith(msg)
    assert "\n" not in str(exc.value)
