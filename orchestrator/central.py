"""Centralised MPC on the full coupled model: every zone in one QP (clarabel). The reference for what the
distributed, decoupled scheme gives up.

Model: the exact ZOH discretisation of the coupled plant with the nominal facades (windows unknown),
T(k+1) = Φ T(k) + Γu Tu(k) + Γe (e_known(k) + d), e_known = (g_fac T0 + q_bnd)/C from the outdoor
forecast, and d (n_zones,) an input-disturbance estimate (the unmeasured internal gains) taken from the
last one-step prediction error and held over the horizon: offset-free like GPC's integral action.

Decision: ΔTu of every zone over the control horizon (n_ctrl·n_zones moves); the supply air is held after
it. Cost: λy Σ_j ‖T(k+j) − w(k+j)‖² + λu Σ_i ‖ΔTu(k+i)‖² with the same horizon and weights as the zones'
GPC (first zone's settings). Hard limits: the supply-air box and |ΔTu| when set. The solver is skipped
when the unconstrained optimum meets every limit. The same knowledge and rules as the zones: the eq. 11
switch (Λu = 0 while an outdoor increment is in the forecast, and N2 steps after), the occupancy shift
of eq. 15 (one shift for the whole building, chosen by the same J summed over the zones, delays
included) and the scheduled gains when ``gains_feedforward`` is on.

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
from building.scenario.thermal import network_from_scenario
from building.wire.messages import NO_RUN, Command
from plant_sim.thermal import discretise
from zone_controller.controller import NeighbourPlan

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
        ttt = lam_y * self.theta.T @ self.theta
        eye = np.eye(n_ctrl * n)
        # eq. 11 as in the zones: Λu = 0 ("dist") while an outdoor increment is in the horizon and N2 after
        hessians = {"normal": 2.0 * (ttt + max(lam_u, 1e-9) * eye), "dist": 2.0 * (ttt + 1e-9 * eye)}
        if not cs.disturbance_comp:
            hessians["dist"] = hessians["normal"]
        self._chol = {m: cho_factor(h) for m, h in hessians.items()}
        self._gty = 2.0 * lam_y * self.theta.T
        # unconstrained gains x = K (W − x0) per mode, for the vectorised shift search
        self._gain = {m: cho_solve(c, self._gty) for m, c in self._chol.items()}
        self.dist_threshold = cs.dist_threshold_c
        self.hold_steps = 0
        self.mode = "normal"
        self._t_out_prev: float | None = None
        # occupancy shift (eq. 15) as in the zones, one shift for the whole building
        self.shift_on = cs.shift
        n_cand = cs.shift_candidates if cs.shift else 1
        n_delay = cs.shift_delays if cs.shift else 0
        self._shifts = np.concatenate([np.arange(n_cand), -np.arange(1, n_delay + 1)]).astype(int)
        self._n_delay = n_delay
        self.delta_y, self.delta_y_unocc, self.delta_u = cs.delta_y, cs.delta_y_unocc, cs.delta_u
        self.shift = 0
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
        self._solvers = {
            m: clarabel.DefaultSolver(
                sp.triu(sp.csc_matrix(h)).tocsc(),
                np.zeros(n_ctrl * n),
                sp.csc_matrix(self.a),
                np.ones(self.a.shape[0]),
                [clarabel.NonnegativeConeT(self.a.shape[0])],
                s,
            )
            for m, h in hessians.items()
        }
        self._w = setpoint_c  # (n_total, n)
        # delayed candidates read the setpoint back in time: pad its start with the first row
        self._w_pad = np.vstack([np.repeat(setpoint_c[:1], n_delay, axis=0), setpoint_c])
        self._occ = occupancy if occupancy is not None else np.zeros_like(setpoint_c)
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
        self.replay_k = -1  # the step the zones are replaying (CentralZone.replay) …
        self.replay_tu = np.zeros(n)  # … and the supply air they applied then (NaN: not yet in)

    def _e_known(self, t_out_c: np.ndarray) -> np.ndarray:
        """(len, n) exogenous rates from the outdoor forecast (facades nominal, gains unknown)."""
        net = self.net
        e: np.ndarray = (np.outer(t_out_c, net.g_facade_w_per_k) + net.q_boundary_w) * self.inv_c
        return e

    def _advance(self) -> np.ndarray:
        """What solving and replaying step ``self.k`` share: the known inputs over the horizon
        (n_pred, n), the disturbance estimate from the last step and the eq. 11 mode."""
        n_pred = self.n_pred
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
        # eq. 11: an outdoor-temperature increment in the forecast switches Λu to 0 (and N2 steps after)
        fc = self.t_out_fc[:n_pred]
        prev = fc[0] if self._t_out_prev is None else self._t_out_prev
        dv = np.diff(np.concatenate([[prev], fc]))
        seen = bool(np.any(np.abs(dv) > self.dist_threshold))
        self.mode = "dist" if (seen or self.hold_steps > 0) else "normal"
        self.hold_steps = n_pred if seen else max(0, self.hold_steps - 1)
        self._t_out_prev = float(fc[0])
        return e_fc

    def _close(self, e_fc: np.ndarray, tu: np.ndarray) -> None:
        """Step ``self.k`` is done with the supply air ``tu`` (n,) applied."""
        self.t_supply_c = tu
        self._last = (self.t_room_c.copy(), tu.copy(), e_fc[0] + 0.0)
        self.tu_prev = tu
        self.k_solved = self.k

    def solve(self) -> None:
        """Solve step ``self.k`` with ``self.t_room_c`` and ``self.t_out_fc`` set by the zones."""
        t0 = time.perf_counter()
        n, n_pred = self.n, self.n_pred
        t = self.t_room_c
        e_fc = self._advance()
        assert self.tu_prev is not None
        e_all = (e_fc + self.d_hat).ravel()
        x0 = self.f @ t + self.gu_hold @ self.tu_prev + self.ge @ e_all
        w = self._choose_reference(x0)
        q = self._gty @ (x0 - w)
        x = -cho_solve(self._chol[self.mode], q)
        b = self._rhs()
        self.status = "skipped"
        if np.any(self.a @ x > b + 1e-7):
            solver = self._solvers[self.mode]
            solver.update(q=q, b=b)
            sol = solver.solve()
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
        self.pred = (x0 + self.theta @ x).reshape(n_pred, n)
        self._close(e_fc, tu)
        self.compute_s = time.perf_counter() - t0

    def replay(self, t_supply_c: np.ndarray) -> None:
        """Re-enter step ``self.k`` (``t_room_c``, ``t_out_fc`` set) without solving: every zone's
        supply air applied then (n,) closes it, as :meth:`solve` would have."""
        self._close(self._advance(), np.array(t_supply_c, dtype=float))

    def _choose_reference(self, x0: np.ndarray) -> np.ndarray:
        """The (shifted) reference (n_pred n,) of this step: eq. 15 over the whole building."""
        n_pred, k = self.n_pred, self.k
        w_true = self._w[k + 1 : k + 1 + n_pred].ravel()
        if not self.shift_on:
            self.shift = 0
            return w_true
        rows = k + 1 + self._shifts + self._n_delay  # into the padded setpoint
        w_cand = np.stack([self._w_pad[r : r + n_pred].ravel() for r in rows], axis=1)  # (n_pred n, n_cand)
        x_cand = self._gain[self.mode] @ (w_cand - x0[:, None])
        y_cand = x0[:, None] + self.theta @ x_cand
        gam = self._occ[k + 1 : k + 1 + n_pred].ravel()[:, None]
        err = np.abs(y_cand - w_true[:, None])
        cost = self.delta_y * (err * gam).sum(axis=0) + self.delta_y_unocc * (err * (1 - gam)).sum(axis=0)
        cost += self.delta_u * np.abs(x_cand).sum(axis=0)
        best = int(np.argmin(cost))
        self.shift = int(self._shifts[best])
        return w_cand[:, best]

    def _rhs(self) -> np.ndarray:
        n_c = self.n_ctrl * self.n
        assert self.tu_prev is not None
        tu_prev = np.tile(self.tu_prev, self.n_ctrl)
        parts = [self.tu_max - tu_prev, tu_prev - self.tu_min]
        if self.dtu is not None:
            parts += [np.full(n_c, self.dtu), np.full(n_c, self.dtu)]
        return np.concatenate(parts)


class CentralZone:
    """The per-zone face of :class:`CentralMpc` (a ``zone_controller.controller.ZoneController``):
    ``begin`` / ``plan`` / ``command`` / ``replay`` as the zone controllers."""

    def __init__(self, zone: str, index: int, central: CentralMpc, neighbours: tuple[str, ...]) -> None:
        self.zone = zone
        self.i = index
        self.central = central
        self.neighbours = neighbours
        self.n_pred = central.n_pred

    def begin(
        self, k: int, t_s: float, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray
    ) -> None:
        """The schedules are read at row k (the centralised reference runs in-process, over the
        scenario's span, where ``t_s = k·dt_s``)."""
        c = self.central
        c.k = k
        c.t_room_c[self.i] = t_room_c
        c.t_out_fc = np.asarray(t_out_forecast_c, dtype=float)

    def replay(
        self,
        k: int,
        t_s: float,
        t_room_c: float,
        t_nb_c: np.ndarray,
        t_out_forecast_c: np.ndarray,
        v_applied: float,
        t_supply_c: float | None = None,
    ) -> None:
        """Re-enter a past step (resync): the central MPC closes step k once every zone's is in."""
        self.begin(k, t_s, t_room_c, t_nb_c, t_out_forecast_c)
        c = self.central
        if c.k_solved == k:
            raise ValueError(f"zone {self.zone}: step {k} is already closed")
        if c.replay_k != k:
            c.replay_k, c.replay_tu = k, np.full(c.n, np.nan)
        c.replay_tu[self.i] = t_supply_c if t_supply_c is not None else v_applied  # v is Tu here
        if not np.isnan(c.replay_tu).any():
            c.replay(c.replay_tu)

    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        c = self.central
        if c.k_solved != c.k:
            c.solve()
        return NeighbourPlan(c.k, float(c.t_room_c[self.i]), c.pred[:, self.i].copy())

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> Command:
        c = self.central
        tu = float(c.t_supply_c[self.i])
        active = (1 if tu <= c.tu_min + 1e-7 else 0) | (2 if tu >= c.tu_max - 1e-7 else 0)
        return Command(
            run=NO_RUN,
            zone=self.zone,
            k=c.k,
            t_supply_c=float(tu),
            v=float(tu),
            mode="central",
            shift=0,
            qp_status=c.status,
            v_min=float(c.tu_min),
            v_max=float(c.tu_max),
            active=int(active),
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
