"""Centralised MPC on the full coupled model: every zone in one QP (clarabel). The upper bound of what the
distributed, decoupled scheme can reach with the same objective and the same information.

**Model.** The exact ZOH discretisation of the coupled plant with the nominal facades (windows unknown),
T(k+1) = Φ T(k) + Γu Tu(k) + Γe (e_known(k) + d), e_known = (g_fac T0 + q_bnd)/C from the outdoor
forecast, and d (n_zones,) an input-disturbance estimate (the unmeasured gains) taken from the last
one-step prediction error and held over the horizon: offset-free like GPC's integral action.

**Decision: the zones' own moves.** Each zone's supply air is parametrised as its decoupled GPC
parametrises it (eq. 4, ``zone_controller.decoupling``; Tu = v + feed-forward without decoupling):

    Tu_i(k+j) = e_v,i v_i(k+j) + e_y,i T_i(k+j) + Σ_n e_in T_n(k+j)
                + Σ_n f_in (T_n(k+j+1) − T_n(k+j)) + ff_i(k+j)

with every temperature the *coupled model's* prediction (not a neighbour's published plan), and the
decision is Δv of every zone over the control horizon (v held after it), n_ctrl·n_zones moves. The map
v → Tu is invertible step by step (e_v > 0), so with n_ctrl = n_pred every supply-air trajectory is
reachable: nothing is lost against a QP in ΔTu. Substituted, the model stays linear,
(I − Γu F) T(k+1) = (Φ + Γu (E_y + E_nb − F)) T(k) + Γu E_v v(k) + Γe (e_known + d).

**Objective: the sum of the zones' J.** Σ_i λy,i Σ_j (T_i(k+j) − w_i(k+j))² + λu,i Σ_m Δv_i(k+m)², each
zone with its own weights, its own eq. 11 mode (Λu,i = 0 — a 1e-9 ridge, as the zones' QP — while an
outdoor increment is in the forecast and N2 steps after, in the zones with a facade, as GPC detects
it), its own eq. 15 shift of its reference (per zone: coordinate descent over the zones, each zone's
candidates scored by the *sum* of the zones' eq. 15 J on the unconstrained optimum, two passes), and
the scheduled occupant gains treated as GPC treats them: cancelled by the feed-forward ff_i =
−γ_i(k+j)·gain_i/(ρ c_p Q_i) outside the optimisation (it cancels the scheduled heat exactly at the
sample instants: Γu ff = −Γe q/C), when the zone's ``gains_feedforward`` is on; otherwise left to d.
The soft rows' slack σ_i (one per zone) costs ρ₁σ + ρ₂σ², ρ = 10⁵, as in the zones.

**Limits (eq. 16–17), per zone, as the zones'.** Hard over the control horizon: Tu box, |ΔTu| ≤
ΔTu_max, lo ≤ Tu − T ≤ hi (``dt_supply_room_max_c``, ``hvac_mode``); soft over the prediction
horizon: |ΔT| ≤ Δy_max (``dt_room_max_c``) and T_min ≤ T ≤ T_max (``t_room_min_c``,
``t_room_max_c``). The solver is skipped when the unconstrained optimum meets every row.

So the decoupled zones' combined plan (their Δv moves) is one point of this QP's feasible set whenever
it meets the limits in the coupled prediction; the QP's optimum is at most its cost
(:meth:`CentralMpc.cost_of`; tests/unit/test_central.py checks it at every step of every built-in).

**Identified models.** With a scenario's ``[models]`` the prediction is the joint ARX predictor of
``orchestrator.central_arx`` (the zones' models coupled through their outputs, any order, delays, the
outdoor D terms), the parametrisation the zones' generalised decoupling (``ArxDecoupler``: Tu = e_v v +
e_y y + δ + ff) and the disturbance estimate the last one-step residual of each zone's equation; Θ
and the Tu map come from impulses of the recursion, the free response from the recursion itself
(``_advance_arx``). Objective, modes, shifts and limits are unchanged.

Shapes: stacked trajectories are time-major, (n_pred·n_zones,) with zone index fastest.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import clarabel
import numpy as np
import scipy.sparse as sp
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from building.scenario import ControllerSettings, Scenario
from building.scenario.thermal import ThermalNetwork, local_model, network_from_scenario
from building.wire.messages import NO_RUN, Command
from orchestrator.central_arx import ArxHistory, JointArx, physical_arx
from plant_sim.thermal import discretise
from zone_controller.controller import NeighbourPlan
from zone_controller.decoupling import make_decoupler
from zone_controller.limits import clamp_supply

__all__ = ["CentralMpc", "CentralZone", "Problem", "make_central_zones"]

_OK = {clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved}
_RIDGE = 1e-9  # Λu in the eq. 11 mode, as the zones' QP
_RHO = (1e5, 1e5)  # slack penalty ρ₁σ + ρ₂σ², as the zones' QP
_TOL = 1e-7  # [K] a row within this of its bound is met


@dataclass
class Problem:
    """One step's QP: J(x, σ) = xᵀHx + 2gᵀx + c0 + Σ ρ₁σ + ρ₂σ², A_hard x ≤ b_hard,
    A_soft x − S σ ≤ b_soft (S maps each soft row to its zone's slack)."""

    mode: tuple[bool, ...]  # per zone: eq. 11 (Λu = 0)
    shifts: np.ndarray  # (n,) the eq. 15 shift of each zone's reference
    w: np.ndarray  # (n_pred n,) the (shifted) reference
    g: np.ndarray  # (n_x,)
    c0: float
    b_hard: np.ndarray
    b_soft: np.ndarray


class CentralMpc:
    """One MPC for the whole building; ``solve`` once per step with every zone's temperature.

    Parameters
    ----------
    scn : Scenario
    setpoint_c, occupancy : (n_total, n) ndarray
        The compiled schedules (rows k …); ``occupancy`` None: unoccupied.
    settings : ControllerSettings or None
        The settings of every zone; None: each zone's own (the horizons must agree).
    """

    def __init__(
        self,
        scn: Scenario,
        setpoint_c: np.ndarray,
        occupancy: np.ndarray | None = None,
        settings: ControllerSettings | None = None,
    ) -> None:
        css = [settings or z.controller for z in scn.zones]
        self.css = css
        self.settings = css[0]
        if len({(c.n_pred, c.n_ctrl) for c in css}) != 1:
            raise ValueError("the centralised MPC needs one n_pred and one n_ctrl for every zone")
        net = network_from_scenario(scn)
        self.net = net
        n = net.n_zones
        self.n = n
        n_pred, n_ctrl = css[0].n_pred, css[0].n_ctrl
        self.n_pred, self.n_ctrl = n_pred, n_ctrl
        dt = scn.dt_s
        phi, gam_u, gam_e = discretise(net, dt)
        self.phi, self.gam_u, self.gam_e = phi, gam_u, gam_e
        self.inv_c = 1.0 / net.c_j_per_k
        # the zones' parametrisation of Tu (eq. 4): Tu = E_v v + P_t T(k+j) + F T(k+j+1) + ff
        ev, p_t, fm = np.ones(n), np.zeros((n, n)), np.zeros((n, n))
        names = list(net.zones)
        for i, cs in enumerate(css):
            if not cs.decoupling:
                continue
            local = local_model(net, names[i])
            d = make_decoupler(local, dt, cs.tc_s, cs.kc)
            ev[i] = d.e_v
            p_t[i, i] = d.e_y
            for nb, e, f in zip(local.neighbours, d.e_nb, d.f_nb, strict=True):
                j = names.index(nb)
                p_t[i, j] += e - f
                fm[i, j] = f
        self.ev, self.p_t, self.fm = ev, p_t, fm
        m_inv = np.linalg.inv(np.eye(n) - gam_u @ fm)
        a_bar = m_inv @ (phi + gam_u @ p_t)
        b_bar = m_inv @ gam_u @ np.diag(ev)
        e_bar = m_inv @ gam_e
        self.a_bar, self.b_bar, self.e_bar = a_bar, b_bar, e_bar
        # T(k+j) = Ā^j T(k) + Σ_{i<j} Ā^{j−1−i} (B̄ v(k+i) + Ē ẽ(k+i)),  j = 1 … n_pred
        powers = [np.eye(n)]
        for _ in range(n_pred):
            powers.append(a_bar @ powers[-1])
        self.f0 = np.vstack(powers[1:])  # (n_pred n, n)
        gb = np.zeros((n_pred * n, n_pred * n))
        ge = np.zeros((n_pred * n, n_pred * n))
        for j in range(1, n_pred + 1):
            for i in range(j):
                blk = powers[j - 1 - i]
                gb[(j - 1) * n : j * n, i * n : (i + 1) * n] = blk @ b_bar
                ge[(j - 1) * n : j * n, i * n : (i + 1) * n] = blk @ e_bar
        self.gb, self.ge = gb, ge
        # v(k+i) = v(k−1) + Σ_{m ≤ min(i, n_ctrl−1)} Δv(k+m)
        lblk = np.zeros((n_pred * n, n_ctrl * n))
        for i in range(n_pred):
            for m_ in range(min(i, n_ctrl - 1) + 1):
                lblk[i * n : (i + 1) * n, m_ * n : (m_ + 1) * n] = np.eye(n)
        self.lblk = lblk
        self.hold = np.tile(np.eye(n), (n_pred, 1))  # (n_pred n, n)
        self.gb_hold = gb @ self.hold
        self.theta = gb @ lblk  # (n_pred n, n_ctrl n): T stack = x0 + Θ x
        nx = n_ctrl * n
        self.nx = nx
        # T(k … k+n_pred) with T(k) (its moves' part is zero) and Tu over the control horizon
        theta_ext = np.vstack([np.zeros((n, nx)), self.theta])
        i_c = np.eye(n_ctrl)
        self.tu_x = (
            np.kron(i_c, np.diag(ev)) @ lblk[:nx]
            + np.kron(i_c, p_t) @ theta_ext[:nx]
            + np.kron(i_c, fm) @ theta_ext[n : nx + n]
        )  # (nx, nx): Tu = tu_x x + tu_c
        self.arx: JointArx | None = None
        if scn.models:  # the identified models: the joint ARX predictor replaces the physics
            self.arx, theta_ext = self._arx_setup(scn, css, net)
            self.theta = theta_ext[n:]
        self.theta_ext = theta_ext
        self._kron_pt = np.kron(i_c, p_t)
        self._kron_fm = np.kron(i_c, fm)
        # weights
        self.lam_y = np.tile([c.lambda_y for c in css], n_pred)
        self._lam_u = np.array([c.lambda_u for c in css])
        self._tty = self.theta.T * self.lam_y  # Θᵀ Λy  (nx, n_pred n)
        self._ttt = self._tty @ self.theta
        self._cache: dict[tuple[bool, ...], tuple[tuple[np.ndarray, bool], np.ndarray, np.ndarray]] = {}
        self._linv: dict[tuple[bool, ...], np.ndarray] = {}
        # eq. 11 per zone, as GPC detects it: zones with a facade (a measured disturbance) only
        self.has_v = net.g_facade_w_per_k > 0 if self.arx is None else self.arx.has_t_out
        self.dist_comp = np.array([c.disturbance_comp for c in css])
        self.dist_threshold = np.array([c.dist_threshold_c for c in css])
        self.hold_steps = np.zeros(n, dtype=int)
        self.dist = np.zeros(n, dtype=bool)
        self._t_out_prev: float | None = None
        # eq. 15 per zone
        self._cands = [
            np.concatenate([np.arange(c.shift_candidates), -np.arange(1, c.shift_delays + 1)]).astype(int)
            if c.shift
            else np.zeros(1, dtype=int)
            for c in css
        ]
        self._n_delay = max(int(-c.min()) for c in self._cands)
        self.delta_y = np.array([c.delta_y for c in css])
        self.delta_y_unocc = np.array([c.delta_y_unocc for c in css])
        self.delta_u = np.array([c.delta_u for c in css])
        self.shifts = np.zeros(n, dtype=int)
        self._build_rows()
        self._w = setpoint_c  # (n_total, n)
        self._w_pad = np.vstack([np.repeat(setpoint_c[:1], self._n_delay, axis=0), setpoint_c])
        self._occ = occupancy if occupancy is not None else np.zeros_like(setpoint_c)
        # scheduled occupant gains, cancelled as GPC cancels them (feed-forward outside the QP)
        gain_w = np.array([z.occupant_gain_w for z in scn.zones])
        known = np.array([c.gains_feedforward for c in css]) & (gain_w > 0) & (occupancy is not None)
        self._ff_gain = np.where(known, -gain_w / net.g_flow_w_per_k, 0.0)  # Tu_ff = γ · this
        if self.arx is not None:  # as the zone's GPC: −q D_g(1)/B(1), if the model has a D for gains
            for i, m in enumerate(self._models):
                d_g = m.d_of("gains_w")
                self._ff_gain[i] = (
                    -gain_w[i] * float(d_g.sum() / np.sum(m.b)) if known[i] and d_g.any() else 0.0
                )
        self.t_room_c = np.zeros(n)
        self.t_out_fc = np.zeros(n_pred)
        self.k_solved = -1
        self.k = -1
        self.tu_prev: np.ndarray | None = None
        self.v_prev = np.zeros(n)
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # T, Tu − ff, e_known of k−1
        self.d_hat = np.zeros(n)
        self.t_supply_c = np.zeros(n)
        self.v = np.zeros(n)
        self.pred = np.zeros((n_pred, n))
        self.status = "skipped"
        self.qp_calls = 0
        self.compute_s = 0.0
        self.cost = 0.0  # J of the applied plan (the optimum), of the last step solved
        self.problem: Problem | None = None
        self._x0 = np.zeros(n_pred * n)
        self._tu_c = np.zeros(nx)
        self._e0 = np.zeros(n)
        self._e_tilde0 = np.zeros(n)
        self._ff0 = np.zeros(n)
        self.replay_k = -1  # the step the zones are replaying (CentralZone.replay) …
        self.replay_tu = np.zeros(n)  # … and the supply air they applied then (NaN: not yet in)
        self._hist: ArxHistory | None = None  # the identified models' past (self.arx)
        self._arx_closed = False  # a step closed since the last measurement came in
        self._t0_k = 0.0

    def _arx_setup(
        self, scn: Scenario, css: Sequence[ControllerSettings], net: ThermalNetwork
    ) -> tuple[JointArx, np.ndarray]:
        """The joint predictor of the scenario's models (a zone without one: its physics as a first-order
        ARX, ``central_arx.physical_arx``), with the moves' maps T(k … k+n_pred) = [0; Θ] x and
        Tu = tu_x x from impulses of the recursion: (predictor, [0; Θ])."""
        names = list(net.zones)
        models = [scn.model_of(z) or physical_arx(local_model(net, z), scn.dt_s) for z in names]
        self._models = models
        arx = JointArx(
            models,
            names,
            [c.decoupling for c in css],
            self.n_ctrl,
            [c.tc_s for c in css],
            [c.kc for c in css],
        )
        n, n_pred, nx = self.n, self.n_pred, self.n_ctrl * self.n
        h = arx.h
        zero = ArxHistory(np.zeros((n, h)), np.zeros((n, h)), np.zeros((n, h)), np.zeros(h))
        t0 = np.zeros(n_pred)
        r = np.zeros(n)
        y_base, u_base, _ = arx.rollout(zero, np.zeros((n_pred, n)), t0, r)
        theta = np.zeros((n_pred * n, nx))
        tu_x = np.zeros((nx, nx))
        for m_ in range(nx):
            y, u, _ = arx.rollout(zero, self.lblk[:, m_].reshape(n_pred, n), t0, r)
            theta[:, m_] = (y - y_base).ravel()
            tu_x[:, m_] = (u - u_base)[: self.n_ctrl].ravel()
        self.tu_x = tu_x
        self.ev = arx.ev.copy()
        return arx, np.vstack([np.zeros((n, nx)), theta])

    @property
    def mode(self) -> str:
        """ "dist" when any zone is in the eq. 11 mode, else "normal"."""
        return "dist" if bool(self.dist.any()) else "normal"

    # -- constraint rows (fixed) ----------------------------------------------------------------
    def _build_rows(self) -> None:
        n, n_c, n_p, nx = self.n, self.n_ctrl, self.n_pred, self.nx
        css = self.css
        zone_c = np.tile(np.arange(n), n_c)  # zone of each control-horizon row
        zone_p = np.tile(np.arange(n), n_p)
        # ΔTu(k+j) = Tu(k+j) − Tu(k+j−1), Tu(k−1) the applied one
        d_c = np.eye(nx) - np.eye(nx, k=-n)
        d_p = np.eye(n_p * n) - np.eye(n_p * n, k=-n)
        self.d_c, self.d_p = d_c, d_p
        tu_diff_x = self.tu_x - self.theta_ext[:nx]  # Tu(k+j) − T(k+j)
        hard, soft = [], []
        self._hard_parts: list[tuple[str, np.ndarray]] = []
        self._soft_parts: list[tuple[str, np.ndarray]] = []
        rows = np.arange(nx)
        hard += [self.tu_x, -self.tu_x]
        self._hard_parts += [("tu_max", rows), ("tu_min", rows)]
        m = np.array([css[z].dt_supply_max_c is not None for z in zone_c])
        if m.any():
            dm = (d_c @ self.tu_x)[m]
            hard += [dm, -dm]
            self._hard_parts += [("dtu+", rows[m]), ("dtu-", rows[m])]
        bounds = [css[z].supply_room_bounds() for z in zone_c]  # (lo, hi) of Tu − T per row
        m = np.array([hi is not None for _, hi in bounds])
        if m.any():
            hard.append(tu_diff_x[m])
            self._hard_parts.append(("tur+", rows[m]))
        m = np.array([lo is not None for lo, _ in bounds])
        if m.any():
            hard.append(-tu_diff_x[m])
            self._hard_parts.append(("tur-", rows[m]))
        rows_p = np.arange(n_p * n)
        m = np.array([css[z].dt_room_max_c is not None for z in zone_p])
        if m.any():
            dy = (d_p @ self.theta)[m]
            soft += [dy, -dy]
            self._soft_parts += [("dy+", rows_p[m]), ("dy-", rows_p[m])]
        m = np.array([css[z].t_room_max_c is not None for z in zone_p])
        if m.any():
            soft.append(self.theta[m])
            self._soft_parts.append(("ymax", rows_p[m]))
        m = np.array([css[z].t_room_min_c is not None for z in zone_p])
        if m.any():
            soft.append(-self.theta[m])
            self._soft_parts.append(("ymin", rows_p[m]))
        self.a_hard = np.vstack(hard)
        self.a_soft = np.vstack(soft) if soft else np.zeros((0, nx))
        soft_zone = np.concatenate([zone_p[r] for _, r in self._soft_parts]) if soft else np.zeros(0, int)
        self.slack_zones = np.unique(soft_zone)  # zones with a slack, in order
        self.n_s = self.slack_zones.size
        s_map = np.zeros((soft_zone.size, self.n_s))
        for r, z in enumerate(soft_zone):
            s_map[r, int(np.searchsorted(self.slack_zones, z))] = 1.0
        self.s_map = s_map  # soft row → its zone's slack

    def _b(self, p: Problem | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Right-hand sides of the step: (b_hard, b_soft) from the constant parts of Tu and T."""
        css, n = self.css, self.n
        tu_c, x0 = self._tu_c, self._x0
        assert self.tu_prev is not None
        t_ext = np.concatenate([self.t_room_c, x0])
        b_h = []
        for kind, r in self._hard_parts:
            z = r % n
            if kind == "tu_max":
                b_h.append(np.array([css[i].t_supply_max_c for i in z]) - tu_c[r])
            elif kind == "tu_min":
                b_h.append(tu_c[r] - np.array([css[i].t_supply_min_c for i in z]))
            elif kind in ("dtu+", "dtu-"):
                d = self.d_c @ tu_c
                d[:n] -= self.tu_prev
                lim = np.array([css[i].dt_supply_max_c for i in z], dtype=float)
                b_h.append(lim - d[r] if kind == "dtu+" else lim + d[r])
            else:  # lo <= Tu − T <= hi
                d = tu_c - t_ext[: self.nx]
                side = 1 if kind == "tur+" else 0
                lim = np.array([css[i].supply_room_bounds()[side] for i in z], dtype=float)
                b_h.append(lim - d[r] if kind == "tur+" else d[r] - lim)
        b_s = []
        for kind, r in self._soft_parts:
            z = r % n
            if kind in ("dy+", "dy-"):
                d = self.d_p @ x0
                d[:n] -= self.t_room_c
                lim = np.array([css[i].dt_room_max_c for i in z], dtype=float)
                b_s.append(lim - d[r] if kind == "dy+" else lim + d[r])
            elif kind == "ymax":
                b_s.append(np.array([css[i].t_room_max_c for i in z], dtype=float) - x0[r])
            else:
                b_s.append(x0[r] - np.array([css[i].t_room_min_c for i in z], dtype=float))
        return np.concatenate(b_h), (np.concatenate(b_s) if b_s else np.zeros(0))

    # -- per-mode data ------------------------------------------------------------------------
    def _l_inv_t(self, mode: tuple[bool, ...]) -> np.ndarray:
        """L⁻ᵀ (nx, nx) of H = L Lᵀ of the mode (x = L⁻ᵀ y)."""
        got = self._linv.get(mode)
        if got is None:
            _, h, _ = self._mode_data(mode)
            low = np.linalg.cholesky(h)
            got = solve_triangular(low, np.eye(self.nx), lower=True).T
            self._linv[mode] = got
        return got

    def _mode_data(self, mode: tuple[bool, ...]) -> tuple[tuple[np.ndarray, bool], np.ndarray, np.ndarray]:
        """(Cholesky of H, H, K = H⁻¹ΘᵀΛy) of the mode (per zone: eq. 11 on)."""
        got = self._cache.get(mode)
        if got is None:
            lam_u = np.where(np.array(mode), _RIDGE, np.maximum(self._lam_u, _RIDGE))
            h = self._ttt + np.diag(np.tile(lam_u, self.n_ctrl))
            ch = cho_factor(h)
            got = (ch, h, cho_solve(ch, self._tty))
            self._cache[mode] = got
        return got

    # -- the step -----------------------------------------------------------------------------
    def _e_known(self, t_out_c: np.ndarray) -> np.ndarray:
        """(len, n) exogenous rates from the outdoor forecast (facades nominal, gains unknown)."""
        net = self.net
        e: np.ndarray = (np.outer(t_out_c, net.g_facade_w_per_k) + net.q_boundary_w) * self.inv_c
        return e

    def _ff(self, k: int, n_rows: int) -> np.ndarray:
        """Scheduled-gains feed-forward Tu_ff(k … k+n_rows−1) (n_rows, n)."""
        ff: np.ndarray = self._occ[k : k + n_rows] * self._ff_gain
        return ff

    def _advance(self) -> None:
        """What solving and replaying step ``self.k`` share: the disturbance estimate from the last step,
        the eq. 11 modes, the known inputs and the constant parts of the prediction."""
        if self.arx is not None:
            self._advance_arx()
            return
        n_pred, n, k = self.n_pred, self.n, self.k
        t = self.t_room_c
        e_fc = self._e_known(self.t_out_fc[:n_pred])  # (n_pred, n)
        if self.tu_prev is None:
            # bumpless start: the v that holds the current temperatures with no gains, and its Tu
            rhs = t - self.a_bar @ t - self.e_bar @ e_fc[0]
            self.v_prev = np.linalg.solve(self.b_bar, rhs)
            self.tu_prev = self.ev * self.v_prev + (self.p_t + self.fm) @ t
        elif self._last is not None:
            t1, tu1, e1 = self._last
            resid = t - (self.phi @ t1 + self.gam_u @ tu1 + self.gam_e @ e1)
            self.d_hat = np.linalg.solve(self.gam_e, resid)
        self._eq11()
        e_tilde = e_fc + self.d_hat
        self._e0 = e_fc[0]
        self._e_tilde0 = e_tilde[0]
        self._x0 = self.f0 @ t + self.gb_hold @ self.v_prev + self.ge @ e_tilde.ravel()
        t_ext = np.concatenate([t, self._x0])
        nx = self.nx
        v_c = np.tile(self.v_prev, self.n_ctrl)
        ff = self._ff(k, self.n_ctrl).ravel()
        self._ff0 = ff[:n]
        self._tu_c = (
            np.tile(self.ev, self.n_ctrl) * v_c
            + self._kron_pt @ t_ext[:nx]
            + self._kron_fm @ t_ext[n : nx + n]
            + ff
        )

    def _advance_arx(self) -> None:
        """``_advance`` on the identified models: the residual of the last step's one-step prediction
        (held over the horizon, d_hat), the free response of the joint recursion with v held."""
        arx = self.arx
        assert arx is not None
        n, k = self.n, self.k
        t = self.t_room_c.copy()
        fc = self.t_out_fc[: self.n_pred]
        if self._hist is None:  # bumpless start: the steady past at the current temperatures
            self._hist, self.v_prev = arx.initial(t, float(fc[0]))
            self.tu_prev = self._hist.u[:, -1].copy()
            self.d_hat = np.zeros(n)
        elif self._arx_closed:
            self.d_hat = arx.residual(self._hist, t)
            self._hist.add_y(t)
            self._arx_closed = False
        self._eq11()
        self._t0_k = float(fc[0])
        y, u, _ = arx.rollout(self._hist, np.tile(self.v_prev, (self.n_pred, 1)), fc, self.d_hat)
        self._x0 = y.ravel()
        ff = self._ff(k, self.n_ctrl)
        self._ff0 = ff[0].copy()
        self._tu_c = (u[: self.n_ctrl] + ff).ravel()

    def _eq11(self) -> None:
        """Eq. 11 per zone: an outdoor increment in the forecast, and N2 steps after the last one seen."""
        n_pred = self.n_pred
        fc = self.t_out_fc[:n_pred]
        prev = fc[0] if self._t_out_prev is None else self._t_out_prev
        dv = np.diff(np.concatenate([[prev], fc]))
        hi, lo = float(dv.max()), float(dv.min())
        seen = self.has_v & ((hi > self.dist_threshold) | (lo < -self.dist_threshold))
        self.dist = self.dist_comp & (seen | (self.hold_steps > 0))
        self.hold_steps = np.where(seen, n_pred, np.maximum(0, self.hold_steps - 1))
        self._t_out_prev = float(fc[0])

    def problem_of(self, shifts: Sequence[int] | np.ndarray | None = None) -> Problem:
        """The QP of step ``self.k`` (after ``_advance``): the reference of ``shifts`` (per zone), or of
        the eq. 15 choice when None."""
        mode = tuple(bool(b) for b in self.dist)
        if shifts is None:
            w, s = self._choose_reference(mode)
        else:
            s = np.asarray(shifts, dtype=int)
            w = self._reference(s)
        err0 = self._x0 - w
        g = self._tty @ err0
        c0 = float(err0 @ (self.lam_y * err0))
        b_h, b_s = self._b()
        return Problem(mode=mode, shifts=s, w=w, g=g, c0=c0, b_hard=b_h, b_soft=b_s)

    def _reference(self, shifts: np.ndarray) -> np.ndarray:
        k, n_pred, n = self.k, self.n_pred, self.n
        rows = k + 1 + self._n_delay + shifts[None, :] + np.arange(n_pred)[:, None]  # (n_pred, n)
        w: np.ndarray = self._w_pad[rows, np.arange(n)[None, :]].ravel()
        return w

    def _choose_reference(self, mode: tuple[bool, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 15 per zone: coordinate descent over the zones (two passes), each zone's candidates
        scored by the sum of every zone's eq. 15 J on the unconstrained optimum; ties: the smaller shift."""
        n, n_pred, k = self.n, self.n_pred, self.k
        s = np.zeros(n, dtype=int)
        w = self._reference(s)
        if all(c.size == 1 for c in self._cands):
            return w, s
        _, _, kg = self._mode_data(mode)
        x0 = self._x0
        x = kg @ (w - x0)
        w_true = w.reshape(n_pred, n)
        gam = self._occ[k + 1 : k + 1 + n_pred]  # (n_pred, n)
        wy = self.delta_y * gam + self.delta_y_unocc * (1.0 - gam)  # (n_pred, n)
        base = k + 1 + self._n_delay + np.arange(n_pred)
        for _ in range(2):
            for i in range(n):
                cands = self._cands[i]
                if cands.size == 1:
                    continue
                w_i = self._w_pad[base[:, None] + cands[None, :], i]  # (n_pred, n_cand)
                dw = w_i - w.reshape(n_pred, n)[:, i][:, None]
                xs = x[:, None] + kg[:, i::n] @ dw  # (nx, n_cand)
                ys = x0[:, None] + self.theta @ xs  # (n_pred n, n_cand)
                err = np.abs(ys.reshape(n_pred, n, -1) - w_true[:, :, None])
                cost = (err * wy[:, :, None]).sum(axis=(0, 1))
                cost += (np.abs(xs.reshape(self.n_ctrl, n, -1)) * self.delta_u[None, :, None]).sum(
                    axis=(0, 1)
                )
                best = float(cost.min())
                b = int(np.argmax(cost <= best + 1e-12 * (1.0 + abs(best))))
                s[i] = int(cands[b])
                x = xs[:, b].copy()
                w = w.reshape(n_pred, n).copy()
                w[:, i] = w_i[:, b]
                w = w.ravel()
        return w, s

    def cost_of(self, p: Problem, x: np.ndarray) -> tuple[float, bool]:
        """J of the moves x (nx,) in the problem p, with the least slack that meets its soft rows, and
        whether x meets its hard rows (within 1e-7 K)."""
        _, h, _ = self._mode_data(p.mode)
        j = float(x @ h @ x + 2.0 * p.g @ x + p.c0)
        if self.n_s:
            viol = self.a_soft @ x - p.b_soft
            sig = np.zeros(self.n_s)
            for r, v in enumerate(viol):
                z = int(np.argmax(self.s_map[r]))
                sig[z] = max(sig[z], v)
            j += float(np.sum(_RHO[0] * sig + _RHO[1] * sig**2))
        feasible = bool(np.all(self.a_hard @ x <= p.b_hard + _TOL))
        return j, feasible

    def optimum(self, p: Problem) -> tuple[np.ndarray, float, str]:
        """Solve p: (x, J, status). The solver is skipped when the unconstrained optimum meets every row;
        else the QP is solved on a working set of rows (those violated so far) until its solution meets
        every row — then it is the optimum of the whole QP (constraint generation: the condensed rows are
        dense, and only a few of them ever bind)."""
        ch, h, _ = self._mode_data(p.mode)
        x = -cho_solve(ch, p.g)
        m_h = self.a_hard.shape[0]
        a_all = np.vstack([self.a_hard, self.a_soft])
        b_all = np.concatenate([p.b_hard, p.b_soft])
        viol = a_all @ x - b_all > _TOL
        if not viol.any():
            return x, self.cost_of(p, x)[0], "skipped"
        work = viol.copy()
        status = "?"
        for _ in range(30):
            xs, status, ok = self._solve_rows(p, h, np.flatnonzero(work), m_h)
            self.qp_calls += 1
            if not ok:
                return x, self.cost_of(p, x)[0], "fallback-" + status
            new = (a_all @ xs[: self.nx] - b_all > _TOL) & ~work
            if self.n_s:  # soft rows: violated beyond their zone's slack
                sig = self.s_map @ xs[self.nx :]
                new[m_h:] = (self.a_soft @ xs[: self.nx] - sig - p.b_soft > _TOL) & ~work[m_h:]
            if not new.any():
                x = xs[: self.nx].copy()
                j = float(x @ h @ x + 2.0 * p.g @ x + p.c0)
                j += float(np.sum(_RHO[0] * xs[self.nx :] + _RHO[1] * xs[self.nx :] ** 2))
                return x, j, status
            work |= new
        return x, self.cost_of(p, x)[0], "fallback-working-set"

    def _solve_rows(
        self, p: Problem, h: np.ndarray, rows: np.ndarray, m_h: int
    ) -> tuple[np.ndarray, str, bool]:
        """The QP restricted to ``rows`` of [A_hard; A_soft] (and σ ≥ 0): (z = [x, σ], status, ok).

        Solved in y = Lᵀx (H = L Lᵀ): the Hessian becomes the identity, the dense part moves into the
        few working rows (A L⁻ᵀ), so the solver's factorisation stays small."""
        nx, ns = self.nx, self.n_s
        nz = nx + ns
        l_inv_t = self._l_inv_t(p.mode)
        hard = rows[rows < m_h]
        soft = rows[rows >= m_h] - m_h
        a = np.zeros((hard.size + soft.size + ns, nz))
        a[: hard.size, :nx] = self.a_hard[hard] @ l_inv_t
        a[hard.size : hard.size + soft.size, :nx] = self.a_soft[soft] @ l_inv_t
        a[hard.size : hard.size + soft.size, nx:] = -self.s_map[soft]
        a[hard.size + soft.size :, nx:] = -np.eye(ns)
        b = np.concatenate([p.b_hard[hard], p.b_soft[soft], np.zeros(ns)])
        diag = np.concatenate([np.full(nx, 2.0), np.full(ns, 2.0 * _RHO[1])])
        q = np.concatenate([2.0 * (l_inv_t.T @ p.g), np.full(ns, _RHO[0])])
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.max_iter = 200
        solver = clarabel.DefaultSolver(
            sp.diags(diag).tocsc(),
            q,
            sp.csc_matrix(a),
            b,
            [clarabel.NonnegativeConeT(a.shape[0])],
            st,
        )
        sol = solver.solve()
        zs = np.asarray(sol.x, dtype=float)
        status = str(sol.status).rsplit(".", 1)[-1]
        xs = np.concatenate([l_inv_t @ zs[:nx], zs[nx:]])
        return xs, status, bool(sol.status in _OK and np.all(np.isfinite(xs)))

    def solve(self) -> None:
        """Solve step ``self.k`` with ``self.t_room_c`` and ``self.t_out_fc`` set by the zones."""
        t0 = time.perf_counter()
        self._advance()
        p = self.problem_of()
        self.problem = p
        self.shifts = p.shifts
        x, self.cost, self.status = self.optimum(p)
        tu = self._tu_c[: self.n] + self.tu_x[: self.n] @ x
        css = self.css
        assert self.tu_prev is not None
        tu = np.array(  # the hard limits exactly, with the zones' precedence (box, room, rate)
            [
                clamp_supply(
                    float(tu[i]),
                    (c.t_supply_min_c, c.t_supply_max_c),
                    float(self.t_room_c[i]),
                    c.supply_room_bounds(),
                    float(self.tu_prev[i]),
                    c.dt_supply_max_c,
                )
                for i, c in enumerate(css)
            ]
        )
        self.pred = (self._x0 + self.theta @ x).reshape(self.n_pred, self.n)
        self._close(tu)
        self.compute_s = time.perf_counter() - t0

    def _close(self, tu: np.ndarray, v: np.ndarray | None = None) -> None:
        """Step ``self.k`` is done with the supply air ``tu`` (n,) applied; v(k) is the zones' input that
        gives it in the model (``v`` given: those values)."""
        t = self.t_room_c
        if self.arx is not None:
            assert self._hist is not None
            u_k = np.asarray(tu, dtype=float) - self._ff0
            v_m, delta, _ = self.arx.close(self._hist, u_k, self._t0_k, self.d_hat)
            self._hist.add_step(u_k, delta, self._t0_k)
            self._arx_closed = True
            v = v_m if v is None else v
        elif v is None:  # Tu − ff = E_v v + P_t T + F (Ā T + B̄ v + Ē ẽ), solved for v
            rhs = (
                tu - self._ff0 - (self.p_t + self.fm @ self.a_bar) @ t - self.fm @ self.e_bar @ self._e_tilde0
            )
            v = np.linalg.solve(np.diag(self.ev) + self.fm @ self.b_bar, rhs)
        self.v = np.asarray(v, dtype=float).copy()
        self.v_prev = self.v
        self.t_supply_c = np.asarray(tu, dtype=float).copy()
        self._last = (t.copy(), self.t_supply_c - self._ff0, self._e0.copy())
        self.tu_prev = self.t_supply_c
        self.k_solved = self.k

    def shadow(self, shifts: Sequence[int] | np.ndarray | None = None) -> Problem:
        """Open step ``self.k`` without closing it (the bound test): the step's problem."""
        self._advance()
        p = self.problem_of(shifts)
        self.problem = p
        return p

    def close_with(self, tu: np.ndarray, v: np.ndarray | None = None) -> None:
        """Close a step opened by :meth:`shadow` with another controller's supply air (and inputs v)."""
        self._close(np.asarray(tu, dtype=float), v)

    def replay(self, t_supply_c: np.ndarray) -> None:
        """Re-enter step ``self.k`` (``t_room_c``, ``t_out_fc`` set) without solving: every zone's
        supply air applied then (n,) closes it, as :meth:`solve` would have."""
        self._advance()
        self._close(np.array(t_supply_c, dtype=float))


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
        """Re-enter a past step (resync): the central MPC closes step k once every zone's is in (the
        zones' inputs v are recomputed from the supply air, as the step computed them)."""
        self.begin(k, t_s, t_room_c, t_nb_c, t_out_forecast_c)
        c = self.central
        if c.k_solved == k:
            raise ValueError(f"zone {self.zone}: step {k} is already closed")
        if c.replay_k != k:
            c.replay_k, c.replay_tu = k, np.full(c.n, np.nan)
        c.replay_tu[self.i] = t_supply_c if t_supply_c is not None else v_applied
        if not np.isnan(c.replay_tu).any():
            c.replay(c.replay_tu)

    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        c = self.central
        if c.k_solved != c.k:
            c.solve()
        return NeighbourPlan(c.k, float(c.t_room_c[self.i]), c.pred[:, self.i].copy())

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> Command:
        c = self.central
        i = self.i
        cs = c.css[i]
        tu = float(c.t_supply_c[i])
        v = float(c.v[i])
        off = tu - float(c.ev[i]) * v  # the v-independent part of Tu(k) (neighbours held)
        active = (1 if tu <= cs.t_supply_min_c + 1e-7 else 0) | (2 if tu >= cs.t_supply_max_c - 1e-7 else 0)
        return Command(
            run=NO_RUN,
            zone=self.zone,
            k=c.k,
            t_supply_c=tu,
            v=v,
            mode="central-dist" if bool(c.dist[i]) else "central",
            shift=int(c.shifts[i]),
            qp_status=c.status,
            v_min=float((cs.t_supply_min_c - off) / c.ev[i]),
            v_max=float((cs.t_supply_max_c - off) / c.ev[i]),
            active=int(active),
            stale=0,
            compute_s=c.compute_s / c.n,  # the one solve, shared by the zones
        )


def make_central_zones(
    scn: Scenario,
    setpoint_c: np.ndarray,
    occupancy: np.ndarray | None = None,
    settings: ControllerSettings | None = None,
) -> list[CentralZone]:
    """Per-zone proxies sharing one CentralMpc (schedules: (n_total, n_zones))."""
    central = CentralMpc(scn, setpoint_c, occupancy, settings)
    net = central.net
    out = []
    for i, z in enumerate(scn.zone_names):
        nb = tuple(scn.zone_names[j] for j in range(net.n_zones) if net.g_wall_w_per_k[i, j] > 0)
        out.append(CentralZone(z, i, central, nb))
    return out
