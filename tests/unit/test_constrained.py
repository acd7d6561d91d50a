"""Occupancy shift (eq. 15) and constrained GPC (eq. 16–17): paper Fig. 5–7 and QP properties.

- Fig. 5/6: with the shift the room is within 0.2 K of the occupied setpoint within one step of
  occupancy start; classic GPC (no shift) arrives late, with a measured error at occupancy start.
- Fig. 7: with supply air limited to 15–24 °C, Tu never leaves [15, 24]; the v-limits move with the
  neighbours' predictions exactly as the decoupling law says.
- With no limit active the QP solution equals the unconstrained law to 1e-6.
- Hypothesis: for random states, setpoints, disturbances and neighbour plans every returned move meets
  the hard limits, and the QP solution satisfies its KKT conditions.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from building.scenario import Scenario, load_scenario
from building.scenario.series import compile_series
from orchestrator.simulate import horizon_extra, simulate
from plant_sim.timeseries import Recorder
from zone_controller.controller import NeighbourPlan
from zone_controller.limits import Limits
from zone_controller.zone import ZoneLogic


def run(scn: Scenario, **override: object) -> Recorder:
    settings_ = {z.name: dc.replace(z.controller, **override) for z in scn.zones}
    return simulate(scn, settings=settings_).recorder


@pytest.fixture(scope="module")
def occupancy_runs() -> tuple[Scenario, Recorder, Recorder]:
    scn = load_scenario("paper-occupancy")
    return scn, run(scn, shift=True), run(scn, shift=False)


def _arrival(rec: Recorder, zi: int) -> list[tuple[int, float, int]]:
    """For each occupancy start ks: (ks, error at ks, first step within 0.2 K of the occupied setpoint)."""
    t = rec.num["t_room_c"][:, zi]
    w = rec.num["setpoint_c"][:, zi]
    occ = rec.num["occupancy"][:, zi]
    out = []
    for ks in np.flatnonzero(np.diff(occ) > 0) + 1:
        lo = max(0, ks - 30)
        within = np.flatnonzero(np.abs(t[lo : ks + 30] - w[ks]) <= 0.2) + lo
        out.append((int(ks), float(t[ks] - w[ks]), int(within[0])))
    return out


def test_fig5_fig6_shift_reaches_setpoint_when_occupancy_starts(
    occupancy_runs: tuple[Scenario, Recorder, Recorder],
) -> None:
    scn, with_shift, classic = occupancy_runs
    checked = 0
    for z in scn.zone_names:
        zi = scn.zone_index(z)
        if classic.num["occupancy"][:, zi].max() == 0:
            continue
        for (ks, err_s, first_s), (_, err_c, first_c) in zip(
            _arrival(with_shift, zi), _arrival(classic, zi), strict=True
        ):
            assert ks - 1 <= first_s <= ks + 1, (z, ks, first_s)  # just in time, not early, not late
            assert abs(err_s) <= 0.2
            # classic GPC misses the window: measured 1.26 K short and 4 steps late on this scenario
            assert err_c < -1.0, (z, err_c)
            assert first_c >= ks + 3, (z, first_c)
            checked += 1
    assert checked >= 5
    # the shift search really chose shifted references before occupancy
    assert with_shift.num["shift"].max() >= 2
    assert classic.num["shift"].max() == 0


@pytest.fixture(scope="module")
def constrained() -> tuple[Scenario, Recorder]:
    scn = load_scenario("paper-constrained")
    return scn, simulate(scn).recorder


def test_fig7_supply_air_never_leaves_its_limits(constrained: tuple[Scenario, Recorder]) -> None:
    scn, rec = constrained
    tu = rec.num["t_supply_c"]
    assert scn.zones[0].controller.t_supply_max_c == 24.0
    assert tu.min() >= 15.0
    assert tu.max() <= 24.0
    # the limit was really reached (the QP worked for it), not avoided by a quiet scenario
    assert np.isclose(tu.max(), 24.0)
    statuses = [s for row in rec.text["qp_status"] for s in row]
    assert statuses.count("Solved") + statuses.count("AlmostSolved") >= 10
    assert not any(s.startswith("fallback") for s in statuses)
    assert ((rec.num["active"].astype(int) & 2) > 0).sum() >= 5


def test_fig7_v_limits_move_with_neighbour_predictions() -> None:
    scn = load_scenario("paper-constrained")
    se = compile_series(scn, horizon_extra(scn))
    zl = ZoneLogic.from_scenario("central", scn)
    t_nb = np.full(len(zl.neighbours), 21.0)
    zl.begin(0, 0.0, 21.0, t_nb, se.t_out_c[:20])
    flat = {z: NeighbourPlan(0, 21.0, np.full(20, 21.0)) for z in zl.neighbours}
    r0, _ = zl.limits_rhs(flat)
    lo0, hi0 = zl.limits.v_limits(r0, zl.t_supply_prev_c)
    # one neighbour predicts +1 K over the whole horizon (its current temperature unchanged)
    moved = dict(flat)
    n0 = zl.neighbours[0]
    moved[n0] = NeighbourPlan(0, 21.0, np.full(20, 22.0))
    r1, _ = zl.limits_rhs(moved)
    lo1, hi1 = zl.limits.v_limits(r1, zl.t_supply_prev_c)
    dec = zl.decoupler
    assert dec is not None
    # at the applied step only the in-step increment ΔT̂ moves the limit: Δoff0 = f_n · 1 K
    assert hi1 - hi0 == pytest.approx(-dec.f_nb[0] / dec.e_v, abs=1e-12)
    assert lo1 - lo0 == pytest.approx(-dec.f_nb[0] / dec.e_v, abs=1e-12)
    assert abs(hi1 - hi0) > 1e-3
    # later in the horizon the neighbour's level enters through e_n: c_j moves by e_n · 1 K (j ≥ 1)
    assert np.allclose((r1.c - r0.c)[1:], dec.e_nb[0], atol=1e-12)


def _zone_at_random_state(seed: int, **override: object) -> tuple[ZoneLogic, dict[str, NeighbourPlan]]:
    scn = load_scenario("paper-constrained")
    zi = scn.zone_index("west")
    cs = dc.replace(scn.zones[zi].controller, **override)
    zl = ZoneLogic.from_scenario("west", scn, cs)
    rng = np.random.default_rng(seed)
    n_nb = len(zl.neighbours)
    y = rng.uniform(17, 25)
    t_nb = rng.uniform(17, 25, n_nb)
    fc = 5 + np.cumsum(rng.choice([0.0, 0.0, 0.0, rng.uniform(-4, 4)], 20))
    zl.begin(0, 0.0, y, t_nb, fc)
    zl.gpc.u_prev = rng.uniform(10, 30)
    zl.t_supply_prev_c = rng.uniform(15, 24)
    zl.gpc.prepare(y, fc)  # redo the free response from the randomised past
    zl.k = int(rng.integers(0, 150))
    plans = {
        z: NeighbourPlan(zl.k, float(t_nb[i]), t_nb[i] + np.cumsum(rng.normal(0, 0.3, 20)))
        for i, z in enumerate(zl.neighbours)
    }
    zl._solve()
    return zl, plans


def test_qp_equals_unconstrained_when_no_limit_is_active() -> None:
    checked = 0
    for seed in range(40):
        zl, plans = _zone_at_random_state(seed, t_supply_min_c=-100.0, t_supply_max_c=200.0)
        r, _ = zl.limits_rhs(plans)
        assert zl.limits.feasible(zl._du, r)
        x, status, _ = zl.qp_for(r)  # force the solver although it would be skipped
        assert status in ("Solved", "AlmostSolved")
        assert np.max(np.abs(x - zl._du)) < 1e-6
        checked += 1
    assert checked == 40


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    dtu=st.one_of(st.none(), st.floats(0.3, 3.0)),
    dy=st.one_of(st.none(), st.floats(0.05, 1.0)),
    lam_u=st.floats(0.0, 200.0),
)
def test_property_hard_limits_and_kkt(seed: int, dtu: float | None, dy: float | None, lam_u: float) -> None:
    zl, plans = _zone_at_random_state(seed, dt_supply_max_c=dtu, dt_room_max_c=dy, lambda_u=lam_u)
    # a previous supply air inside reach of the box keeps the hard limits satisfiable
    r, _ = zl.limits_rhs(plans)
    x, status, slack = zl.qp_for(r)
    res = zl.last_qp
    assert res is not None
    if status in ("Solved", "AlmostSolved"):
        qp = zl._qp_solver()
        n = qp.n
        mode = "dist" if zl.gpc.dist_mode else "normal"
        hess = 2.0 * (zl.settings.lambda_y * zl.gpc.pred.g.T @ zl.gpc.pred.g)
        if mode == "normal":
            hess += 2.0 * zl.settings.lambda_u * np.eye(n)
        q = zl._gty @ (zl.gpc.base - zl._w_sel)
        z_full = np.concatenate([x, [slack]]) if qp.soft else x
        p_full = np.zeros((qp.nz, qp.nz))
        p_full[:n, :n] = hess
        q_full = np.concatenate([q, [qp.rho1]]) if qp.soft else q
        if qp.soft:
            p_full[n, n] = 2 * qp.rho2
        b = (
            np.concatenate([zl.limits.b_hard(r), zl.limits.b_soft(r), [0.0]])
            if qp.soft
            else zl.limits.b_hard(r)
        )
        gap = b - qp.a @ z_full
        scale = 1.0 + np.abs(q_full).max()
        # primal feasibility, dual feasibility, stationarity, complementarity
        assert gap.min() >= -1e-6
        assert res.z.min() >= -1e-8
        assert np.max(np.abs(p_full @ z_full + q_full + qp.a.T @ res.z)) <= 1e-5 * scale
        assert np.max(np.abs(res.z * gap)) <= 1e-5 * scale
    # whatever the status, the command applied meets the hard limits
    tu_prev = zl.t_supply_prev_c
    c = zl.command(plans)
    assert 15.0 - 1e-9 <= c.t_supply_c <= 24.0 + 1e-9
    if dtu is not None:
        assert abs(c.t_supply_c - tu_prev) <= dtu + 1e-6


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    dtu=st.one_of(st.none(), st.floats(0.3, 3.0)),
    dy=st.one_of(st.none(), st.floats(0.05, 1.0)),
    mode=st.sampled_from(["normal", "dist"]),
)
def test_daqp_and_clarabel_reach_the_same_optimum(
    seed: int, dtu: float | None, dy: float | None, mode: str
) -> None:
    """The zones' QP backend (daqp, active set) against clarabel (interior point) on the same QP, in
    both modes (eq. 11's "dist": Λu = 0 and a 1e-9 ridge, the hardest for a Cholesky): the same optimal
    cost to 1e-6 relative, both feasible; the moves agree to clarabel's tolerance."""
    from zone_controller.qp import QpSolver

    zl, plans = _zone_at_random_state(seed, dt_supply_max_c=dtu, dt_room_max_c=dy, lambda_u=80.0)
    r, _ = zl.limits_rhs(plans)
    lim = zl.limits
    g = zl.gpc.pred.g
    gtg = zl.settings.lambda_y * g.T @ g
    n_c = g.shape[1]
    hess = {
        "normal": 2.0 * (gtg + zl.settings.lambda_u * np.eye(n_c)),
        "dist": 2.0 * (gtg + 1e-9 * np.eye(n_c)),
    }
    q = zl._gty @ (zl.gpc.base - zl._w_sel)
    out = {}
    for backend in ("daqp", "clarabel"):
        qp = QpSolver(hess, lim.a_hard, lim.a_soft, backend=backend)
        res = qp.solve(mode, q, lim.b_hard(r), lim.b_soft(r))
        assert res.ok, (backend, res.status)
        z = np.concatenate([res.x, [res.slack]]) if qp.soft else res.x
        p = np.zeros((qp.nz, qp.nz))
        p[: qp.n, : qp.n] = hess[mode]
        qf = np.concatenate([q, [qp.rho1]]) if qp.soft else q
        if qp.soft:
            p[qp.n, qp.n] = 2 * qp.rho2
        b = np.concatenate([lim.b_hard(r), lim.b_soft(r), [0.0]]) if qp.soft else lim.b_hard(r)
        assert np.max(qp.a @ z - b) <= 1e-6, backend
        out[backend] = (0.5 * z @ p @ z + qf @ z, res.x)
    (c_d, x_d), (c_c, x_c) = out["daqp"], out["clarabel"]
    assert abs(c_d - c_c) <= 1e-6 * max(1.0, abs(c_c))
    assert c_d <= c_c + 1e-9 * max(1.0, abs(c_c))  # the exact active-set optimum is never worse
    if mode == "normal":  # with Λu = 0 the moves are not unique to clarabel's tolerance
        assert np.max(np.abs(x_d - x_c)) <= 1e-2


@pytest.mark.parametrize("central", [False, True])
def test_supply_room_difference_and_output_level_limits(central: bool) -> None:
    """Eq. 16–17's other rows as scenario options, in the zones' QP and in the centralised MPC:
    |Tu − T| <= 2 K (hard) on `paper-constrained` (0 °C outside: an outer office needs about 2.1 K
    to hold 21 °C, so the limit binds), and T >= 20 °C (soft) against the north office's setpoint
    step down to 18 °C. Without them: |Tu − T| reaches 2.7 K and north falls below 18.3 °C."""
    base = load_scenario("paper-constrained")

    def run(n_steps: int, **over: float) -> tuple[np.ndarray, np.ndarray]:
        zones = tuple(dc.replace(z, controller=dc.replace(z.controller, **over)) for z in base.zones)
        scn = dc.replace(base, duration_s=n_steps * base.dt_s, zones=zones)
        rec = simulate(scn, central=central).recorder
        return rec.num["t_room_c"], rec.num["t_supply_c"]

    t0, tu0 = run(100)  # past north's step at 12 h (k = 87)
    assert np.abs(tu0 - t0).max() > 2.5
    assert t0[:, base.zone_index("north")].min() < 18.3
    t1, tu1 = run(40, dt_supply_room_max_c=2.0)  # it binds from the start (the outer offices need 2.1 K)
    assert np.abs(tu1 - t1).max() <= 2.0 + 1e-6
    assert np.abs(tu1 - t1).max() >= 2.0 - 1e-6  # binding
    t2, _ = run(100, t_room_min_c=20.0)
    north = t2[:, base.zone_index("north")]
    assert north.min() >= 20.0 - 1e-3
    assert north.min() <= 20.0 + 1e-3  # binding (the setpoint asks for 18)


@pytest.mark.parametrize("controller", ["gpc", "central", "pid"])
def test_hvac_mode_heating_or_cooling_only(controller: str) -> None:
    """``hvac_mode``: a heating-only air handler never supplies air colder than the room (no cooling),
    a cooling-only one never warmer, in the zones' QP, the centralised MPC and the PID. On
    `paper-constrained` north's setpoint steps down from 21 to 18 °C at 12 h: with both, the controllers
    cool it down (Tu < T by more than 0.3 K); heating only, north floats down at Tu = T (the limit binds)
    and the other offices still heat; cooling only, every office falls (0 °C outside) at Tu <= T
    until the box (Tu >= 15 °C) wins. The centralised MPC (slow) runs heating only."""
    base = load_scenario("paper-constrained")
    north = base.zone_index("north")

    kind = "pid" if controller == "pid" else "gpc"

    def run(mode: str) -> tuple[np.ndarray, np.ndarray]:
        zones = tuple(
            dc.replace(z, controller=dc.replace(z.controller, hvac_mode=mode, kind=kind)) for z in base.zones
        )
        scn = dc.replace(base, duration_s=(94 if controller == "central" else 100) * base.dt_s, zones=zones)
        rec = simulate(scn, central=controller == "central").recorder
        return rec.num["t_room_c"], rec.num["t_supply_c"]

    t1, tu1 = run("heating")
    d = tu1 - t1
    assert d.min() >= -1e-9
    assert d[88:, north].min() <= 1e-8  # binding: north floats
    assert np.delete(d, north, axis=1).max() > 1.0  # the others heat
    if controller == "central":  # slow (a QP of all zones every step): the heating-only rows only
        return
    t0, tu0 = run("both")
    assert (tu0 - t0)[:, north].min() < -0.3  # cools north after its step down
    assert t1[88:94, north].mean() > t0[88:94, north].mean() + 0.1  # north falls slower than when cooled
    t2, tu2 = run("cooling")
    assert (tu2 - np.maximum(t2, 15.0)).max() <= 1e-9  # Tu <= T, unless T is below the box (15 °C)
    assert np.all(t2[-1] < 16.0)  # every office fell to the box's steady state (the central office the least)


def test_hvac_mode_rows_are_one_half_of_the_symmetric_limit() -> None:
    """Heating only is the lower half of |Tu − ŷ| <= 0 (the row −(Tu − ŷ) <= 0), cooling only the upper
    half; a move sequence whose Tu dips below ŷ is infeasible heating only and feasible cooling only."""
    rng = np.random.default_rng(3)
    n_pred, n_c = 6, 4
    g = np.tril(rng.uniform(0.05, 0.3, (n_pred, n_c)))
    args = (g, 0.7, 0.4, np.zeros(0), np.zeros(0), 15.0, 35.0)
    sym = Limits(*args, dt_supply_room_max_c=1e-12)
    heat = Limits(*args, hvac_mode="heating")
    cool = Limits(*args, hvac_mode="cooling")
    assert (heat.tr_lo, heat.tr_hi, cool.tr_lo, cool.tr_hi) == (0.0, None, None, 0.0)
    n_box = 2 * n_c
    np.testing.assert_array_equal(heat.a_hard[n_box:], sym.a_hard[n_box + n_c :])
    np.testing.assert_array_equal(cool.a_hard[n_box:], sym.a_hard[n_box : n_box + n_c])
    base = np.linspace(20.0, 21.0, n_pred)
    r_h = heat.rhs(u_prev=15.0, t_supply_prev_c=25.0, y=20.0, base=base, t_nb_traj_c=np.zeros((0, n_c + 1)))
    r_c = cool.rhs(u_prev=15.0, t_supply_prev_c=25.0, y=20.0, base=base, t_nb_traj_c=np.zeros((0, n_c + 1)))
    x = np.zeros(n_c)
    tu = heat.trajectories(x, r_h)[0]
    y = heat.outputs(x, r_h)[:n_c]
    assert np.all(tu - y < 0)  # Tu = 0.7·15 + 0.4·ŷ, 18.5 … 18.9 °C: colder than the room …
    assert np.all((tu > 15.0) & (tu < 35.0))  # … within the box
    assert not heat.feasible(x, r_h)
    assert cool.feasible(x, r_c)
    assert np.all(heat.a_hard @ x <= heat.b_hard(r_h) + 1e-9) == heat.feasible(x, r_h)
    with pytest.raises(ValueError, match="hvac_mode"):
        Limits(*args, hvac_mode="auto")
