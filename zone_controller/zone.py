"""One zone's controller logic: GPC + decoupling + occupancy shift + limits, transport-agnostic.

The same object runs inside ``zonempc simulate`` (plans handed over in memory) and inside the zone
node (plans arriving over Zenoh), so both follow one code path. Per step (design.md, "One step over
Zenoh"):

1. ``begin(k, t_room_c, t_nb_c, t_out_forecast_c)`` with the plant's state of step k;
2. ``plan(nb_plans_prev)`` solves with the neighbours' plans of k−1 (shifted one step) and returns this
   zone's plan: its predicted temperature trajectory;
3. ``command(nb_plans)`` with the neighbours' plans of step k recomputes the limits, re-solves when they
   changed, maps v to the supply-air temperature (eq. 4) and commits the applied input.

Shapes: neighbour vectors are (n_nb,) in ``neighbours`` order; trajectories (n_pred,).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from building.scenario import ControllerSettings, Scenario
from building.scenario.thermal import local_model, network_from_scenario
from zone_controller.decoupling import Decoupler, coupled_model, known_input_per_step, make_decoupler
from zone_controller.gpc import Gpc, GpcTuning
from zone_controller.limits import _TOL, LimitRhs, Limits
from zone_controller.qp import QpSolver

__all__ = ["NeighbourPlan", "ZoneCommand", "ZoneLogic"]


@dataclass(slots=True)  # not frozen: built several times per step, and __init__ of a frozen one is slow
class NeighbourPlan:
    """A zone's plan of step k: y(k) and ŷ(k+1 … k+n_pred) (n_pred,). Treat as immutable.

    ``t_pred_c`` is an array, or the tuple of floats a decoded ``Plan`` carries (the zone node stores
    it as received: one conversion less per plan on the lockstep path).
    """

    k: int
    t_room_c: float
    t_pred_c: np.ndarray | tuple[float, ...]


@dataclass(slots=True)  # not frozen: one per zone and step (see NeighbourPlan)
class ZoneCommand:
    """What a zone sends to the plant for step k, plus what the time series records. Treat as immutable."""

    zone: str
    k: int
    t_supply_c: float
    v: float
    mode: str  # "gpc" | "gpc-dist" (Λu = 0, eq. 11) | "gpc-nodec" | ...
    shift: int  # chosen occupancy shift [steps] (eq. 15)
    qp_status: str  # "skipped" when the unconstrained move met every limit
    v_min: float  # v-limits of the applied step
    v_max: float
    active: int  # bitmask of active constraints (see ACTIVE_* in zone_controller.limits)
    stale: int  # neighbour plans that were missing or late
    compute_s: float


class _OneProduct:
    """The unconstrained plan of a step as one matrix product (no shift candidates, box limits only).

    With z = [past (n_h) | Δv_f or 0 (n_pred) | w (n_pred) | y(k) | u(k−1) | Tu feed-forward (n_c)]
    (the last block only with gains feed-forward), ``a[mode] @ z`` stacks

    * base = S y_p + H Δu_p + W Δv_p + V Δv_f       (n_pred,)  free response + known disturbance
    * Δu_f = K (w − base)                            (n_c,)     eq. 8, K of the eq. 11 mode
    * ŷ = G Δu_f + base                              (n_pred,)  the plan
    * Tu_own = M Δu_f + e_y [y, ŷ(k+1 …)] + e_v u + ff  (n_c,)  Tu without the neighbours' part
    * Tu_own(k) without M Δu_f                       (1,)       for off0 (limits.LimitRhs)

    — what Gpc.prepare/solve and Limits.own_part/feasible compute one after the other (the same
    numbers to rounding: tests/unit/test_zone_one_product.py), in one call: a step's cost on a busy
    machine is mostly per numpy call and per Python frame.
    """

    def __init__(self, gpc: Gpc, lim: Limits, with_ff: bool) -> None:
        p, n, n_c = gpc.pred, gpc.tuning.n_pred, lim.n_c
        n_h = gpc._hist.size
        self.i_dv = n_h
        self.i_w = n_h + n
        self.i_y = n_h + 2 * n
        self.i_u = self.i_y + 1
        self.i_ff = self.i_u + 1 if with_ff else -1
        n_z = self.i_u + 1 + (n_c if with_ff else 0)
        self.z = np.zeros(n_z)
        self.dv_zero = True
        b = np.zeros((n, n_z))
        b[:, :n_h] = gpc._p_hist
        if gpc._has_v:
            b[:, n_h : n_h + n] = p.v
        w_sel = np.zeros((n, n_z))
        w_sel[:, self.i_w : self.i_w + n] = np.eye(n)
        own = np.zeros((n_c, n_z))
        own[0, self.i_y] = lim.e_y  # ŷ(k) = y(k) measured
        own[1:] = lim.e_y * b[: n_c - 1]
        own[:, self.i_u] += lim.e_v
        if with_ff:
            own[:, self.i_ff : self.i_ff + n_c] += np.eye(n_c)
        self.a: dict[bool, np.ndarray] = {}
        for dist_mode, k_gain in ((False, gpc.k_normal), (True, gpc.k_dist)):
            d = k_gain @ (w_sel - b)
            self.a[dist_mode] = np.vstack([b, d, p.g @ d + b, lim.m @ d + own, own[:1]])
        self.s_base = slice(0, n)
        self.s_du = slice(n, n + n_c)
        self.s_y = slice(n + n_c, 2 * n + n_c)
        self.s_t = slice(2 * n + n_c, 2 * n + 2 * n_c)
        self.t_own = np.zeros(n_c)
        self.own0 = 0.0


class ZoneLogic:
    """GPC controller of one zone built from the scenario.

    Parameters
    ----------
    zone : str
    scn : Scenario
    setpoint_c, occupancy : (n_total,) ndarray
        The zone's schedules sampled at every step, long enough for k + n_pred + shift_candidates.
    settings : ControllerSettings, optional
        Overrides the zone's own settings (``compare`` uses this).
    """

    def __init__(
        self,
        zone: str,
        scn: Scenario,
        setpoint_c: np.ndarray,
        occupancy: np.ndarray,
        settings: ControllerSettings | None = None,
    ) -> None:
        self.zone = zone
        zspec = scn.zones[scn.zone_index(zone)]
        cs = settings or zspec.controller
        self.settings = cs
        self.local = local_model(network_from_scenario(scn), zone)
        self.neighbours = self.local.neighbours
        self.dt_s = scn.dt_s
        self.decoupler: Decoupler | None = None
        if cs.decoupling:
            self.decoupler = make_decoupler(self.local, scn.dt_s, cs.tc_s, cs.kc)
            model = self.decoupler.model
        else:
            model = coupled_model(self.local, scn.dt_s)
        self.gpc = Gpc(
            model,
            GpcTuning(
                cs.n_pred, cs.n_ctrl, cs.lambda_y, cs.lambda_u, cs.disturbance_comp, cs.dist_threshold_c
            ),
        )
        self.n_pred = cs.n_pred
        n_cand = cs.shift_candidates if cs.shift else 1
        n_delay = cs.shift_delays if cs.shift else 0
        self.n_cand = n_cand
        self.n_delay = n_delay
        need = scn.n_steps + cs.n_pred + n_cand
        if setpoint_c.shape[0] < need or occupancy.shape[0] < need:
            raise ValueError(f"schedules must cover {need} steps, got {setpoint_c.shape[0]}")
        # w(k+1+s … k+n_pred+s) for all k, s: row r of the window view is setpoint[r : r + n_pred]
        self._w_rows = np.lib.stride_tricks.sliding_window_view(setpoint_c, cs.n_pred)
        self._g_rows = np.lib.stride_tricks.sliding_window_view(occupancy, cs.n_pred)
        # delayed candidates read the setpoint up to n_delay steps back: pad the start with its first value
        w_pad = np.concatenate([np.full(n_delay, setpoint_c[0]), setpoint_c])
        self._w_rows_pad = np.lib.stride_tricks.sliding_window_view(w_pad, cs.n_pred)
        # column order: shifts 0, 1, …, n_cand−1, then delays −1 … −n_delay (ties go to the smaller shift)
        self._shifts = np.concatenate([np.arange(n_cand), -np.arange(1, n_delay + 1)]).astype(int)
        self._cand_rows = self._shifts + n_delay + 1  # row offset from k in _w_rows_pad
        self._nb_zero = np.zeros(len(self.neighbours))
        self.k = -1
        self.t_room_c = float("nan")
        self.t_nb_c = self._nb_zero
        self._started = False
        self._du: np.ndarray = np.zeros(cs.n_ctrl)
        self._y_pred: np.ndarray = np.zeros(cs.n_pred)
        self._shift = 0
        self._busy_s = 0.0  # compute time of this step so far (begin + plan + command, not the waits)
        # constraints (eq. 16–17): rows built once from the own model; the solver is built on first need
        g = self.gpc.pred.g
        if self.decoupler is not None:
            d = self.decoupler
            self.limits = Limits(
                g,
                d.e_v,
                d.e_y,
                d.e_nb,
                d.f_nb,
                cs.t_supply_min_c,
                cs.t_supply_max_c,
                cs.dt_supply_max_c,
                cs.dt_room_max_c,
            )
        else:
            self.limits = Limits(
                g,
                1.0,
                0.0,
                np.zeros(0),
                np.zeros(0),
                cs.t_supply_min_c,
                cs.t_supply_max_c,
                cs.dt_supply_max_c,
                cs.dt_room_max_c,
            )
        self._qp: QpSolver | None = None
        self.y_cand: np.ndarray | None = None
        self._own_k = -1  # step of the cached own part of the limits
        self._own = np.zeros(cs.n_ctrl)
        # scheduled occupant gains cancelled in the supply air: Tu_ff(k) = −q(k)/g_flow (n_total,)
        self._tu_ff: np.ndarray | None = None
        if cs.gains_feedforward and zspec.occupant_gain_w > 0:
            self._tu_ff = (
                -zspec.occupant_gain_w * np.asarray(occupancy, dtype=float) / self.local.g_flow_w_per_k
            )
        self._gty = 2.0 * cs.lambda_y * g.T  # q = 2 λy Gᵀ (base − w)
        self._w_sel = np.zeros(cs.n_pred)
        self._nb_traj = np.zeros((len(self.neighbours), cs.n_ctrl + 1))
        self.t_supply_prev_c = float("nan")
        self.qp_calls = 0
        self.qp_fallbacks = 0
        self.last_qp: object | None = None  # the last QpResult (tests read its duals)
        # the common case in one product (no shift search, no rate limits); else the step by parts
        lim = self.limits
        one = n_cand + n_delay == 1 and lim.dtu is None and lim.dy is None
        self._one = _OneProduct(self.gpc, lim, self._tu_ff is not None) if one else None

    # ------------------------------------------------------------------------------------------
    def begin(self, k: int, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray) -> None:
        """Take the plant's state of step k; ``t_out_forecast_c`` holds T0(k … k+n_pred−1)."""
        t0 = time.perf_counter()
        self.k = k
        self.t_room_c = float(t_room_c)
        self.t_nb_c = np.asarray(t_nb_c, dtype=float)
        if not self._started:
            m = self.gpc.model
            v0 = float(t_out_forecast_c[0])
            # bumpless start: the input that holds the model at y in steady state, given the known
            # constant inputs (fixed-temperature surfaces; neighbours when not decoupled)
            c0 = known_input_per_step(self.local, self.dt_s, self.t_nb_c, self.decoupler is not None)
            u0 = (m.a.sum() * t_room_c - m.d.sum() * v0 - c0) / m.b.sum()
            self.gpc.reset(t_room_c, u0, v0)
            self.t_supply_prev_c = self._t_supply_of(u0)
            self._started = True
        self.gpc.prepare(self.t_room_c, t_out_forecast_c, with_base=self._one is None)
        self._busy_s = time.perf_counter() - t0

    def replay(
        self,
        k: int,
        t_room_c: float,
        t_nb_c: np.ndarray,
        t_out_forecast_c: np.ndarray,
        v_applied: float,
        t_supply_c: float | None = None,
    ) -> None:
        """Re-enter a past step from the plant's history without solving (resync after a restart).

        ``v_applied`` is the input the zone's model saw at k (the command's ``v`` in every mode: with
        decoupling the virtual input, without it Tu minus any gains feed-forward);
        ``t_supply_c`` the supply air applied. Replaying steps 0 … k−1 in order rebuilds the
        controller state of an uninterrupted run.
        """
        self.begin(k, t_room_c, t_nb_c, t_out_forecast_c)
        self.gpc.commit(float(v_applied))
        if t_supply_c is not None:
            self.t_supply_prev_c = float(t_supply_c)

    # -- helpers -------------------------------------------------------------------------------
    def _t_supply_of(self, u: float) -> float:
        """Tu for input u at the start state, neighbours assumed steady (bumpless start only)."""
        if self.decoupler is None:
            return u
        return self.decoupler.t_supply(u, self.t_room_c, self.t_nb_c, self._nb_zero)

    def _solve(self) -> None:
        """Unconstrained solution, with the occupancy shift search when enabled (eq. 15)."""
        if self.n_cand + self.n_delay == 1:
            self._w_sel = self._w_rows[self.k + 1]
            self._du, self._y_pred = self.gpc.solve(self._w_sel)
            self._shift = 0
            return
        cs = self.settings
        k = self.k
        if self.n_delay:
            w_cand = self._w_rows_pad[k + self._cand_rows].T  # (n_pred, n_cand + n_delay)
        else:
            w_cand = self._w_rows[k + 1 : k + 1 + self.n_cand].T  # (n_pred, n_cand), column s shifted by s
        du, y_pred = self.gpc.solve_many(w_cand)
        self.y_cand = y_pred  # (n_pred, n_cand): the candidates' predictions (Fig. 5)
        w = w_cand[:, 0]
        gam = self._g_rows[k + 1]
        err = np.abs(y_pred - w[:, None])
        cost = cs.delta_y * (err * gam[:, None]).sum(axis=0)
        if cs.delta_y_unocc:
            cost += cs.delta_y_unocc * (err * (1.0 - gam)[:, None]).sum(axis=0)
        cost += cs.delta_u * np.abs(du).sum(axis=0)
        s = int(np.argmin(cost))
        self._shift = int(self._shifts[s])
        self._w_sel = w_cand[:, s]
        self._du, self._y_pred = du[:, s], y_pred[:, s]

    def _neighbour_traj(self, nb_plans: Mapping[str, NeighbourPlan | None] | None) -> int:
        """Fill the neighbours' T(k), T̂(k+1 … k+n_c) (n_nb, n_c+1); return how many were stale/missing.

        A plan of an earlier step k' < k is used shifted by k − k' (its last value held) and counts as
        stale; a neighbour never heard of is assumed to stay at its measured temperature.
        """
        traj = self._nb_traj
        n_c = traj.shape[1] - 1
        stale = 0
        k = self.k
        t_nb = self.t_nb_c
        traj[:, 0] = t_nb
        get = nb_plans.get if nb_plans is not None else None
        for i, z in enumerate(self.neighbours):
            p = get(z) if get is not None else None
            if p is None:
                traj[i, 1:] = t_nb[i]
                stale += 1
                continue
            off = k - p.k
            pred = p.t_pred_c
            n_p = len(pred)
            if off == 0 and n_p >= n_c:  # the common case: this step's plan
                traj[i, 1:] = pred[:n_c]
                continue
            seg = pred[off : off + n_c]  # an earlier plan (or a shorter horizon): shifted, last value held
            n_s = len(seg)
            traj[i, 1 : 1 + n_s] = seg
            traj[i, 1 + n_s :] = pred[-1]
            stale += off != 0
        return stale

    def _qp_solver(self) -> QpSolver:
        if self._qp is None:
            cs = self.settings
            g = self.gpc.pred.g
            gtg = cs.lambda_y * g.T @ g
            ridge = 1e-9 * np.eye(g.shape[1])
            hess = {"normal": 2.0 * (gtg + cs.lambda_u * np.eye(g.shape[1])), "dist": 2.0 * (gtg + ridge)}
            self._qp = QpSolver(hess, self.limits.a_hard, self.limits.a_soft)
        return self._qp

    def qp_for(self, r: LimitRhs) -> tuple[np.ndarray, str, float]:
        """Solve the constrained step for the limits r (no skip test); returns (x, status, slack)."""
        q = self._gty @ (self.gpc.base - self._w_sel)
        lim = self.limits
        res = self._qp_solver().solve(
            "dist" if self.gpc.dist_mode else "normal", q, lim.b_hard(r), lim.b_soft(r)
        )
        self.qp_calls += 1
        self.last_qp = res
        if res.ok:
            return res.x, res.status, res.slack
        # defined fallback for every other status: the unconstrained first move clipped to the v-limits
        self.qp_fallbacks += 1
        lo, hi = self.limits.v_limits(r, self.t_supply_prev_c)
        u_prev = self.gpc.u_prev
        u = min(max(u_prev + self._du[0], lo), hi) if lo <= hi else u_prev
        x = self._du.copy()
        x[0] = u - u_prev
        return x, f"fallback-{res.status}", 0.0

    def _constrained(self, r: LimitRhs) -> tuple[np.ndarray, str, float]:
        """The unconstrained moves when they meet every limit (solver skipped), else the QP's."""
        if self.limits.feasible(self._du, r):
            return self._du, "skipped", 0.0
        return self.qp_for(r)

    def limits_rhs(self, nb_plans: Mapping[str, NeighbourPlan | None] | None) -> tuple[LimitRhs, int]:
        """The step's limit right-hand sides with the given neighbour plans, and the stale count."""
        stale = self._neighbour_traj(nb_plans)
        g = self.gpc
        if self._own_k != self.k:  # the own part is the same for both phases of a step
            ff = self._tu_ff[self.k : self.k + self.limits.n_c] if self._tu_ff is not None else None
            self._own = self.limits.own_part(g.u_prev, self.t_room_c, g.base, ff)
            self._own_k = self.k
        r = self.limits.rhs(
            g.u_prev, self.t_supply_prev_c, self.t_room_c, g.base, self._nb_traj, own=self._own
        )
        return r, stale

    # -- the two phases of a step --------------------------------------------------------------
    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        """Step 2: solve with the neighbours' previous plans; return this zone's plan of step k."""
        t0 = time.perf_counter()
        if self._one is not None:
            self._one_product()
            if self._box_check(nb_plans) is not None:  # the unconstrained move meets every limit
                y_pred = self._y_pred
                plan = NeighbourPlan(self.k, self.t_room_c, y_pred)
                self._busy_s += time.perf_counter() - t0
                return plan
        else:
            self._solve()
        r, _ = self.limits_rhs(nb_plans)
        x, _, _ = self._constrained(r)
        y_pred = self._y_pred if x is self._du else self.gpc.pred.g @ x + self.gpc.base
        plan = NeighbourPlan(self.k, self.t_room_c, y_pred)  # a fresh array each step: no copy needed
        self._busy_s += time.perf_counter() - t0
        return plan

    def _one_product(self) -> None:
        """The unconstrained step by ``_OneProduct`` (sets base, Δu_f, ŷ as ``_solve`` would)."""
        one, g, k = self._one, self.gpc, self.k
        assert one is not None
        z = one.z
        z[: one.i_dv] = g._hist
        if g.moving:
            z[one.i_dv : one.i_w] = g.dv_fut
            one.dv_zero = False
        elif not one.dv_zero:
            z[one.i_dv : one.i_w] = 0.0
            one.dv_zero = True
        w = self._w_rows[k + 1]
        z[one.i_w : one.i_y] = w
        z[one.i_y] = self.t_room_c
        z[one.i_u] = g.u_prev
        if one.i_ff >= 0:
            assert self._tu_ff is not None
            z[one.i_ff :] = self._tu_ff[k : k + self.limits.n_c]
        out = one.a[g.dist_mode] @ z
        g.base = out[one.s_base]
        self._w_sel = w
        self._du = out[one.s_du]
        self._y_pred = out[one.s_y]
        one.t_own = out[one.s_t]
        one.own0 = float(out[-1])
        self._shift = 0
        self._own_k = -1  # the step by parts (a QP) computes its own part itself

    def _box_check(self, nb_plans: Mapping[str, NeighbourPlan | None] | None) -> tuple[int, float] | None:
        """With ``_one_product``'s moves: (stale plans, off0) if Tu stays in its box with these
        neighbour plans (the trajectory is noted for ``Limits.active``), else None."""
        one, lim = self._one, self.limits
        assert one is not None
        stale = self._neighbour_traj(nb_plans)
        if lim.e_nb.size:  # decoupled: the neighbours' part of Tu
            nb = self._nb_traj.ravel() @ lim._p_nb
            t = one.t_own + nb
            off0 = one.own0 + float(nb[0]) - lim.e_v * self.gpc.u_prev
        else:
            t = one.t_own
            off0 = one.own0 - lim.e_v * self.gpc.u_prev
        tl = t.tolist()
        t_lo, t_hi = min(tl), max(tl)
        if t_lo < lim.tu_min - _TOL or t_hi > lim.tu_max + _TOL:
            return None
        lim.note_trajectory(self._du, t, t_lo, t_hi)
        return stale, off0

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> ZoneCommand:
        """Step 3: limits from the neighbours' plans of step k, re-solve if needed, map v to Tu, commit."""
        t0 = time.perf_counter()
        lim = self.limits
        box = self._box_check(nb_plans) if self._one is not None else None
        r: LimitRhs | None
        if box is not None:
            stale, off0 = box
            r, x, status, slack = None, self._du, "skipped", 0.0
        else:
            r, stale = self.limits_rhs(nb_plans)
            x, status, slack = self._constrained(r)
            off0 = r.off0
        u = float(self.gpc.u_prev + x[0])
        v_min, v_max = lim.v_limits_at(off0, self.t_supply_prev_c)
        t_supply = lim.e_v * u + off0
        # the hard limits hold exactly (a solver tolerance must not leak into the actuator); the box wins
        # over the rate limit should the two ever conflict
        lo, hi = lim.tu_min, lim.tu_max
        if lim.dtu is not None:
            lo = max(lo, min(self.t_supply_prev_c - lim.dtu, hi))
            hi = min(hi, max(self.t_supply_prev_c + lim.dtu, lim.tu_min))
        if t_supply < lo or t_supply > hi:
            t_supply = min(max(t_supply, lo), hi)
            u = (t_supply - off0) / lim.e_v
        active = lim.active(x, r, slack)
        self.gpc.commit(u)
        self.t_supply_prev_c = t_supply
        mode = "gpc-dist" if self.gpc.dist_mode else "gpc"
        if self.decoupler is None:
            mode += "-nodec"
        return ZoneCommand(
            zone=self.zone,
            k=self.k,
            t_supply_c=t_supply,
            v=u,
            mode=mode,
            shift=self._shift,
            qp_status=status,
            v_min=v_min,
            v_max=v_max,
            active=active,
            stale=stale,
            compute_s=self._busy_s + time.perf_counter() - t0,
        )
