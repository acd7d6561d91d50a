"""Centralised MPC on the full coupled model: every zone in one QP (clarabel). The reference for what the
distributed, decoupled scheme gives up.

Model: the exact ZOH discretisation of the coupled plant with the nominal facades (windows unknown),
T(k+1) = Φ T(k) + Γu Tu(k) + Γe (e_known(k) + d), e_known = (g_fac T0 + q_bnd)/C from the outdoor
forecast, and d (n_zones,) an input-disturbance estimate (the unmeasured internal gains) taken from the
last one-step prediction error and held over the horizon: offset-free like GPC's integral action.

Decision: ΔTu of every zone over the control horizon (n_ctrl·n_zones moves); the supply air is held after
it. Cost: λy Σ_j ‖T(k+j) − w(k+j)‖² + λu Σ_i ‖ΔTu(k+i)‖² with the same horizon and weights as the zones'
GPC (first zone's settings). Hard limits: the supply-air box and |ΔTu| when set. The solver is skipped
when the unconstrained optimum meets every limit.

Shapes: stacked trajectories are time-major, (n_pred·n_zones,) with zone index fastest.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_factor, cho_solve

from building.scenario import ControllerSettings, Scenario
from building.thermal import network_from_scenario
from plant_sim.thermal import discretise
from zone_controller.zone import NeighbourPlan, ZoneCommand

__all__ = ["CentralMpc", "CentralZone", "make_central_zones"]

_OK = {clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved}


class CentralMpc:
    """One MPC for the whole building; ``solve`` once per step with every zone's temperature."""

    def __init__(
        self,
        scn: Scenario,
        setpoint_c: np.ndarray,
        occupancy: np.ndarray | None = None,
        settings: ControllerSettings | None = None,
    ) -> None:
        cs = settings or scn.zones[0].controller
        self.settings = cs
        net = network_from_scenario(scn)
        self.net = net
        n = net.n_zones
        self.n = n
        n_pred, n_ctrl = cs.n_pred, cs.n_ctrl
        self.n_pred, self.n_ctrl = n_pred, n_ctrl
        phi, gam_u, gam_e = discretise(net, scn.dt_s)
        self.phi, self.gam_u, self.gam_e = phi, gam_u, gam_e
        # T(k+j) = Φ^j T(k) + Σ_{i<j} Φ^{j−1−i} (Γu Tu(k+i) + Γe e(k+i)),  j = 1 … n_pred
        powers = [np.eye(n)]
        for _ in range(n_pred):
            powers.append(phi @ powers[-1])
        self.f = np.vstack(powers[1:])  # (n_pred n, n)
        gu = np.zeros((n_pred * n, n_pred * n))
        ge = np.zeros((n_pred * n, n_pred * n))
        for j in range(1, n_pred + 1):
            for i in range(j):
                blk = powers[j - 1 - i]
                gu[(j - 1) * n : j * n, i * n : (i + 1) * n] = blk @ gam_u
                ge[(j - 1) * n : j * n, i * n : (i + 1) * n] = blk @ gam_e
        self.ge = ge
        # Tu(k+i) = Tu(k−1) + Σ_{m ≤ min(i, n_ctrl−1)} ΔTu(k+m)
        lblk = np.zeros((n_pred * n, n_ctrl * n))
        for i in range(n_pred):
            for m in range(min(i, n_ctrl - 1) + 1):
                lblk[i * n : (i + 1) * n, m * n : (m + 1) * n] = np.eye(n)
        self.hold = np.tile(np.eye(n), (n_pred, 1))  # (n_pred n, n): Tu(k−1) held
        self.gu_hold = gu @ self.hold
        self.theta = gu @ lblk  # (n_pred n, n_ctrl n)
        lam_y, lam_u = cs.lambda_y, cs.lambda_u
        hess = 2.0 * (lam_y * self.theta.T @ self.theta + max(lam_u, 1e-9) * np.eye(n_ctrl * n))
        self._chol = cho_factor(hess)
        self._gty = 2.0 * lam_y * self.theta.T
        # hard limits over the control horizon: box on Tu, optional |ΔTu|
        lc = lblk[: n_ctrl * n]
        rows = [lc, -lc]
        self.dtu = cs.dt_supply_max_c
        if self.dtu is not None:
            rows += [np.eye(n_ctrl * n), -np.eye(n_ctrl * n)]
        self.a = np.vstack(rows)
        self.tu_min, self.tu_max = cs.t_supply_min_c, cs.t_supply_max_c
        s = clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False
        self._solver = clarabel.DefaultSolver(
            sp.triu(sp.csc_matrix(hess)).tocsc(),
            np.zeros(n_ctrl * n),
            sp.csc_matrix(self.a),
            np.ones(self.a.shape[0]),
            [clarabel.NonnegativeConeT(self.a.shape[0])],
            s,
        )
        self._w = setpoint_c  # (n_total, n)
        self.inv_c = 1.0 / net.c_j_per_k
        # scheduled occupant gains known to the controller when the zones' settings say so (as GPC)
        self._q_sched: np.ndarray | None = None
        if occupancy is not None and cs.gains_feedforward:
            gain_w = np.array([z.occupant_gain_w for z in scn.zones])
            self._q_sched = occupancy * gain_w  # (n_total, n)
        self.t_room_c = np.zeros(n)
        self.t_out_fc = np.zeros(n_pred)
        self.k_solved = -1
        self.k = -1
        self.tu_prev: np.ndarray | None = None
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # T(k−1), Tu(k−1), e(k−1)
        self.d_hat = np.zeros(n)
        self.t_supply_c = np.zeros(n)
        self.pred = np.zeros((n_pred, n))
        self.status = "skipped"
        self.qp_calls = 0
        self.compute_s = 0.0

    def _e_known(self, t_out_c: np.ndarray) -> np.ndarray:
        """(len, n) exogenous rates from the outdoor forecast (facades nominal, gains unknown)."""
        net = self.net
        return (np.outer(t_out_c, net.g_facade_w_per_k) + net.q_boundary_w) * self.inv_c

    def solve(self) -> None:
        """Solve step ``self.k`` with ``self.t_room_c`` and ``self.t_out_fc`` set by the zones."""
        t0 = time.perf_counter()
        n, n_pred = self.n, self.n_pred
        t = self.t_room_c
        e_fc = self._e_known(self.t_out_fc[:n_pred])  # (n_pred, n)
        if self._q_sched is not None:
            e_fc = e_fc + self._q_sched[self.k : self.k + n_pred] * self.inv_c
        if self.tu_prev is None:
            # bumpless start: the supply air that holds the current temperatures with no gains
            rhs = t - self.phi @ t - self.gam_e @ e_fc[0]
            self.tu_prev = np.linalg.solve(self.gam_u, rhs)
        elif self._last is not None:
            t1, tu1, e1 = self._last
            resid = t - (self.phi @ t1 + self.gam_u @ tu1 + self.gam_e @ e1)
            self.d_hat = np.linalg.solve(self.gam_e, resid)
        e_all = (e_fc + self.d_hat).ravel()
        w = self._w[self.k + 1 : self.k + 1 + n_pred].ravel()
        x0 = self.f @ t + self.gu_hold @ self.tu_prev + self.ge @ e_all
        q = self._gty @ (x0 - w)
        x = -cho_solve(self._chol, q)
        b = self._rhs()
        self.status = "skipped"
        if np.any(self.a @ x > b + 1e-7):
            self._solver.update(q=q, b=b)
            sol = self._solver.solve()
            self.qp_calls += 1
            xs = np.asarray(sol.x)
            if sol.status in _OK and np.all(np.isfinite(xs)):
                x = xs
                self.status = str(sol.status).rsplit(".", 1)[-1]
            else:
                self.status = "fallback-" + str(sol.status).rsplit(".", 1)[-1]
        tu = self.tu_prev + x[:n]
        if self.dtu is not None:
            tu = np.clip(tu, self.tu_prev - self.dtu, self.tu_prev + self.dtu)
        tu = np.clip(tu, self.tu_min, self.tu_max)  # the box wins over the rate limit
        self.t_supply_c = tu
        self.pred = (x0 + self.theta @ x).reshape(n_pred, n)
        self._last = (t.copy(), tu.copy(), e_fc[0] + 0.0)
        self.tu_prev = tu
        self.k_solved = self.k
        self.compute_s = time.perf_counter() - t0

    def _rhs(self) -> np.ndarray:
        n_c = self.n_ctrl * self.n
        tu_prev = np.tile(self.tu_prev, self.n_ctrl)
        parts = [self.tu_max - tu_prev, tu_prev - self.tu_min]
        if self.dtu is not None:
            parts += [np.full(n_c, self.dtu), np.full(n_c, self.dtu)]
        return np.concatenate(parts)


class CentralZone:
    """The per-zone face of :class:`CentralMpc` in the simulation loop (begin / plan / command)."""

    def __init__(self, zone: str, index: int, central: CentralMpc, neighbours: tuple[str, ...]) -> None:
        self.zone = zone
        self.i = index
        self.central = central
        self.neighbours = neighbours
        self.n_pred = central.n_pred

    def begin(self, k: int, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray) -> None:
        c = self.central
        c.k = k
        c.t_room_c[self.i] = t_room_c
        c.t_out_fc = np.asarray(t_out_forecast_c, dtype=float)

    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        c = self.central
        if c.k_solved != c.k:
            c.solve()
        return NeighbourPlan(c.k, float(c.t_room_c[self.i]), c.pred[:, self.i].copy())

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> ZoneCommand:
        c = self.central
        tu = float(c.t_supply_c[self.i])
        active = (1 if tu <= c.tu_min + 1e-7 else 0) | (2 if tu >= c.tu_max - 1e-7 else 0)
        return ZoneCommand(
            zone=self.zone,
            k=c.k,
            t_supply_c=tu,
            v=tu,
            mode="central",
            shift=0,
            qp_status=c.status,
            v_min=c.tu_min,
            v_max=c.tu_max,
            active=active,
            stale=0,
            compute_s=c.compute_s / c.n,  # the one solve, shared by the zones
        )


def make_central_zones(
    scn: Scenario, setpoint_c: np.ndarray, occupancy: np.ndarray | None = None
) -> list[CentralZone]:
    """Per-zone proxies sharing one CentralMpc (schedules: (n_total, n_zones))."""
    central = CentralMpc(scn, setpoint_c, occupancy)
    net = central.net
    out = []
    for i, z in enumerate(scn.zone_names):
        nb = tuple(scn.zone_names[j] for j in range(net.n_zones) if net.g_wall_w_per_k[i, j] > 0)
        out.append(CentralZone(z, i, central, nb))
    return out
