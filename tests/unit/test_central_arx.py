"""The centralised MPC on identified (ARX) models: the joint predictor against a brute-force
simulation of the zones' ARX equations, and the MPC on the physics' own ARX models against the MPC on
the physics."""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from building.scenario import Scenario, load_scenario
from building.scenario.series import compile_series, horizon_extra
from building.scenario.thermal import local_model, network_from_scenario
from building.scenario.zone_model import ZoneModel, model_from_arrays
from orchestrator.central import CentralMpc
from orchestrator.central_arx import ArxHistory, JointArx, physical_arx
from orchestrator.simulate import simulate

ZONES = ("z0", "z1", "z2")


def _models(dt_s: float) -> list[ZoneModel]:
    """Orders 3, 2, 1; z2 with a delay (not decoupled); lag-0 couplings both ways."""
    return [
        model_from_arrays(
            "z0",
            dt_s,
            np.poly([0.95, 0.6, 0.3]),
            np.array([0.08, 0.02, 0.01]),
            d={"t_out_c": np.array([0.01, 0.004, -0.002])},
            coupling={"z1": np.array([0.03, 0.02, -0.01, 0.005]), "z2": np.array([0.02, 0.01, 0.0, 0.0])},
            offset_c=0.07,
        ),
        model_from_arrays(
            "z1",
            dt_s,
            np.poly([0.9, 0.5]),
            np.array([0.1, 0.05]),
            d={"t_out_c": np.array([0.02, -0.005])},
            coupling={"z0": np.array([0.04, 0.01, 0.002])},
            offset_c=-0.03,
        ),
        model_from_arrays(
            "z2",
            dt_s,
            np.poly([0.92]),
            np.array([0.07]),
            nk=2,
            d={"t_out_c": np.array([0.015])},
            coupling={"z0": np.array([0.05, 0.01])},
            offset_c=0.02,
        ),
    ]


def _brute(
    zones: tuple[str, ...],
    models: list[ZoneModel],
    dec: list[bool],
    ev: np.ndarray,
    ey: np.ndarray,
    y_past: np.ndarray,
    u_past: np.ndarray,
    d_past: np.ndarray,
    t0_past: np.ndarray,
    v: np.ndarray,
    t0_fc: np.ndarray,
    r: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The zones' equations written out one coefficient at a time, every step's unknowns
    [y(k+1) | u(k) | δ(k)] from one linear system (dicts of time → value, newest past at time −1/0)."""
    n = len(models)
    idx = {z: i for i, z in enumerate(zones)}
    h = y_past.shape[1]
    # times: y(−h+1 … 0), u, δ (−h … −1), T0 (−h … −1), then T0(0 …) the forecast
    y = {i: {-h + 1 + t: float(y_past[i, t]) for t in range(h)} for i in range(n)}
    u = {i: {-h + t: float(u_past[i, t]) for t in range(h)} for i in range(n)}
    dl = {i: {-h + t: float(d_past[i, t]) for t in range(h)} for i in range(n)}
    t0 = {-h + t: float(t0_past[t]) for t in range(h)}
    for j, x in enumerate(t0_fc):
        t0[j] = float(x)
    n_steps = v.shape[0]
    for k in range(n_steps):
        # unknowns: y_i(k+1) at i, u_i(k) at n+i, δ_i(k) at 2n+i
        mat = np.zeros((3 * n, 3 * n))
        rhs = np.zeros(3 * n)
        for i, m in enumerate(models):
            # y_i(k+1) = −Σ a y_i + Σ b u_i(k−nk−l) + Σ d T0(k−l) + Σ c y_j(k+1−l) + offset + r
            mat[i, i] = 1.0
            rhs[i] = m.offset_c + r[i]
            for l_, a in enumerate(m.a[1:], start=1):
                rhs[i] -= a * y[i][k + 1 - l_]
            for l_, b in enumerate(m.b):
                t = k - m.nk - l_
                if t == k:
                    mat[i, n + i] -= b
                else:
                    rhs[i] += b * u[i][t]
            for l_, dd in enumerate(m.d_of("t_out_c")):
                rhs[i] += dd * t0[k - l_]
            for z, cz in m.coupling:
                jz = idx[z]
                for l_, c in enumerate(cz):
                    if l_ == 0:
                        mat[i, jz] -= c
                    else:
                        rhs[i] += c * y[jz][k + 1 - l_]
            # u_i(k) = e_v v + e_y y_i(k) + δ_i(k)
            mat[n + i, n + i] = 1.0
            mat[n + i, 2 * n + i] = -1.0
            rhs[n + i] = ev[i] * v[k, i] + ey[i] * y[i][k]
            # b0 δ(k) + Σ b_l δ(k−l) + Σ_j Σ_l c_jl y_j(k+1−l) = 0  (zones with decoupling; else δ = 0)
            mat[2 * n + i, 2 * n + i] = m.b[0] if dec[i] else 1.0
            if dec[i]:
                for l_, b in enumerate(m.b[1:], start=1):
                    rhs[2 * n + i] -= b * dl[i][k - l_]
                for z, cz in m.coupling:
                    jz = idx[z]
                    for l_, c in enumerate(cz):
                        if l_ == 0:
                            mat[2 * n + i, jz] += c
                        else:
                            rhs[2 * n + i] -= c * y[jz][k + 1 - l_]
        sol = np.linalg.solve(mat, rhs)
        for i in range(n):
            y[i][k + 1] = float(sol[i])
            u[i][k] = float(sol[n + i])
            dl[i][k] = float(sol[2 * n + i])
    out_y = np.array([[y[i][k + 1] for i in range(n)] for k in range(n_steps)])
    out_u = np.array([[u[i][k] for i in range(n)] for k in range(n_steps)])
    out_d = np.array([[dl[i][k] for i in range(n)] for k in range(n_steps)])
    return out_y, out_u, out_d


def test_joint_predictor_matches_the_arx_equations() -> None:
    models = _models(600.0)
    dec = [True, True, False]
    arx = JointArx(models, ZONES, dec, 4, [None, None, None], [1.0, 1.0, 1.0])
    assert not arx.dec[2]
    assert arx.h >= 4
    rng = np.random.default_rng(3)
    n, h, n_steps = 3, arx.h, 12
    hist = ArxHistory(
        y=20 + rng.normal(size=(n, h)),
        u=25 + rng.normal(size=(n, h)),
        delta=rng.normal(size=(n, h)),
        t0=rng.normal(size=h),
    )
    t0_fc = rng.normal(size=n_steps)
    r = rng.normal(scale=0.1, size=n)
    v_free = np.tile(rng.normal(size=n) + 25, (n_steps, 1))  # the free response: v held
    v_step = v_free.copy()
    v_step[3:, 0] += 1.0  # a step of zone z0's input at k+3
    args = (hist.y, hist.u, hist.delta, hist.t0)
    for v in (v_free, v_step):
        got = arx.rollout(hist, v, t0_fc, r)
        want = _brute(ZONES, models, dec, arx.ev, arx.ey, *args, v, t0_fc, r)
        for g, w in zip(got, want, strict=True):
            assert np.max(np.abs(g - w)) < 1e-12 * max(1.0, float(np.max(np.abs(w))))
    step = arx.rollout(hist, v_step, t0_fc, r)[0] - arx.rollout(hist, v_free, t0_fc, r)[0]
    assert np.all(step[:3] == 0.0)
    assert abs(step[3, 0]) > 0.05
    assert abs(step[-1, 2]) > 1e-3  # through the coupling into z2 (not decoupled) …
    assert np.max(np.abs(step[:, 1])) < 1e-12  # … but not into z1: its decoupling cancels it
    # the one-step close with the input u(k) given: the rollout's first step back
    y1, u1, d1 = arx.rollout(hist, v_step[:1], t0_fc[:1], r)
    v0, d0, yk1 = arx.close(hist, u1[0], float(t0_fc[0]), r)
    assert np.allclose(v0, v_step[0], atol=1e-12)
    assert np.allclose(yk1, y1[0], atol=1e-12)
    assert np.allclose(d0, d1[0], atol=1e-12)


def test_central_prediction_maps_match_the_arx_equations() -> None:
    """The central MPC's free response x0 and its moves' map Θ (and Tu's) on models of every order,
    against the brute-force recursion from the MPC's own past, at a step in the middle of a run."""
    base = load_scenario("paper-decoupling")
    names = base.zone_names[:3]
    assert len(base.zone_names) >= 3
    models = _models(base.dt_s)
    ren = {"z0": names[0], "z1": names[1], "z2": names[2]}
    # couple to the scenario's zones by name (the physics of the others stays: physical_arx)
    models = [
        dc.replace(m, zone=ren[m.zone], coupling=tuple((ren[z], c) for z, c in m.coupling)) for m in models
    ]
    zs = tuple(
        dc.replace(z, controller=dc.replace(z.controller, decoupling=False)) if z.name == names[2] else z
        for z in base.zones
    )
    scn = dc.replace(base, zones=zs, models=tuple(models))  # the other zones: their physics as ARX
    series = compile_series(scn, horizon_extra(scn))
    c = CentralMpc(scn, series.setpoint_c, series.occupancy)
    assert c.arx is not None
    rng = np.random.default_rng(5)
    t = np.array([z.t_init_c for z in scn.zones])
    for k in range(6):
        c.k = k
        c.t_room_c = t + rng.normal(scale=0.2, size=t.size)
        c.t_out_fc = np.asarray(series.t_out_c[k : k + c.n_pred], dtype=float)
        c.solve()
    c.k = 6
    c.t_room_c = t + 0.3
    c.t_out_fc = np.asarray(series.t_out_c[6 : 6 + c.n_pred], dtype=float)
    c.shadow()
    hist = c._hist
    assert hist is not None
    all_models = c._models
    arx = c.arx
    zones = tuple(scn.zone_names)
    dec = [bool(x) for x in arx.dec]
    assert dec[2] is False
    assert dec[0]
    v_free = np.tile(c.v_prev, (c.n_pred, 1))
    args = (hist.y, hist.u, hist.delta, hist.t0)
    y_f, u_f, _ = _brute(zones, all_models, dec, arx.ev, arx.ey, *args, v_free, c.t_out_fc, c.d_hat)
    assert np.max(np.abs(c._x0 - y_f.ravel())) < 1e-11
    ff0 = c._ff(6, c.n_ctrl)
    assert np.max(np.abs(c._tu_c - (u_f[: c.n_ctrl] + ff0).ravel())) < 1e-11
    x = rng.normal(size=c.nx)
    v_mv = v_free + (c.lblk @ x).reshape(c.n_pred, c.n)
    y_m, u_m, _ = _brute(zones, all_models, dec, arx.ev, arx.ey, *args, v_mv, c.t_out_fc, c.d_hat)
    assert np.max(np.abs(c._x0 + c.theta @ x - y_m.ravel())) < 1e-11
    tu_m = (u_m[: c.n_ctrl] + ff0).ravel()
    assert np.max(np.abs(c._tu_c + c.tu_x @ x - tu_m)) < 1e-11


def _physics_as_models(scn: Scenario) -> Scenario:
    net = network_from_scenario(scn)
    return dc.replace(scn, models=tuple(physical_arx(local_model(net, z), scn.dt_s) for z in scn.zone_names))


def test_central_on_the_physics_arx_equals_central_on_physics() -> None:
    """Zones without walls between them: the exact sampled physics is the first-order ARX of
    ``physical_arx`` (no cross terms), so the central MPC on those models is the central MPC on the
    physics, limits (the QP is active at most steps), eq. 11 modes, shifts and gains feed-forward
    included. With walls the models' neighbour-linear-in-a-step coupling differs from the exact
    coupled discretisation by O(dt²) cross terms: close, not equal."""
    scn = load_scenario("paper-constrained")
    scn = dc.replace(scn, walls=(), duration_s=120 * scn.dt_s)
    phys = simulate(scn, central=True).recorder
    ident = simulate(_physics_as_models(scn), central=True).recorder
    for col in ("t_room_c", "t_supply_c"):
        assert np.max(np.abs(phys.num[col] - ident.num[col])) < 1e-9
    assert float(np.ptp(phys.num["t_supply_c"])) > 1.0  # the run does something
    assert sum(s != "skipped" for row in phys.text["qp_status"] for s in row) > 100  # with its limits
    coupled = load_scenario("paper-decoupling")
    phys = simulate(coupled, central=True).recorder
    ident = simulate(_physics_as_models(coupled), central=True).recorder
    gap = np.max(np.abs(phys.num["t_supply_c"] - ident.num["t_supply_c"]))
    assert 1e-6 < gap < 5e-3  # measured 2.1e-3 K
