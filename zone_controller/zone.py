"""One zone's controller logic: GPC + decoupling + occupancy shift + limits, transport-agnostic.

The same object runs inside ``zonempc simulate`` (plans handed over in memory) and inside the zone
node (plans arriving over Zenoh), so both follow one code path. Per step (design.md, "One step over
Zenoh"):

1. ``begin(k, t_s, t_room_c, t_nb_c, t_out_forecast_c)`` with the plant's state of step k (its
   time ``t_s`` picks the schedules' window: the setpoint and occupancy at ``t_s + j·dt_s``);
2. ``plan(nb_plans_prev)`` solves with the neighbours' plans of k−1 (shifted one step) and returns this
   zone's plan: its predicted temperature trajectory;
3. ``command(nb_plans)`` with the neighbours' plans of step k recomputes the limits, re-solves when they
   changed, maps v to the supply-air temperature (eq. 4) and commits the applied input.

Shapes: neighbour vectors are (n_nb,) in ``neighbours`` order; trajectories (n_pred,).
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from building.scenario import ControllerSettings, Scenario
from building.scenario.series import ZoneSchedule
from building.scenario.thermal import LocalModel, ThermalNetwork, local_model, network_from_scenario
from building.scenario.zone_model import ZoneModel
from building.wire.messages import NO_RUN, Command
from zone_controller.carima import Carima
from zone_controller.controller import NeighbourPlan
from zone_controller.decoupling import (
    ArxDecoupler,
    Decoupler,
    arx_model,
    coupled_model,
    known_input_per_step,
    make_arx_decoupler,
    make_decoupler,
)
from zone_controller.gpc import Gpc, GpcTuning
from zone_controller.limits import LimitRhs, Limits, clamp_supply
from zone_controller.qp import QpSolver

__all__ = ["ZoneLogic"]


class ZoneLogic:
    """GPC controller of one zone, built from its own inputs (:meth:`from_scenario` extracts them).

    Parameters
    ----------
    local : LocalModel
        The zone's own physics and its neighbours (``building.scenario.thermal.local_model``); its
        ``zone`` names the controller.
    dt_s : float
        The control step.
    settings : ControllerSettings
    schedule : ZoneSchedule
        The zone's setpoint and occupancy profiles: each step reads them at ``t_s + j·dt_s`` for
        the j it needs (1 − shift_delays … n_pred + shift_candidates − 1), at any t_s.
    occupant_gain_w : float
        The heat of full occupancy [W], cancelled in the supply air with ``settings.gains_feedforward``.
    model : ZoneModel, optional
        An identified model (``building.scenario.zone_model``) instead of the one ``local`` implies:
        GPC runs on its nominal local model, the decoupling is the generalised one
        (``decoupling.ArxDecoupler``); ``local`` then only gives the neighbours.

    Notes
    -----
    The unconstrained step (eq. 8, for each of eq. 15's candidate references) is one product,
    ``out = z @ step[mode]``, z with a row per candidate (one vector without the shift search)::

        z   = [y(k) | base (n_pred) | u(k−1) | Tu feed-forward (n_c), with gains feed-forward | w (n_pred)]
        out = [Δu_f (n_c) | ŷ (n_pred) | Tu_own (n_c) | c_own(k) (1) | Δŷ (n_pred), with Δy_max]

    Δu_f = K (w − base) with the K of the eq. 11 mode, ŷ = G Δu_f + base, Tu_own = M Δu_f + c_own with
    c_own the part of the limits' c that depends on neither the moves nor the neighbours
    (``Limits.own_map``): Tu is Tu_own plus the neighbours' part, added per phase (``Limits.nb_map``).
    A step's cost on a busy machine is mostly per numpy call and per Python frame, hence one product.
    When the moves meet every limit (``Limits.admits``) the solver is skipped; else ``qp_for`` solves
    the step with ``Limits.rhs``.
    """

    def __init__(
        self,
        local: LocalModel,
        dt_s: float,
        settings: ControllerSettings,
        schedule: ZoneSchedule,
        occupant_gain_w: float = 0.0,
        model: ZoneModel | None = None,
    ) -> None:
        cs = settings
        self.zone = local.zone
        self.settings = cs
        self.local = local
        self.neighbours = local.neighbours
        self.dt_s = float(dt_s)
        self.ident = model
        self.decoupler: Decoupler | None = None
        self.arx: ArxDecoupler | None = None
        if model is not None:
            if abs(model.dt_s - self.dt_s) > 1e-9 * self.dt_s:
                raise ValueError(f"zone {self.zone}: the model's dt_s {model.dt_s} is not the step {dt_s}")
            if cs.decoupling:
                self.arx = make_arx_decoupler(model, local.neighbours, cs.n_ctrl, cs.tc_s, cs.kc)
                model_c = self.arx.model
            else:
                model_c = arx_model(model)
        elif cs.decoupling:
            self.decoupler = make_decoupler(local, self.dt_s, cs.tc_s, cs.kc)
            model_c = self.decoupler.model
        else:
            model_c = coupled_model(local, self.dt_s)
        self.decoupled = self.decoupler is not None or self.arx is not None
        self._d_start = float(model_c.d.sum())  # the facade's steady-state effect, for the bumpless start
        if not cs.disturbance_model:  # no disturbance model in the predictor (paper Fig. 3)
            model_c = Carima(a=model_c.a, b=model_c.b, d=np.zeros(1), nk=model_c.nk)
        self.gpc = Gpc(
            model_c,
            GpcTuning(
                cs.n_pred, cs.n_ctrl, cs.lambda_y, cs.lambda_u, cs.disturbance_comp, cs.dist_threshold_c
            ),
        )
        self.n_pred = cs.n_pred
        n_cand = cs.shift_candidates if cs.shift else 1
        n_delay = cs.shift_delays if cs.shift else 0
        self.n_cand = n_cand
        self.n_delay = n_delay
        self.schedule = schedule
        # the schedule window of a step at t_s: t_s + j·dt_s for j = _lo … _hi−1 (j = 0 for the gains
        # feed-forward, 1 − n_delay for the most delayed reference, n_pred + n_cand − 1 the most shifted)
        self._lo = min(0, 1 - n_delay)
        self._hi = cs.n_pred + n_cand
        # candidate order: shifts 0, 1, …, n_cand−1, then delays −1 … −n_delay (ties go to the smaller shift)
        self._shifts = np.concatenate([np.arange(n_cand), -np.arange(1, n_delay + 1)]).astype(int)
        # w(k+1+s … k+n_pred+s) of candidate s: row s of the window, indexed (n_cand + n_delay, n_pred)
        self._cand_idx = (self._shifts[:, None] + np.arange(1, cs.n_pred + 1)[None, :]) - self._lo
        self._w1 = slice(1 - self._lo, 1 - self._lo + cs.n_pred)  # the window's j = 1 … n_pred
        self._shift_list = self._shifts.tolist()
        self._sp_win = np.zeros(self._hi - self._lo)  # the step's window (begin)
        self._occ_win = np.zeros(self._hi - self._lo)
        self._nb_zero = np.zeros(len(self.neighbours))
        self.k = -1
        self.t_room_c = float("nan")
        self.t_nb_c = self._nb_zero
        self._started = False
        self._busy_s = 0.0  # compute time of this step so far (begin + plan + command, not the waits)
        # constraints (eq. 16–17): rows built once from the own model; the solver is built on first need
        g = self.gpc.pred.g
        d: Decoupler | ArxDecoupler | None = self.decoupler or self.arx
        n_nb_dec = len(self.neighbours) if self.arx is not None else 0  # Tu = e_v v + e_y y + δ(neighbours)
        self.limits = Limits(
            g,
            d.e_v if d is not None else 1.0,
            d.e_y if d is not None else 0.0,
            self.decoupler.e_nb if self.decoupler is not None else np.zeros(n_nb_dec),
            self.decoupler.f_nb if self.decoupler is not None else np.zeros(n_nb_dec),
            cs.t_supply_min_c,
            cs.t_supply_max_c,
            cs.dt_supply_max_c,
            cs.dt_room_max_c,
            cs.dt_supply_room_max_c,
            cs.t_room_min_c,
            cs.t_room_max_c,
            nb_map=self.arx.nb_map if self.arx is not None else None,
            hvac_mode=cs.hvac_mode,
        )
        # the generalised decoupling's memory: δ(k−1 …) applied, the neighbours' y(k−1 …) measured
        a = self.arx
        self._past_delta = np.zeros(a.n_past_delta if a is not None else 0)
        self._past_y = np.zeros((len(self.neighbours), a.n_past_y if a is not None else 0))
        self._nb_past: np.ndarray | None = np.zeros(cs.n_ctrl) if a is not None else None
        self._qp: QpSolver | None = None
        self.y_cand: np.ndarray | None = None  # (n_pred, n_cand + n_delay): the candidates' ŷ (Fig. 5)
        # scheduled occupant gains cancelled in the supply air: Tu_ff(k … k+n_c−1) = −q/g_flow (n_c,);
        # with an identified model −q D_g(1)/B(1) (the steady-state cancellation), if it has a D for gains
        self._ff_per_w = 1.0 / local.g_flow_w_per_k
        if model is not None:
            d_g = model.d_of("gains_w")
            self._ff_per_w = float(d_g.sum() / np.sum(model.b))
        has_ff_path = model is None or bool(np.any(model.d_of("gains_w") != 0.0))
        self._ff_on = bool(cs.gains_feedforward and occupant_gain_w > 0 and has_ff_path)
        self._ff_gain = -float(occupant_gain_w)
        self._tu_ff: np.ndarray | None = np.zeros(cs.n_ctrl) if self._ff_on else None
        self._ff_slice = slice(-self._lo, -self._lo + cs.n_ctrl)
        self._gty = 2.0 * cs.lambda_y * g.T  # q = 2 λy Gᵀ (base − w)
        self._nb_traj = np.zeros((len(self.neighbours), cs.n_ctrl + 1))
        self.t_supply_prev_c = float("nan")
        self.qp_calls = 0
        self.qp_fallbacks = 0
        self.last_qp: object | None = None  # the last QpResult (tests read its duals)
        self._has_dy = self.limits.dy is not None
        self._nb_on = self.limits.e_nb.size > 0  # Tu has a neighbours' part (decoupling, neighbours)
        self._build_step()
        # the step's unconstrained solution (set by _solve): moves, plan, Tu without the neighbours
        self._w_sel = np.zeros(cs.n_pred)
        self._du = np.zeros(cs.n_ctrl)
        self._y_pred = np.zeros(cs.n_pred)
        self._t_own = np.zeros(cs.n_ctrl)
        self._own0 = 0.0
        self._dy_pred: np.ndarray | None = None
        self._nb0 = 0.0  # the neighbours' part of Tu(k), of the last phase
        self._shift = 0
        self.moves = np.zeros(cs.n_ctrl)  # the step's planned moves Δu_f (n_ctrl,), set by command

    @classmethod
    def from_scenario(
        cls,
        zone: str,
        scn: Scenario,
        settings: ControllerSettings | None = None,
        schedule: ZoneSchedule | None = None,
        *,
        net: ThermalNetwork | None = None,
    ) -> ZoneLogic:
        """The controller of ``zone`` in ``scn``; ``settings`` overrides the zone's own (``compare``),
        ``schedule`` the zone's profiles (default: the scenario's)."""
        zspec = scn.zones[scn.zone_index(zone)]
        cs = settings or zspec.controller
        local = local_model(net if net is not None else network_from_scenario(scn), zone)
        sched = schedule if schedule is not None else ZoneSchedule.of_zone(scn, zone)
        return cls(local, scn.dt_s, cs, sched, zspec.occupant_gain_w, scn.model_of(zone))

    def _build_step(self) -> None:
        """The product of the unconstrained step (see the class docstring): ``_z`` and ``_step``."""
        gpc, lim = self.gpc, self.limits
        n, n_c = self.n_pred, lim.n_c
        n_own = n + 2 + (n_c if self._tu_ff is not None else 0)  # [y | base | u | ff]
        n_z = n_own + n
        # z has a row per candidate with the shift search, else it is one vector (cheaper to fill)
        self._search = self._shifts.size > 1
        self._z = np.zeros((self._shifts.size, n_z)) if self._search else np.zeros(n_z)

        def ix(cols: int | slice) -> int | slice | tuple[slice, int | slice]:
            return (slice(None), cols) if self._search else cols

        self._ix_y, self._ix_base, self._ix_u = ix(0), ix(slice(1, n + 1)), ix(n + 1)
        self._ix_ff, self._ix_w = ix(slice(n + 2, n_own)), ix(slice(n_own, n_z))
        p_base = np.zeros((n, n_z))
        p_base[:, 1 : 1 + n] = np.eye(n)
        p_w = np.zeros((n, n_z))
        p_w[:, n_own:] = np.eye(n)
        own = np.zeros((n_c, n_z))
        own[:, :n_own] = lim.own_map[:, :n_own]
        self._step: dict[bool, np.ndarray] = {}
        for dist_mode, k_gain in ((False, gpc.k_normal), (True, gpc.k_dist)):
            du = k_gain @ (p_w - p_base)
            y = gpc.pred.g @ du + p_base
            rows = [du, y, lim.m @ du + own, own[:1]]
            if lim.dy is not None:  # Δŷ(k+1) = ŷ(k+1) − y(k), Δŷ(k+j) = ŷ(k+j) − ŷ(k+j−1)
                y_before = np.vstack([np.eye(1, n_z), y[:-1]])
                rows.append(y - y_before)
            self._step[dist_mode] = np.ascontiguousarray(np.vstack(rows).T)  # (n_z, n_out)
        self._s_du = slice(0, n_c)
        self._s_y = slice(n_c, n_c + n)
        # the candidates' scores (_choose): |[Δu | ŷ] − ref| @ weights, buffers reused every step
        self._score_ref = np.zeros(n_c + n)
        self._score_w = np.full(n_c + n, self.settings.delta_u)
        self._score_dev = np.zeros((self._shifts.size, n_c + n))
        self._s_t = slice(n_c + n, 2 * n_c + n)
        self._i_own0 = 2 * n_c + n
        self._s_dy = slice(2 * n_c + n + 1, 2 * n_c + 2 * n + 1)

    # ------------------------------------------------------------------------------------------
    def begin(
        self, k: int, t_s: float, t_room_c: float, t_nb_c: np.ndarray, t_out_forecast_c: np.ndarray
    ) -> None:
        """Take the plant's state of step k at time ``t_s`` (the schedules' time, docs/protocol.md);
        ``t_out_forecast_c`` holds T0(k … k+n_pred−1)."""
        t0 = time.perf_counter()
        self.k = k
        self._sp_win, self._occ_win = self.schedule.window(t_s, self._lo, self._hi)
        if self._tu_ff is not None:  # −q/g_flow, as (−gain · γ) / g_flow
            self._tu_ff = self._ff_gain * self._occ_win[self._ff_slice] * self._ff_per_w
        self.t_room_c = float(t_room_c)
        self.t_nb_c = np.asarray(t_nb_c, dtype=float)
        if not self._started:
            m = self.gpc.model
            v0 = float(t_out_forecast_c[0])
            # bumpless start: the input that holds the model at y in steady state, given the known
            # constant inputs (fixed-temperature surfaces; neighbours when not decoupled)
            c0 = self._known_input_per_step()
            u0 = (m.a.sum() * t_room_c - self._d_start * v0 - c0) / m.b.sum()
            self.gpc.reset(t_room_c, u0, v0)
            if self.arx is not None:  # the past as if the neighbours had been where they are
                self._past_y[:] = self.t_nb_c[:, None]
                self._past_delta[:] = self._delta_steady()
            self.t_supply_prev_c = self._t_supply_of(u0)
            self._started = True
        if self.arx is not None:  # δ's part in the measured past, then y_j(k) joins the past
            assert self._nb_past is not None
            self._nb_past = self.arx.past_vector(self._past_delta, self._past_y) @ self.arx.past_map
            if self._past_y.shape[1]:
                self._past_y[:, 1:] = self._past_y[:, :-1]
                self._past_y[:, 0] = self.t_nb_c
        self.gpc.prepare(self.t_room_c, t_out_forecast_c)
        self._busy_s = time.perf_counter() - t0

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
        """Re-enter a past step from the plant's history without solving (resync after a restart).

        ``v_applied`` is the input the zone's model saw at k (the command's ``v`` in every mode: with
        decoupling the virtual input, without it Tu minus any gains feed-forward);
        ``t_supply_c`` the supply air applied. Replaying steps 0 … k−1 in order rebuilds the
        controller state of an uninterrupted run.
        """
        self.begin(k, t_s, t_room_c, t_nb_c, t_out_forecast_c)
        self.gpc.commit(float(v_applied))
        if self.arx is not None:  # δ(k) = Tu − e_v v − e_y y − feed-forward (Tu = e_v v + e_y y + δ + ff)
            ff0 = float(self._tu_ff[0]) if self._tu_ff is not None else 0.0
            if t_supply_c is not None:
                a = self.arx
                self._push_delta(float(t_supply_c) - a.e_v * float(v_applied) - a.e_y * self.t_room_c - ff0)
            else:
                self._push_delta(self._delta_steady())
        if t_supply_c is not None:
            self.t_supply_prev_c = float(t_supply_c)

    # -- helpers -------------------------------------------------------------------------------
    def _t_supply_of(self, u: float) -> float:
        """Tu for input u at the start state, neighbours assumed steady (bumpless start only)."""
        if self.arx is not None:
            return self.arx.e_v * u + self.arx.e_y * self.t_room_c + self._delta_steady()
        if self.decoupler is None:
            return u
        return self.decoupler.t_supply(u, self.t_room_c, self.t_nb_c, self._nb_zero)

    def _known_input_per_step(self) -> float:
        """The constant heat input of the controller's model per step [K] (bumpless start)."""
        m = self.ident
        if m is None:
            return known_input_per_step(self.local, self.dt_s, self.t_nb_c, self.decoupler is not None)
        c0 = m.offset_c
        if self.arx is None:  # not decoupled: the neighbours' held temperatures enter too
            c0 += sum(
                float(m.coupling_of(z).sum()) * t for z, t in zip(self.neighbours, self.t_nb_c, strict=True)
            )
        return c0

    def _delta_steady(self) -> float:
        """δ with every neighbour held at its measured temperature: −Σ_j C_j(1) T_j / B(1)."""
        assert self.arx is not None
        return -float(self.arx.c.sum(axis=1) @ self.t_nb_c) / float(self.arx.b.sum())

    def _push_delta(self, delta: float) -> None:
        if self._past_delta.size:
            self._past_delta[1:] = self._past_delta[:-1]
            self._past_delta[0] = delta

    def _solve(self) -> None:
        """The unconstrained step of every candidate reference in one product (see the class docstring),
        and the choice among them by eq. 15 when the shift search is on."""
        g, z = self.gpc, self._z
        z[self._ix_y] = self.t_room_c
        z[self._ix_base] = g.base
        z[self._ix_u] = g.u_prev
        if self._tu_ff is not None:
            z[self._ix_ff] = self._tu_ff
        # the candidate references (n_cand + n_delay, n_pred), row s shifted by s; else (n_pred,)
        w = self._sp_win[self._cand_idx] if self._search else self._sp_win[self._w1]
        z[self._ix_w] = w
        out = z @ self._step[g.dist_mode]  # (n_out,), or (n_cand + n_delay, n_out)
        if self._search:
            s = self._choose(out, w)
            out, w = out[s], w[s]
            self._shift = self._shift_list[s]
        self._w_sel = w
        self._du = out[self._s_du]
        self._y_pred = out[self._s_y]
        self._t_own = out[self._s_t]
        self._own0 = float(out[self._i_own0])
        self._dy_pred = out[self._s_dy] if self._has_dy else None

    def _choose(self, out: np.ndarray, w: np.ndarray) -> int:
        """Eq. 15: the candidate (row of ``out`` and ``w``) of least J, scored against the true setpoint.

        J_s = δy Σ_j γ_j |ŷ_sj − w_j| + δy_unocc Σ_j (1 − γ_j) |ŷ_sj − w_j| + δu Σ_i |Δu_si|, as one
        product |[Δu_s | ŷ_s] − [0 | w]| @ [δu | δy γ + δy_unocc (1 − γ)] (Δu and ŷ are adjacent in
        ``out``; ``w`` is the unshifted reference, row 0)."""
        cs = self.settings
        n_c = self._s_du.stop
        self.y_cand = out[:, self._s_y].T  # the candidates' predictions (n_pred, n_cand + n_delay) (Fig. 5)
        ref, wt, dev = self._score_ref, self._score_w, self._score_dev
        ref[n_c:] = w[0]
        gam = self._occ_win[self._w1]
        np.multiply(gam, cs.delta_y, out=wt[n_c:])
        if cs.delta_y_unocc:
            wt[n_c:] += cs.delta_y_unocc * (1.0 - gam)
        np.subtract(out[:, : self._s_y.stop], ref, out=dev)
        np.abs(dev, out=dev)
        cost = (dev @ wt).tolist()
        # ties go to the first candidate (the smaller shift), also when equal references rounded apart
        # (the rows of one matrix product need not round alike)
        best = min(cost)
        tie = best + 1e-12 * (1.0 + abs(best))
        for i, c in enumerate(cost):
            if c <= tie:
                return i
        return 0  # not reached: best itself is within the tie

    def _y_c(self) -> np.ndarray | None:
        """y(k), ŷ(k+1 … k+n_pred) of the unconstrained moves, when the limits need them (else None)."""
        if not self.limits.level:
            return None
        return np.concatenate(((self.t_room_c,), self._y_pred))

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
        if get is not None and self.neighbours:  # the common case in one copy: every plan of one step
            ps = [get(z) for z in self.neighbours]
            k_p = [p.k if p is not None else None for p in ps]
            k0 = k_p[0]
            if k0 is not None and k0 <= k and k_p.count(k0) == len(k_p):  # no None either
                off = k - k0
                try:
                    preds = np.array([p.t_pred_c for p in ps if p is not None])  # (n_nb, n_pred)
                except ValueError:  # horizons of different lengths: one by one below
                    preds = np.zeros((0, 0))
                if preds.ndim == 2 and preds.shape[1] > off:
                    n_s = min(n_c, preds.shape[1] - off)
                    traj[:, 1 : 1 + n_s] = preds[:, off : off + n_s]
                    if n_s < n_c:  # shifted (or a shorter horizon): the last value held
                        traj[:, 1 + n_s :] = preds[:, -1:]
                    return len(ps) if off else 0
        for i, z in enumerate(self.neighbours):
            p = get(z) if get is not None else None
            if p is None:
                traj[i, 1:] = t_nb[i]
                stale += 1
                continue
            off = k - p.k
            pred = p.t_pred_c
            n_p = len(pred)
            if off == 0 and n_p >= n_c:  # this step's plan
                traj[i, 1:] = pred[:n_c]
                continue
            seg = pred[off : off + n_c]  # an earlier plan (or a shorter horizon): shifted, last value held
            n_s = len(seg)
            traj[i, 1 : 1 + n_s] = seg
            traj[i, 1 + n_s :] = pred[-1]
            stale += off != 0
        return stale

    def _tu_traj(self, nb_plans: Mapping[str, NeighbourPlan | None] | None) -> tuple[np.ndarray, int]:
        """Tu(k … k+n_c−1) (n_c,) of the unconstrained moves with these neighbour plans; the stale count."""
        stale = self._neighbour_traj(nb_plans)
        if not self._nb_on:
            return self._t_own, stale
        nb = self._nb_traj.ravel() @ self.limits.nb_map
        if self._nb_past is not None:
            nb += self._nb_past
        self._nb0 = float(nb[0])
        return self._t_own + nb, stale

    def _rhs(self) -> LimitRhs:
        """The limits' right-hand sides with the neighbours' trajectories last filled in."""
        g = self.gpc
        return self.limits.rhs(
            g.u_prev, self.t_supply_prev_c, self.t_room_c, g.base, self._nb_traj, self._tu_ff, self._nb_past
        )

    def limits_rhs(self, nb_plans: Mapping[str, NeighbourPlan | None] | None) -> tuple[LimitRhs, int]:
        """The step's limit right-hand sides with the given neighbour plans, and the stale count."""
        stale = self._neighbour_traj(nb_plans)
        return self._rhs(), stale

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

    # -- the two phases of a step --------------------------------------------------------------
    def plan(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> NeighbourPlan:
        """Step 2: solve with the neighbours' previous plans; return this zone's plan of step k."""
        t0 = time.perf_counter()
        self._solve()
        t, _ = self._tu_traj(nb_plans)
        if self.limits.admits(t, self.t_supply_prev_c, self._dy_pred, self._y_c()):  # the solver is skipped
            y_pred = self._y_pred
        else:
            x, _, _ = self.qp_for(self._rhs())
            y_pred = self.gpc.pred.g @ x + self.gpc.base
        plan = NeighbourPlan(self.k, self.t_room_c, y_pred)  # a fresh array each step: no copy needed
        self._busy_s += time.perf_counter() - t0
        return plan

    def command(self, nb_plans: Mapping[str, NeighbourPlan | None] | None = None) -> Command:
        """Step 3: limits from the neighbours' plans of step k, re-solve if needed, map v to Tu, commit."""
        t0 = time.perf_counter()
        lim, g = self.limits, self.gpc
        t, stale = self._tu_traj(nb_plans)
        dy = self._dy_pred
        y_c = self._y_c()
        if lim.admits(t, self.t_supply_prev_c, dy, y_c):  # the unconstrained moves meet every limit
            x, status, slack = self._du, "skipped", 0.0
            off0 = self._own0 + self._nb0 - lim.e_v * g.u_prev
        else:
            r = self._rhs()
            x, status, slack = self.qp_for(r)
            t, dy = lim.trajectories(x, r)
            y_c = lim.outputs(x, r) if lim.level else None
            off0 = r.off0
        self.moves = x  # Δu_f of the plan applied (the centralised MPC's bound test reads it)
        u = float(g.u_prev + x[0])
        v_min, v_max = lim.v_limits_at(off0, self.t_supply_prev_c)
        t_supply = lim.e_v * u + off0
        clamped = clamp_supply(
            t_supply, (lim.tu_min, lim.tu_max), self.t_room_c, (lim.tr_lo, lim.tr_hi),
            self.t_supply_prev_c, lim.dtu,
        )  # fmt: skip
        if clamped != t_supply:
            t_supply = clamped
            u = (t_supply - off0) / lim.e_v
        active = lim.active(t, self.t_supply_prev_c, dy, slack, y_c)
        g.commit(u)
        if self.arx is not None:
            self._push_delta(self._nb0 if self._nb_on else 0.0)  # δ(k): the neighbours' part of Tu(k)
        self.t_supply_prev_c = t_supply
        mode = "gpc-dist" if g.dist_mode else "gpc"
        if not self.decoupled:
            mode += "-nodec"
        return Command(
            run=NO_RUN,
            zone=self.zone,
            k=self.k,
            t_supply_c=float(t_supply),
            v=float(u),
            mode=mode,
            shift=int(self._shift),
            qp_status=status,
            v_min=float(v_min),
            v_max=float(v_max),
            active=int(active),
            stale=int(stale),
            compute_s=float(self._busy_s + time.perf_counter() - t0),
        )
