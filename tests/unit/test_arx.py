"""ARX identification (orchestrator/arx.py) against the exact ZOH discretisation and the plants.

- single zone, no noise: the first-order coefficients equal the closed-form ZOH step (e^{−α dt} …) to 1e-6;
  with 0.05 K white measurement noise within 5 %;
- the six offices (a per-zone model only approximates the coupled ZOH): the 20-step validation RMSE on
  held-out days is below 0.01 K for every zone;
- paper-six-offices-mass: the selection picks order >= 2 and its 20-step RMSE is at most half of the
  first order's;
- the data checks: a constant input, too few samples, gaps (a row never straddles one).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from building.scenario import load_scenario, parse_scenario
from building.scenario.thermal import network_from_scenario
from orchestrator.arx import FitError, ZoneData, fit_arx, prediction_errors, select_order, usable_rows
from plant_sim.thermal import CoupledPlant
from zone_controller.excitation import excitation

ONE_ZONE = """
[scenario]
name = "one"
dt_s = 500.0
duration_s = 86400.0
[weather]
t_out_c = 5.0
[[zones]]
name = "a"
volume_m3 = 48.125
airflow_m3_per_h = 100.0
[[boundaries]]
zone = "a"
area_m2 = 28.0
u_w_per_m2k = 0.3
t_c = 20.0
[[facades]]
zone = "a"
area_m2 = 4.4
u_w_per_m2k = 0.7594
"""


def _experiment(scn, days: float, seed: int = 1, clock: int = 6):  # type: ignore[no-untyped-def]
    """Open-loop random-binary supply air 15–35 °C and a varying outdoor temperature through the plant.

    Returns y (n, nz), tu (n, nz), t_out (n,)."""
    net = network_from_scenario(scn)
    n, nz = round(days * 86400 / scn.dt_s), net.n_zones
    tu = excitation(n, [15.0] * nz, [35.0] * nz, clock_steps=clock, seed=seed)
    rng = np.random.default_rng(seed + 100)
    k = np.arange(n)
    t_out = (
        5 + 5 * np.sin(2 * np.pi * k * scn.dt_s / 86400) + np.repeat(rng.normal(0, 2, n // 12 + 1), 12)[:n]
    )
    plant = CoupledPlant(net, scn.dt_s, np.full(nz, 20.0))
    y = np.empty((n, nz))
    for i in range(n):
        y[i] = plant.t_room_c
        plant.step(tu[i], float(t_out[i]), np.zeros(nz), net.g_facade_w_per_k)
    return y, tu, t_out


def _zone_data(scn, y, tu, t_out, zone):  # type: ignore[no-untyped-def]
    i = scn.zone_index(zone)
    nb = {z: y[:, scn.zone_index(z)] for z in scn.neighbours(zone)}
    return ZoneData(zone, scn.dt_s, y[:, i], tu[:, i], {"t_out_c": t_out}, nb)


def _exact_first_order(scn) -> tuple[float, float, float, float]:  # type: ignore[no-untyped-def]
    """a1, b0, d0, offset of the single zone by the closed-form ZOH of C dT/dt = Σ g (T_x − T)."""
    z = scn.zones[0]
    rc = scn.physics.rho_kg_per_m3 * scn.physics.cp_j_per_kgk
    c = rc * z.volume_m3
    g_flow = rc * z.airflow_m3_per_h / 3600
    g_fac = sum(f.area_m2 * f.u_w_per_m2k for f in scn.facades)
    g_b = sum(b.area_m2 * b.u_w_per_m2k for b in scn.boundaries)
    q_b = sum(b.area_m2 * b.u_w_per_m2k * b.t_c for b in scn.boundaries)
    g = g_flow + g_fac + g_b
    phi = math.exp(-g / c * scn.dt_s)
    return -phi, (1 - phi) * g_flow / g, (1 - phi) * g_fac / g, (1 - phi) * q_b / g


def test_single_zone_equals_exact_zoh() -> None:
    scn = parse_scenario(ONE_ZONE, "one.toml")
    y, tu, t_out = _experiment(scn, 7)
    m = fit_arx(_zone_data(scn, y, tu, t_out, "a"), 1)
    a1, b0, d0, off = _exact_first_order(scn)
    assert abs(m.a[1] - a1) < 1e-6
    assert abs(m.b[0] - b0) < 1e-6
    assert abs(m.d_of("t_out_c")[0] - d0) < 1e-6
    assert abs(m.offset_c - off) < 1e-6
    assert b0 > 0.2  # the numbers are not trivially small


def test_single_zone_with_noise_within_5_percent() -> None:
    scn = parse_scenario(ONE_ZONE, "one.toml")
    y, tu, t_out = _experiment(scn, 14)
    y_meas = y + np.random.default_rng(7).normal(0.0, 0.05, y.shape)
    m = fit_arx(_zone_data(scn, y_meas, tu, t_out, "a"), 1)
    a1, b0, d0, _ = _exact_first_order(scn)
    for got, want in ((m.a[1], a1), (m.b[0], b0), (m.d_of("t_out_c")[0], d0)):
        assert abs(got - want) < 0.05 * abs(want), (got, want)


def test_six_offices_n_pred_validation_error() -> None:
    scn = load_scenario("paper-six-offices")
    y, tu, t_out = _experiment(scn, 14)
    n = y.shape[0]
    train = np.arange(n) < n * 10 // 14  # ten days to fit, four held out
    for z in scn.zone_names:
        sel = select_order(_zone_data(scn, y, tu, t_out, z), train, ~train, n_pred=20)
        assert sel.chosen.rmse_n < 0.01, (z, sel.chosen)
        assert sel.chosen.order == 1  # no mass: the parsimonious choice
        assert sel.chosen.model.neighbours == scn.neighbours(z)


def test_mass_building_needs_second_order() -> None:
    scn = load_scenario("paper-six-offices-mass")
    y, tu, t_out = _experiment(scn, 14)
    n = y.shape[0]
    train = np.arange(n) < n * 10 // 14
    for z in scn.zone_names:
        sel = select_order(_zone_data(scn, y, tu, t_out, z), train, ~train, n_pred=20)
        first = next(f for f in sel.fits if f.order == 1)
        assert sel.chosen.order >= 2, (z, sel.fits)
        assert sel.chosen.rmse_n <= 0.5 * first.rmse_n, (z, sel.fits)
        assert first.rmse_n > 0.1  # the air-only structure really misses the slow mode


def test_prediction_errors_brute_force() -> None:
    """The vectorised n-step predictor against a plain loop of the difference equation."""
    scn = load_scenario("paper-six-offices-mass")
    y, tu, t_out = _experiment(scn, 3)
    d = _zone_data(scn, y, tu, t_out, "west")
    m = fit_arx(d, 2)
    _, rmse_n, starts = prediction_errors(m, d, 5)
    errs = []
    for s in starts:
        yh = {s - i: d.y[s - i] for i in range(m.na)}
        for k in range(s + 1, s + 6):
            v = m.offset_c - sum(m.a[i] * yh[k - i] for i in range(1, m.na + 1))
            v += sum(m.b[i] * d.u[k - 1 - i] for i in range(len(m.b)))
            v += sum(c * d.w["t_out_c"][k - 1 - i] for i, c in enumerate(m.d_of("t_out_c")))
            for z, cs in m.coupling:
                v += sum(c * d.nb[z][k - i] for i, c in enumerate(cs))
            yh[k] = v
        errs.append(yh[s + 5] - d.y[s + 5])
    assert rmse_n == pytest.approx(float(np.sqrt(np.mean(np.square(errs)))), rel=1e-12)
    assert rmse_n > 1e-4


def test_constant_input_is_refused_naming_it() -> None:
    scn = parse_scenario(ONE_ZONE, "one.toml")
    y, tu, _ = _experiment(scn, 3)
    d = ZoneData("a", scn.dt_s, y[:, 0], tu[:, 0], {"t_out_c": np.full(y.shape[0], 5.0)})
    with pytest.raises(FitError, match=r"column 't_out_c' is constant \(5\) .*rank"):
        fit_arx(d, 1)
    d = ZoneData("a", scn.dt_s, y[:, 0], np.full(y.shape[0], 21.0))
    with pytest.raises(FitError, match=r"'a\.t_supply_c' is constant"):
        fit_arx(d, 1)


def test_too_few_samples() -> None:
    scn = parse_scenario(ONE_ZONE, "one.toml")
    y, tu, t_out = _experiment(scn, 0.1)
    with pytest.raises(FitError, match=r"too few samples: \d+ usable rows .* for 4 parameters"):
        fit_arx(_zone_data(scn, y[:10], tu[:10], t_out[:10], "a"), 1)


def test_gaps_cut_the_rows() -> None:
    ok = np.ones(12, dtype=bool)
    ok[5] = False
    assert usable_rows(ok, 2).tolist() == [2, 3, 4, 8, 9, 10, 11]
    # a fit with NaN gaps equals the fit on the rows that do not touch them
    scn = parse_scenario(ONE_ZONE, "one.toml")
    y, tu, t_out = _experiment(scn, 4)
    y_gap = y[:, 0].copy()
    y_gap[100:130] = np.nan
    m = fit_arx(ZoneData("a", scn.dt_s, y_gap, tu[:, 0], {"t_out_c": t_out}), 1)
    a1, b0, _, _ = _exact_first_order(scn)
    assert abs(m.a[1] - a1) < 1e-6
    assert abs(m.b[0] - b0) < 1e-6


def test_single_zone_with_mass_equals_the_true_second_order_model() -> None:
    """One office with a mass node: the second-order fit equals ``physical_zone_model`` (exact ZOH of the
    2R2C, its transfer-function form by determinants) to 1e-6 — two independent computations."""
    from orchestrator.identify import physical_zone_model

    mass = "mass = { c_j_per_k = 4.0e5, ua_air_w_per_k = 40.0, ua_out_w_per_k = 7.0 }\n"
    text = ONE_ZONE.replace("airflow_m3_per_h = 100.0\n", "airflow_m3_per_h = 100.0\n" + mass)
    scn = parse_scenario(text, "one-mass.toml")
    y, tu, t_out = _experiment(scn, 7)
    got = fit_arx(_zone_data(scn, y, tu, t_out, "a"), 2)
    want = physical_zone_model(scn, "a")
    assert want.na == 2
    for g, w in ((got.a, want.a), (got.b, want.b), (got.d_of("t_out_c"), want.d_of("t_out_c"))):
        assert np.max(np.abs(np.array(g) - np.array(w))) < 1e-6, (g, w)
    assert abs(got.offset_c - want.offset_c) < 1e-6
    assert min(abs(p) for p in want.poles()) > 0.1  # both modes are there (fast 11 min, slow ~4 h)
