"""The sparse plant (Taylor series of the exact ZOH step, plant_sim.thermal) against the dense one
(matrix exponential of the augmented system): the same trajectories to 1e-12 K."""

from __future__ import annotations

import math

import numpy as np
import pytest

from building.scenario import load_scenario, parse_scenario
from building.scenario.generate import generate_building
from building.scenario.thermal import network_from_scenario
from plant_sim.thermal import SPARSE_MIN_STATES, CoupledPlant, _series_terms


def _both(name: str) -> tuple[CoupledPlant, CoupledPlant, np.ndarray]:
    if name == "generated":
        scn = parse_scenario(generate_building(2, 3, 4, seed=3), "generated")
    else:
        scn = load_scenario(name)
    net = network_from_scenario(scn)
    t0 = np.array([z.t_init_c for z in scn.zones])
    tm = np.array([z.mass.t_init_c for z in scn.zones if z.mass is not None])
    dense = CoupledPlant(net, scn.dt_s, t0, tm, sparse=False)
    sparse = CoupledPlant(net, scn.dt_s, t0, tm, sparse=True)
    return dense, sparse, net.g_facade_w_per_k


@pytest.mark.parametrize("name", ["generated", "paper-six-offices-mass", "winter-week"])
def test_sparse_equals_dense(name: str) -> None:
    dense, sparse, g_fac = _both(name)
    n = g_fac.size
    rng = np.random.default_rng(7)
    worst = 0.0
    moved = 0.0
    prev = dense.t_room_c.copy()
    for k in range(200):
        tu = rng.uniform(15.0, 35.0, n)
        gains = rng.uniform(0.0, 400.0, n)
        t_out = float(rng.uniform(-15.0, 15.0))
        gf = g_fac * (1.8 if 60 <= k < 80 else 1.0)  # an open window changes A for a while
        a = dense.step(tu, t_out, gains, gf).copy()
        b = sparse.step(tu, t_out, gains, gf).copy()
        worst = max(worst, float(np.abs(a - b).max()))
        moved = max(moved, float(np.abs(a - prev).max()))
        prev = a
    assert worst <= 1e-12
    assert moved > 0.1  # the inputs really moved the rooms [K per step]
    np.testing.assert_allclose(sparse.x, dense.x, rtol=0, atol=1e-12)  # the mass nodes too
    assert len(sparse._sparse_cache) == 2  # one system per facade vector


@pytest.mark.parametrize("dt_s", [3600.0, 86400.0])
def test_sparse_equals_dense_over_long_steps(dt_s: float) -> None:
    """Steps of many substeps (‖dt A‖ ≫ 2): round-off grows with the substeps, the agreement holds."""
    scn = parse_scenario(generate_building(2, 3, 4, seed=3), "generated")
    net = network_from_scenario(scn)
    t0 = np.array([z.t_init_c for z in scn.zones])
    dense = CoupledPlant(net, dt_s, t0, sparse=False)
    sparse = CoupledPlant(net, dt_s, t0, sparse=True)
    rng = np.random.default_rng(11)
    n = net.n_zones
    for _ in range(30):
        tu = rng.uniform(15.0, 35.0, n)
        gains = rng.uniform(0.0, 400.0, n)
        t_out = float(rng.uniform(-15.0, 15.0))
        a = dense.step(tu, t_out, gains, net.g_facade_w_per_k).copy()
        b = sparse.step(tu, t_out, gains, net.g_facade_w_per_k).copy()
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-10)


def test_default_is_sparse_from_the_threshold() -> None:
    scn = load_scenario("campus-100")
    net = network_from_scenario(scn)
    t0 = np.full(net.n_zones, 20.0)
    assert not CoupledPlant(net, scn.dt_s, t0).sparse  # 100 < SPARSE_MIN_STATES
    assert SPARSE_MIN_STATES <= 1000  # campus-1000 integrates sparsely
    assert SPARSE_MIN_STATES > 100


@pytest.mark.parametrize("nu", [0.05, 0.5, 1.0, 2.0])
def test_series_terms_is_the_smallest_meeting_the_bound(nu: float) -> None:
    j = _series_terms(nu)

    def tail(m: int) -> float:
        return nu**m * math.exp(nu) / math.factorial(m + 1)

    assert tail(j) <= 1e-17
    assert j == 1 or tail(j - 1) > 1e-17
