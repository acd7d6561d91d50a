"""Many zones' GPC steps as one batch: :class:`~zone_controller.zone.ZoneLogic`'s begin / plan / command
over stacked arrays, equal to the zones stepped one by one (bit for bit on this machine's numpy).

A step of one zone costs ~120 µs of CPU, mostly per numpy call and per Python frame (docs/performance.md,
"Scale"). :class:`ZoneBatch` steps Z zones of one shape (:func:`signature`: horizons, candidates, the
rows of the unconstrained product) with one numpy call per operation for all of them:

* ``begin``: the schedules' windows from one (Z, chunk) cache, the free responses ``base = P_hist @ hist``
  as one stacked product (Z, n_pred, n_hist) @ (Z, n_hist, 1), the eq. 11 detection by row;
* ``plan``: the unconstrained step of every candidate reference, ``out = z @ step`` as
  (Z, n_cand, n_z) @ (Z, n_z, n_out), the eq. 15 scores (Z, n_cand, n_c + n_pred) @ (Z, n_c + n_pred, 1),
  the neighbours' trajectories gathered from one table of plans (Z_g, n_nb, n_c + 1) and their part of
  Tu as (Z_g, 1, n_nb (n_c + 1)) @ (Z_g, n_nb (n_c + 1), n_c) per neighbour count, the skip test
  (``Limits.admits``) by row;
* ``command``: the same skip test with this step's plans, the supply air, its clamp
  (``limits.clamp_supply``), the active bits and the commit, by row.

Stacked ``matmul`` runs the same BLAS kernel per zone as the zone's own product (same shapes and
strides), so the results are the per-zone ones bit for bit (``tests/unit/test_batch.py`` checks every
built-in scenario in closed loop); the element-wise steps repeat the per-zone operations in the same
order. What is rare stays per zone, on the zone's own :class:`ZoneLogic`: a zone whose unconstrained
moves fail the skip test solves its QP there (``ZoneLogic.qp_for`` with the batch's state of the zone
written in; in the command phase its moves, trajectories and slack then rejoin the batch), plans of
mixed steps are filled by the zone's ``_neighbour_traj``, the first step (the bumpless start) is each
zone's ``begin``. Zones that do not fit a batch (PID, identified models, a shape of their own) are
stepped by :class:`BatchStepper` one by one as before. A zone host's zones keep their own state:
``ZoneBatch(own_state=False)`` reads it from each ZoneLogic, plans or commands them
(:meth:`ZoneBatch.plan_zones`, :meth:`ZoneBatch.command_zones`) and writes it back.

Bit-identity rests on OpenBLAS computing each zone's product the same way stacked or alone, which
holds for this machine's numpy 2.4 and OpenBLAS 0.3.31 (the tests assert it, besides ≤ 1e-12); a BLAS
that rounds a stacked product differently would still agree to rounding, until a discrete choice
(a tie of candidates, a skip test at its tolerance) flips.

Shapes: Z zones of the batch, n = n_pred, n_c = n_ctrl, S = n_cand + n_delay candidates, n_all zones of
the building (the rows of ``t_room_all_c`` and of a plan table).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from building.wire.messages import NO_RUN, Command
from zone_controller.controller import NeighbourPlan, ZoneController
from zone_controller.gpc import _DIST_EPS
from zone_controller.limits import (
    _TOL,
    ACTIVE_LATER,
    ACTIVE_OUTPUT_LEVEL,
    ACTIVE_OUTPUT_RATE,
    ACTIVE_RATE,
    ACTIVE_TU_MAX,
    ACTIVE_TU_MIN,
    ACTIVE_TU_ROOM,
)
from zone_controller.zone import ZoneLogic

__all__ = ["BatchStepper", "PlanTable", "ZoneBatch", "signature"]

INF = float("inf")
CHUNK_STEPS = 256  # schedule steps cached per zone (Z × chunk × 2 floats)


@dataclass(frozen=True, slots=True)
class PlanTable:
    """Every zone's plan of one step ``k``: ``t_pred_c`` (n_all, n_pred), rows in the building's order.

    ``k`` None: no plans at all (the first step's plan phase).
    """

    k: int | None
    t_pred_c: np.ndarray


_Plans = PlanTable | Mapping[str, NeighbourPlan | None] | list[Mapping[str, NeighbourPlan | None]] | None


def signature(zl: ZoneController, started_ok: bool = False) -> tuple[object, ...] | None:
    """The shape a zone's batch must share (None: the zone is not batchable: not a ZoneLogic, an
    identified model, a model with past moves in its history, already started unless ``started_ok``)."""
    if not isinstance(zl, ZoneLogic) or zl.arx is not None or zl.ident is not None:
        return None
    if zl._started and not started_ok:
        return None
    g = zl.gpc
    if g.du_hist.size or g.dv_hist.size:  # a model that remembers past moves (not a physical zone's)
        return None
    return (
        zl.n_pred,
        zl.limits.n_c,
        tuple(zl._shift_list),
        zl._lo,
        zl._hi,
        g.y_hist.size,
        g.du_hist.size,
        g.dv_hist.size,
        zl._z.shape,
        zl._step[False].shape,
        zl._has_dy,
        zl._tu_ff is not None,
        zl.dt_s,
    )


class _NbGroup:
    """The zones of a batch with n_nb neighbours (and one ``_nb_on``): their trajectories and map."""

    def __init__(self, rows: np.ndarray, nb_all: np.ndarray, nb_on: bool, maps: list[np.ndarray], n_c: int):
        self.rows = rows  # (Z_g,) rows of the batch
        self.nb_all = nb_all  # (Z_g, n_nb) the neighbours' rows in the building
        self.n_nb = nb_all.shape[1]
        self.nb_on = nb_on
        self.traj = np.zeros((rows.size, self.n_nb, n_c + 1))  # T(k), T̂(k+1 … k+n_c)
        self.nb_map = np.stack(maps) if nb_on else np.zeros((rows.size, 0, n_c))  # (Z_g, n_nb (n_c+1), n_c)
        self.t_nb_c = np.zeros((rows.size, self.n_nb))


class ZoneBatch:
    """Z :class:`ZoneLogic` zones of one :func:`signature`, stepped together (module docstring).

    Parameters
    ----------
    zones : sequence of ZoneLogic
        Not started yet, one signature. The batch takes their state over: their histories become
        views of the batch's, the rest is written into a zone only when it steps alone.
    index : (Z,) ints
        Each zone's row in the building's order (``t_room_all_c``, plan tables).
    nb_index : sequence of (n_nb,) ints
        Each zone's neighbours' rows, in its ``neighbours`` order.
    own_state : bool
        False: the zones keep their state (a zone host's nodes; started zones allowed); the batch
        only plans and commands them (:meth:`plan_zones`, :meth:`command_zones`: their state read
        before and written back after), ``index`` and ``nb_index`` then only give the shapes.
    """

    def __init__(
        self,
        zones: Sequence[ZoneLogic],
        index: Sequence[int],
        nb_index: Sequence[np.ndarray],
        *,
        own_state: bool = True,
    ) -> None:
        if not zones:
            raise ValueError("a zone batch needs at least one zone")
        sigs = {signature(z, started_ok=not own_state) for z in zones}
        if len(sigs) != 1 or None in sigs:
            raise ValueError("a zone batch needs zones of one signature (zone_controller.batch.signature)")
        self.zones = list(zones)
        self.names = [z.zone for z in zones]
        self.index = np.asarray(index, dtype=int)
        z0 = zones[0]
        nz = len(zones)
        n, n_c = z0.n_pred, z0.limits.n_c
        self.n, self.n_c, self.nz = n, n_c, nz
        g0 = z0.gpc
        self.n_y, self.n_u, self.n_v = g0.y_hist.size, g0.du_hist.size, g0.dv_hist.size
        # the histories: one (Z, n_hist) array, each zone's Gpc views its row
        self.hist = np.zeros((nz, g0._hist.size))
        for i, zl in enumerate(zones if own_state else ()):
            g = zl.gpc
            self.hist[i] = g._hist
            g._hist = self.hist[i]
            g.y_hist = g._hist[: self.n_y]
            g.du_hist = g._hist[self.n_y : self.n_y + self.n_u]
            g.dv_hist = g._hist[self.n_y + self.n_u :]
        self.p_hist = np.stack([zl.gpc._p_hist for zl in zones])  # (Z, n, n_hist)
        self.pred_v = np.stack([zl.gpc.pred.v for zl in zones])  # (Z, n, n)
        self.has_v = np.array([zl.gpc._has_v for zl in zones])
        self.thr = np.array([zl.gpc.tuning.dist_threshold for zl in zones])
        self.dcomp = np.array([zl.gpc.tuning.disturbance_comp for zl in zones])
        self.step_n = np.stack([zl._step[False] for zl in zones])  # (Z, n_z, n_out)
        self.step_d = np.stack([zl._step[True] for zl in zones])
        if own_state:  # the zones' own products become views of the stacks (one copy in memory)
            for i, zl in enumerate(zones):
                zl._step = {False: self.step_n[i], True: self.step_d[i]}
        self.u_prev = np.zeros(nz)
        self.v_prev = np.zeros(nz)
        self.v_now = np.zeros(nz)
        self.hold = np.zeros(nz, dtype=int)
        self.dist_seen = np.zeros(nz, dtype=bool)
        self.dist_mode = np.zeros(nz, dtype=bool)
        self.base = np.zeros((nz, n))
        self.dv = np.zeros((nz, n))
        self.t_room_c = np.zeros(nz)
        self.t_supply_prev_c = np.zeros(nz)
        self.k = -1
        self.started = False
        # schedules: the window j = lo … hi−1 of a step, from a (Z, chunk) cache of the grid's values
        self.lo, self.hi = z0._lo, z0._hi
        self.dt_s = z0.dt_s
        self.cand_idx = z0._cand_idx  # (S, n) columns of the window
        self.shifts = np.array(z0._shift_list, dtype=int)
        self.search = z0._search
        self.w1 = z0._w1
        self._cb, self._ce = 0, 0
        self._sp_chunk = np.zeros((nz, 0))
        self._occ_chunk = np.zeros((nz, 0))
        self.sp_win = np.zeros((nz, self.hi - self.lo))
        self.occ_win = np.zeros((nz, self.hi - self.lo))
        self.ff = z0._tu_ff is not None
        self.ff_slice = z0._ff_slice
        self.ff_gain = np.array([zl._ff_gain for zl in zones])
        self.ff_per_w = np.array([zl._ff_per_w for zl in zones])
        self.tu_ff = np.zeros((nz, n_c))
        # the unconstrained product's columns (ZoneLogic._build_step)
        self.n_z = z0._z.shape[-1]
        self.n_own = self.n_z - n
        self.s_du, self.s_y, self.s_t = z0._s_du, z0._s_y, z0._s_t
        self.i_own0, self.s_dy = z0._i_own0, z0._s_dy
        self.has_dy = z0._has_dy
        self.n_cand = self.shifts.size
        self.z = np.zeros((nz, self.n_cand, self.n_z))
        self.delta_u = np.array([zl.settings.delta_u for zl in zones])
        self.delta_y = np.array([zl.settings.delta_y for zl in zones])
        self.delta_y_unocc = np.array([zl.settings.delta_y_unocc for zl in zones])
        self.unocc_on = self.delta_y_unocc != 0
        # the limits, None as ±inf (every comparison with them is then false, as the test it replaces)
        lims = [zl.limits for zl in zones]
        self.e_v = np.array([lim.e_v for lim in lims])
        self.tu_min = np.array([lim.tu_min for lim in lims])
        self.tu_max = np.array([lim.tu_max for lim in lims])
        self.has_dtu = np.array([lim.dtu is not None for lim in lims])
        self.dtu = np.array([INF if lim.dtu is None else float(lim.dtu) for lim in lims])
        self.dy_max = np.array([INF if lim.dy is None else float(lim.dy) for lim in lims])
        self.tr_lo = np.array([-INF if lim.tr_lo is None else lim.tr_lo for lim in lims])
        self.tr_hi = np.array([INF if lim.tr_hi is None else lim.tr_hi for lim in lims])
        self.y_min = np.array([-INF if lim.y_min is None else float(lim.y_min) for lim in lims])
        self.y_max = np.array([INF if lim.y_max is None else float(lim.y_max) for lim in lims])
        self.dtr = np.array([lim.dtr for lim in lims])
        self.has_ylim = np.array([lim.y_min is not None or lim.y_max is not None for lim in lims])
        self.level = np.array([lim.level for lim in lims])
        self.mode_names = [
            ("gpc-dist" if d else "gpc") + ("" if zl.decoupled else "-nodec")
            for zl in zones
            for d in (False, True)
        ]
        # neighbour groups: one per (n_nb, nb_on)
        keyed: dict[tuple[int, bool], list[int]] = {}
        for i, zl in enumerate(zones):
            keyed.setdefault((len(zl.neighbours), zl._nb_on), []).append(i)
        nb_index = [np.asarray(a, dtype=int) for a in nb_index]
        self.groups = []
        self.stale = np.zeros(nz, dtype=int)
        for (m, on), rows in sorted(keyed.items()):
            r = np.array(rows, dtype=int)
            nb_all = np.array([nb_index[i] for i in rows], dtype=int).reshape(len(rows), m)
            maps = [zones[i].limits.nb_map for i in rows] if on else []
            self.groups.append(_NbGroup(r, nb_all, on, maps, n_c))
        self._pos = {
            int(i): (gr, j) for gr in self.groups for j, i in enumerate(gr.rows)
        }  # row: group, index
        self.nb_on = np.array([zl._nb_on for zl in zones])
        self.nb0 = np.zeros(nz)
        # the step's unconstrained solution
        self.out = np.zeros((nz, self.n_cand, z0._step[False].shape[1]))
        self.w_sel = np.zeros((nz, n))
        self.du = np.zeros((nz, n_c))
        self.y_pred = np.zeros((nz, n))
        self.t_own = np.zeros((nz, n_c))
        self.own0 = np.zeros(nz)
        self.dy_pred = np.zeros((nz, n))
        self.shift = np.zeros(nz, dtype=int)
        self.moves = np.zeros((nz, n_c))
        self.fallbacks = 0  # zone-phases stepped alone (QP, mixed plans)
        self._busy_s = 0.0

    # -- state exchange with the zones' own objects ---------------------------------------------
    def _push_qp(self, i: int) -> ZoneLogic:
        """Write what ``ZoneLogic.qp_for(ZoneLogic._rhs())`` reads of zone i into its ZoneLogic."""
        zl = self.zones[i]
        g = zl.gpc
        g.base = self.base[i]
        g.u_prev = float(self.u_prev[i])
        g.dist_mode = bool(self.dist_mode[i])
        zl.t_room_c = float(self.t_room_c[i])
        zl._tu_ff = self.tu_ff[i] if self.ff else None
        zl.t_supply_prev_c = float(self.t_supply_prev_c[i])
        zl._w_sel = self.w_sel[i]
        zl._du = self.du[i]
        gr, j = self._pos[i]
        zl._nb_traj[:] = gr.traj[j]
        return zl

    def _pull_started(self, i: int) -> None:
        """Read zone i's state after its own ``begin`` (the first step)."""
        zl = self.zones[i]
        g = zl.gpc
        self.u_prev[i], self.v_prev[i], self.v_now[i] = g.u_prev, g.v_prev, g._v_now
        self.hold[i], self.dist_seen[i], self.dist_mode[i] = g.hold, g.dist_seen, g.dist_mode
        self.base[i] = g.base
        self.dv[i] = g.dv_fut
        self.t_supply_prev_c[i] = zl.t_supply_prev_c

    # -- begin -----------------------------------------------------------------------------------
    def _windows(self, t_s: float) -> None:
        zl0 = self.zones[0]
        m = zl0.schedule.grid_step(t_s)
        if m is None:  # off the grid: each zone's own window (a few numpy calls each)
            for i, zl in enumerate(self.zones):
                self.sp_win[i], self.occ_win[i] = zl.schedule.window(t_s, self.lo, self.hi)
            return
        a, b = m + self.lo, m + self.hi
        if a < self._cb or b > self._ce:
            e = a + max(CHUNK_STEPS, self.hi - self.lo)
            t = np.arange(a, e, dtype=float) * self.dt_s  # as ZoneSchedule._fill
            sp = np.empty((self.nz, e - a))
            occ = np.empty((self.nz, e - a))
            for i, zl in enumerate(self.zones):
                sp[i], occ[i] = zl.schedule.sample(t)
            self._sp_chunk, self._occ_chunk, self._cb, self._ce = sp, occ, a, e
        j = a - self._cb
        self.sp_win = self._sp_chunk[:, j : j + self.hi - self.lo]
        self.occ_win = self._occ_chunk[:, j : j + self.hi - self.lo]

    def begin(self, k: int, t_s: float, t_room_all_c: np.ndarray, t_out_forecast_c: np.ndarray) -> None:
        """``ZoneLogic.begin`` of every zone: the plant's temperatures of all zones (n_all,), T0(k …)."""
        t0 = time.perf_counter()
        self.k = k
        t_all = np.asarray(t_room_all_c, dtype=float)
        t_room = t_all[self.index]
        for gr in self.groups:
            gr.t_nb_c = t_all[gr.nb_all]  # (Z_g, n_nb)
        self._windows(t_s)
        if self.ff:  # −q/g_flow, as (−gain · γ) / g_flow
            self.tu_ff = self.ff_gain[:, None] * self.occ_win[:, self.ff_slice] * self.ff_per_w[:, None]
        self.t_room_c = t_room
        if not self.started:  # the bumpless start: each zone's own begin, then its state
            for gr in self.groups:
                for j, i in enumerate(gr.rows):
                    self.zones[i].begin(k, t_s, float(t_room[i]), gr.t_nb_c[j], t_out_forecast_c)
                    self._pull_started(int(i))
            self.started = True
            self._busy_s = time.perf_counter() - t0
            return
        fc = np.asarray(t_out_forecast_c, dtype=float)
        n, ny, h = self.n, self.n_y, self.hist
        if ny > 1:
            h[:, 1:ny] = h[:, : ny - 1]
        h[:, 0] = t_room
        base = (self.p_hist @ h[:, :, None])[:, :, 0]  # s y_p + h Δu_p + w Δv_p, per zone
        v0 = float(fc[0])
        dv = np.empty((self.nz, n))
        dv[:, 0] = v0 - self.v_prev
        dv[:, 1:] = fc[1:n] - fc[: n - 1]
        hi, lo = dv.max(axis=1), dv.min(axis=1)
        moving = self.has_v & ((hi > _DIST_EPS) | (lo < -_DIST_EPS))
        self.dist_seen = moving & ((hi > self.thr) | (lo < -self.thr))
        mv = np.flatnonzero(moving)
        if mv.size == self.nz:
            base += (self.pred_v @ dv[:, :, None])[:, :, 0]
        elif mv.size:
            base[mv] += (self.pred_v[mv] @ dv[mv][:, :, None])[:, :, 0]
        self.v_now = np.full(self.nz, v0)
        self.dist_mode = self.dcomp & (self.dist_seen | (self.hold > 0))
        self.base, self.dv = base, dv
        self._busy_s = time.perf_counter() - t0

    # -- the neighbours' trajectories and Tu -------------------------------------------------------
    def _traj(self, plans: _Plans) -> None:
        """Fill every group's T(k), T̂(k+1 … k+n_c) and the stale counts (``ZoneLogic._neighbour_traj``);
        ``plans`` a table, one mapping for all zones, or one mapping per zone (a list)."""
        n_c, k = self.n_c, self.k
        table = plans if isinstance(plans, PlanTable) else None
        if plans is None or (table is not None and table.k is None):
            for gr in self.groups:
                gr.traj[:, :, 0] = gr.t_nb_c
                gr.traj[:, :, 1:] = gr.t_nb_c[:, :, None]
                self.stale[gr.rows] = gr.n_nb
            return
        if table is not None and table.k is not None:
            off = k - table.k
            n_p = table.t_pred_c.shape[1]
            if 0 <= off < n_p:
                n_s = min(n_c, n_p - off)
                for gr in self.groups:
                    gr.traj[:, :, 0] = gr.t_nb_c
                    gr.traj[:, :, 1 : 1 + n_s] = table.t_pred_c[gr.nb_all, off : off + n_s]
                    if n_s < n_c:
                        gr.traj[:, :, 1 + n_s :] = table.t_pred_c[gr.nb_all, -1:]
                    self.stale[gr.rows] = gr.n_nb if off else 0
                return
            raise ValueError(f"plan table of step {table.k} for step {k}")
        assert isinstance(plans, (Mapping, list))
        for gr in self.groups:  # plans of mixed steps: each zone's own
            for j, i in enumerate(gr.rows):
                zl = self.zones[i]
                zl.k = k
                zl.t_nb_c = gr.t_nb_c[j].copy()
                self.stale[i] = zl._neighbour_traj(plans[i] if isinstance(plans, list) else plans)
                gr.traj[j] = zl._nb_traj
                self.fallbacks += 1

    def _tu(self) -> np.ndarray:
        """Tu(k … k+n_c−1) (Z, n_c) of the unconstrained moves with the trajectories last filled."""
        t = self.t_own.copy()
        for gr in self.groups:
            if not gr.nb_on or gr.n_nb == 0:
                continue
            nb = (gr.traj.reshape(gr.rows.size, 1, -1) @ gr.nb_map)[:, 0, :]
            self.nb0[gr.rows] = nb[:, 0]
            t[gr.rows] = self.t_own[gr.rows] + nb
        return t

    def _y_c(self) -> np.ndarray:
        """y(k), ŷ(k+1 … k+n) (Z, n+1) of the unconstrained moves."""
        return np.concatenate((self.t_room_c[:, None], self.y_pred), axis=1)

    def _admits(self, t: np.ndarray) -> np.ndarray:
        """``Limits.admits`` by row (Z,) bool, for Tu (Z, n_c) and the unconstrained Δŷ, ŷ."""
        t_lo, t_hi = t.min(axis=1), t.max(axis=1)
        bad = (t_lo < self.tu_min - _TOL) | (t_hi > self.tu_max + _TOL)
        bad |= np.abs(t[:, 0] - self.t_supply_prev_c) > self.dtu + _TOL
        if self.n_c > 1:
            bad |= np.abs(t[:, 1:] - t[:, :-1]).max(axis=1) > self.dtu + _TOL
        if self.has_dy:
            bad |= np.abs(self.dy_pred).max(axis=1) > self.dy_max + _TOL
        if self.level.any():
            y_c = self._y_c()
            d = t - y_c[:, : self.n_c]
            bad |= (d.max(axis=1) > self.tr_hi + _TOL) | (d.min(axis=1) < self.tr_lo - _TOL)
            y1 = y_c[:, 1:]
            bad |= (y1.max(axis=1) > self.y_max + _TOL) | (y1.min(axis=1) < self.y_min - _TOL)
        ok: np.ndarray = ~bad
        return ok

    # -- plan ------------------------------------------------------------------------------------
    def plan(self, plans: _Plans) -> np.ndarray:
        """Every zone's plan of step k (Z, n), from the neighbours' plans of k−1 (``ZoneLogic.plan``).

        A fresh array each step (the plans handed out are its rows)."""
        t0 = time.perf_counter()
        nz, n, z = self.nz, self.n, self.z
        z[:, :, 0] = self.t_room_c[:, None]
        z[:, :, 1 : n + 1] = self.base[:, None, :]
        z[:, :, n + 1] = self.u_prev[:, None]
        if self.ff:
            z[:, :, n + 2 : self.n_own] = self.tu_ff[:, None, :]
        w = self.sp_win[:, self.cand_idx] if self.search else self.sp_win[:, None, self.w1]  # (Z, S, n)
        z[:, :, self.n_own :] = w
        dm = self.dist_mode
        if not dm.any():
            out = z @ self.step_n
        elif dm.all():
            out = z @ self.step_d
        else:
            out = np.empty((nz, self.n_cand, self.step_n.shape[2]))
            nm, dd = np.flatnonzero(~dm), np.flatnonzero(dm)
            out[nm] = z[nm] @ self.step_n[nm]
            out[dd] = z[dd] @ self.step_d[dd]
        self.out = out
        rows = np.arange(nz)
        if self.search:
            s = self._choose(out, w)
            sel, self.w_sel = out[rows, s], w[rows, s]
            self.shift = self.shifts[s]
        else:
            sel, self.w_sel = out[:, 0], w[:, 0]
        self.du = sel[:, self.s_du]
        self.y_pred = sel[:, self.s_y]
        self.t_own = sel[:, self.s_t]
        self.own0 = sel[:, self.i_own0]
        if self.has_dy:
            self.dy_pred = sel[:, self.s_dy]
        self._traj(plans)
        ok = self._admits(self._tu())
        y_plan = self.y_pred.copy()
        busy = time.perf_counter() - t0
        for i in np.flatnonzero(~ok).tolist():  # the QP, in the zone's own object
            t1 = time.perf_counter()
            zl = self._push_qp(i)
            x, _, _ = zl.qp_for(zl._rhs())
            y_plan[i] = zl.gpc.pred.g @ x + zl.gpc.base
            self.fallbacks += 1
            busy += time.perf_counter() - t1
        self._busy_s += busy
        return y_plan

    def _choose(self, out: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Eq. 15 by row (``ZoneLogic._choose``): the chosen candidate of each zone (Z,) ints."""
        n_c = self.s_du.stop
        m = self.s_y.stop
        ref = np.zeros((self.nz, m))
        ref[:, n_c:] = w[:, 0]
        gam = self.occ_win[:, self.w1]
        wt = np.empty((self.nz, m))
        wt[:, :n_c] = self.delta_u[:, None]
        wt[:, n_c:] = gam * self.delta_y[:, None]
        if self.unocc_on.any():
            u = np.flatnonzero(self.unocc_on)
            wt[u, n_c:] += self.delta_y_unocc[u, None] * (1.0 - gam[u])
        dev = np.abs(out[:, :, :m] - ref[:, None, :])
        cost = (dev @ wt[:, :, None])[:, :, 0]  # (Z, S)
        best = cost.min(axis=1)
        tie = best + 1e-12 * (1.0 + np.abs(best))
        first: np.ndarray = np.argmax(cost <= tie[:, None], axis=1)  # ties: the smaller shift
        return first

    def y_cand(self, i: int) -> np.ndarray | None:
        """Zone i's candidates' predictions (n, S) of the last plan (``ZoneLogic.y_cand``)."""
        return self.out[i][:, self.s_y].T if self.search else None

    def _read_step(self, zones: Sequence[ZoneLogic]) -> None:
        """The step's state both phases read from zones that keep their own (``plan_zones``,
        ``command_zones``): the zones, k, the rooms, the free responses, the last moves and supply
        air, the feed-forward and the neighbours' temperatures by group."""
        self.zones = list(zones)
        self.k = zones[0].k
        self.t_room_c = np.array([zl.t_room_c for zl in zones])
        self.base = np.stack([zl.gpc.base for zl in zones])
        self.u_prev = np.array([zl.gpc.u_prev for zl in zones])
        self.dist_mode = np.array([zl.gpc.dist_mode for zl in zones])
        self.t_supply_prev_c = np.array([zl.t_supply_prev_c for zl in zones])
        if self.ff:
            self.tu_ff = np.stack([zl._tu_ff for zl in zones if zl._tu_ff is not None])
        for gr in self.groups:
            gr.t_nb_c = np.array([zones[i].t_nb_c for i in gr.rows], dtype=float).reshape(
                gr.rows.size, gr.n_nb
            )

    def plan_zones(
        self, zones: Sequence[ZoneLogic], nb_plans: list[Mapping[str, NeighbourPlan | None]]
    ) -> list[NeighbourPlan]:
        """``ZoneLogic.plan`` of zones that keep their own state (``own_state=False``; each begun
        already): their step's state read, the batch's plan, the unconstrained solution written back
        as each zone's own ``plan`` leaves it (its ``command`` follows as if it had planned alone).

        ``zones``: the zones of the batch in its order (the same zones, possibly new objects);
        ``nb_plans``: each one's neighbour plans."""
        t0 = time.perf_counter()
        self._read_step(zones)
        self.sp_win = np.stack([zl._sp_win for zl in zones])
        self.occ_win = np.stack([zl._occ_win for zl in zones])
        self._busy_s = 0.0
        y_plan = self.plan(nb_plans)
        share = (time.perf_counter() - t0) / self.nz
        t_room = self.t_room_c.tolist()
        own0, shift, nb0 = self.own0.tolist(), self.shift.tolist(), self.nb0.tolist()
        out: list[NeighbourPlan] = []
        for i, zl in enumerate(zones):
            zl._w_sel = self.w_sel[i]
            zl._du = self.du[i]
            zl._y_pred = self.y_pred[i]
            zl._t_own = self.t_own[i]
            zl._own0 = own0[i]
            zl._dy_pred = self.dy_pred[i] if self.has_dy else None
            zl._shift = shift[i]
            if self.search:
                zl.y_cand = self.out[i][:, self.s_y].T
            if zl._nb_on:
                zl._nb0 = nb0[i]
            gr, j = self._pos[i]
            zl._nb_traj[:] = gr.traj[j]
            zl._busy_s += share
            out.append(NeighbourPlan(self.k, t_room[i], y_plan[i]))
        return out

    def command_zones(
        self, zones: Sequence[ZoneLogic], nb_plans: list[Mapping[str, NeighbourPlan | None]]
    ) -> list[Command]:
        """``ZoneLogic.command`` of zones that keep their own state (``own_state=False``; each planned
        already): their step's state read, the batch's command, the commit written back as each
        zone's own ``command`` leaves it. ``zones`` and ``nb_plans`` as for :meth:`plan_zones`."""
        self._read_step(zones)
        gs = [zl.gpc for zl in zones]
        self.v_now = np.array([g._v_now for g in gs])
        self.hold = np.array([g.hold for g in gs])
        self.dist_seen = np.array([g.dist_seen for g in gs])
        self.du = np.stack([zl._du for zl in zones])
        self.w_sel = np.stack([zl._w_sel for zl in zones])
        self.y_pred = np.stack([zl._y_pred for zl in zones])
        self.t_own = np.stack([zl._t_own for zl in zones])
        self.own0 = np.array([zl._own0 for zl in zones])
        if self.has_dy:
            self.dy_pred = np.stack([zl._dy_pred for zl in zones if zl._dy_pred is not None])
        self.shift = np.array([zl._shift for zl in zones])
        self.nb0 = np.array([zl._nb0 for zl in zones])
        self._busy_s = float(sum(zl._busy_s for zl in zones))
        cmds = self.command(nb_plans)
        u, hold, tsp, nb0 = (
            self.u_prev.tolist(),
            self.hold.tolist(),
            self.t_supply_prev_c.tolist(),
            self.nb0.tolist(),
        )
        for i, zl in enumerate(zones):  # Gpc.commit and the rest of ZoneLogic.command's state
            g = zl.gpc
            g.u_prev = u[i]
            g.v_prev = g._v_now
            g.hold = hold[i]
            zl.t_supply_prev_c = tsp[i]
            zl.moves = self.moves[i]
            if zl._nb_on:
                zl._nb0 = nb0[i]
        return cmds

    # -- command ---------------------------------------------------------------------------------
    def command(self, plans: _Plans) -> list[Command]:
        """Every zone's command of step k (``ZoneLogic.command``), from the neighbours' plans of k.

        A zone whose unconstrained moves fail the skip test solves its QP in its own object
        (``ZoneLogic.qp_for`` with its state written in); its moves, trajectories and slack then join
        the others' for the supply air, the clamp, the active bits and the commit."""
        t0 = time.perf_counter()
        self._traj(plans)
        t = self._tu()
        ok = self._admits(t)
        nz = self.nz
        e_v, tsp, u_prev = self.e_v, self.t_supply_prev_c, self.u_prev
        off0 = self.own0 + self.nb0 - e_v * u_prev  # the skipped zones'; a QP zone's from its rhs
        x = self.du
        y_act = self.y_pred  # ŷ(k+1 …) (Z, n) of the moves applied (for the level bits)
        dy_act = self.dy_pred
        slack = np.zeros(nz)
        status: dict[int, str] = {}
        bad = np.flatnonzero(~ok).tolist()
        if bad:
            x, y_act, dy_act, t = x.copy(), y_act.copy(), dy_act.copy(), t.copy()
        for i in bad:  # the QP, in the zone's own object (as ZoneLogic.command)
            zl = self._push_qp(i)
            lim = zl.limits
            r = zl._rhs()
            x_i, status[i], slack[i] = zl.qp_for(r)
            t_i, dy_i = lim.trajectories(x_i, r)
            x[i], t[i], off0[i] = x_i, t_i, r.off0
            if dy_i is not None:
                dy_act[i] = dy_i
            if lim.level:
                y_act[i] = lim.outputs(x_i, r)[1:]
            self.fallbacks += 1
        u = u_prev + x[:, 0]
        v_min = (self.tu_min - off0) / e_v
        v_max = (self.tu_max - off0) / e_v
        dt = self.has_dtu
        v_min = np.where(dt, np.maximum(v_min, (tsp - self.dtu - off0) / e_v), v_min)
        v_max = np.where(dt, np.minimum(v_max, (tsp + self.dtu - off0) / e_v), v_max)
        t_supply = e_v * u + off0
        clamped = self._clamp(t_supply)
        moved = clamped != t_supply
        t_supply = np.where(moved, clamped, t_supply)
        u = np.where(moved, (t_supply - off0) / e_v, u)
        active = self._active(t, dy_act, y_act, slack)
        # the commit (Gpc.commit; the batch's models keep no past moves, :func:`signature`)
        self.hold = np.where(self.dist_seen, self.n, np.where(self.hold > 0, self.hold - 1, self.hold))
        self.u_prev = u
        self.v_prev = self.v_now
        self.t_supply_prev_c = t_supply
        self.moves = x.copy()
        busy = time.perf_counter() - t0
        share = self._busy_s / nz + busy / nz
        k = self.k
        names, modes = self.names, self.mode_names
        dm = self.dist_mode.tolist()
        tsl, ul, vl, vh = t_supply.tolist(), u.tolist(), v_min.tolist(), v_max.tolist()
        act, st, sh = active.tolist(), self.stale.tolist(), self.shift.tolist()
        return [
            Command(
                NO_RUN,
                names[i],
                k,
                tsl[i],
                ul[i],
                modes[2 * i + dm[i]],
                sh[i],
                status.get(i, "skipped"),
                vl[i],
                vh[i],
                act[i],
                st[i],
                share,
            )
            for i in range(nz)
        ]

    def _clamp(self, t_supply: np.ndarray) -> np.ndarray:
        """``limits.clamp_supply`` by row (the ±inf of absent limits leave lo and hi as they are)."""
        lo, hi = self.tu_min, self.tu_max
        tr = self.t_room_c
        lo = np.maximum(lo, np.minimum(tr + self.tr_lo, hi))
        hi = np.minimum(hi, np.maximum(tr + self.tr_hi, lo))
        tsp = self.t_supply_prev_c
        lo = np.where(self.has_dtu, np.maximum(lo, np.minimum(tsp - self.dtu, hi)), lo)
        hi = np.where(self.has_dtu, np.minimum(hi, np.maximum(tsp + self.dtu, lo)), hi)
        out: np.ndarray = np.minimum(np.maximum(t_supply, lo), hi)
        return out

    def _active(self, t: np.ndarray, dy: np.ndarray, y1: np.ndarray, slack: np.ndarray) -> np.ndarray:
        """``Limits.active`` by row (Z,) ints: Tu (Z, n_c), Δŷ (Z, n; with an output-rate limit), ŷ(k+1 …)
        (Z, n) of the moves applied, the QP's σ (Z,; 0 where skipped)."""
        tol = 10 * _TOL
        lo = t - self.tu_min[:, None] <= tol
        hi = self.tu_max[:, None] - t <= tol
        bits = np.where(lo[:, 0], ACTIVE_TU_MIN, 0) | np.where(hi[:, 0], ACTIVE_TU_MAX, 0)
        later = lo[:, 1:].any(axis=1) | hi[:, 1:].any(axis=1)
        d = np.empty_like(t)
        d[:, 0] = t[:, 0] - self.t_supply_prev_c
        d[:, 1:] = t[:, 1:] - t[:, :-1]
        bind = self.dtu[:, None] - np.abs(d) <= tol
        bits |= np.where(bind[:, 0], ACTIVE_RATE, 0)
        later |= bind[:, 1:].any(axis=1)
        if self.dtr.any():
            y_c = np.concatenate((self.t_room_c[:, None], y1[:, : self.n_c - 1]), axis=1)
            d = t - y_c
            bind = (self.tr_hi[:, None] - d <= tol) | (d - self.tr_lo[:, None] <= tol)
            bind &= self.dtr[:, None]
            bits |= np.where(bind[:, 0], ACTIVE_TU_ROOM, 0)
            later |= bind[:, 1:].any(axis=1)
        bits |= np.where(later, ACTIVE_LATER, 0)
        relaxed = slack > _TOL
        if self.has_dy:
            rate = relaxed | (np.abs(dy).max(axis=1) >= self.dy_max - tol)
            bits |= np.where(rate, ACTIVE_OUTPUT_RATE, 0)
        if self.has_ylim.any():
            lvl = (y1.max(axis=1) >= self.y_max - tol) | (y1.min(axis=1) <= self.y_min + tol)
            if not self.has_dy:
                lvl |= relaxed
            bits |= np.where(self.has_ylim & lvl, ACTIVE_OUTPUT_LEVEL, 0)
        out: np.ndarray = bits
        return out


class BatchStepper:
    """The zones of a building stepped as batches where they fit, one by one where they do not.

    ``zones`` in the building's order (``names``); zones of one :func:`signature` form a
    :class:`ZoneBatch` when there are at least ``min_batch`` of them. Drives them as
    ``orchestrator.simulate`` drives each zone: ``begin``, ``plan`` (a dict of plans by zone),
    ``command`` (a dict of commands by zone).
    """

    def __init__(self, zones: Sequence[ZoneController], names: Sequence[str], min_batch: int = 2) -> None:
        self.names = list(names)
        idx = {z: i for i, z in enumerate(self.names)}
        self.zones = list(zones)
        self.nb_idx = [np.array([idx[n] for n in zl.neighbours], dtype=int) for zl in zones]
        by_sig: dict[tuple[object, ...], list[int]] = {}
        self.solo: list[int] = []
        for i, zl in enumerate(zones):
            s = signature(zl)
            if s is None:
                self.solo.append(i)
            else:
                by_sig.setdefault(s, []).append(i)
        self.batches: list[ZoneBatch] = []
        for members in by_sig.values():
            if len(members) < min_batch:
                self.solo.extend(members)
                continue
            zs = [zones[i] for i in members]
            assert all(isinstance(z, ZoneLogic) for z in zs)
            self.batches.append(
                ZoneBatch(
                    [z for z in zs if isinstance(z, ZoneLogic)], members, [self.nb_idx[i] for i in members]
                )
            )
        self.solo.sort()
        self.n_pred = {zl.n_pred for zl in zones}
        self._of: dict[str, tuple[ZoneBatch, int]] = {
            b.names[i]: (b, i) for b in self.batches for i in range(b.nz)
        }
        self._table: PlanTable | None = None  # the plans last handed out, as a table …
        self._last: dict[str, NeighbourPlan] | None = None  # … and as the dict plan() returned
        self._t_room: np.ndarray = np.zeros(len(self.names))

    def begin(self, k: int, t_s: float, t_room_all_c: np.ndarray, t_out_forecast_c: np.ndarray) -> None:
        t_room = np.asarray(t_room_all_c, dtype=float)
        self._t_room = t_room
        for b in self.batches:
            b.begin(k, t_s, t_room, t_out_forecast_c)
        for i in self.solo:
            self.zones[i].begin(k, t_s, t_room[i], t_room[self.nb_idx[i]], t_out_forecast_c)

    def _plans(
        self, k: int, out: dict[int, np.ndarray], solo: dict[str, NeighbourPlan]
    ) -> tuple[dict[str, NeighbourPlan], PlanTable | None]:
        plans: dict[str, NeighbourPlan] = {}
        t_room = self._t_room.tolist()
        for bi, b in enumerate(self.batches):
            y = out[bi]
            for i, z in enumerate(b.names):
                plans[z] = NeighbourPlan(k, t_room[b.index[i]], y[i])
        plans.update(solo)
        ordered = {z: plans[z] for z in self.names}
        table = None
        if len(self.n_pred) == 1 and all(p.k == k for p in solo.values()):
            preds = np.empty((len(self.names), next(iter(self.n_pred))))
            for bi, b in enumerate(self.batches):
                preds[b.index] = out[bi]
            for z, p in solo.items():
                preds[self.names.index(z)] = p.t_pred_c
            table = PlanTable(k, preds)
        return ordered, table

    def plan(self, plans_prev: Mapping[str, NeighbourPlan | None]) -> dict[str, NeighbourPlan]:
        """Every zone's plan of step k from the plans of k−1 (as ``ZoneLogic.plan``)."""
        arg: PlanTable | Mapping[str, NeighbourPlan | None] = plans_prev
        if self._table is not None and plans_prev is self._last:
            arg = self._table
        elif all(plans_prev.get(z) is None for z in self.names):
            arg = PlanTable(None, np.zeros((0, 0)))
        k = self.batches[0].k if self.batches else -1
        out = {bi: b.plan(arg) for bi, b in enumerate(self.batches)}
        solo = {self.zones[i].zone: self.zones[i].plan(plans_prev) for i in self.solo}
        if solo:
            k = next(iter(solo.values())).k
        plans, self._table = self._plans(k, out, solo)
        self._last = plans
        return plans

    def command(self, plans: Mapping[str, NeighbourPlan | None]) -> dict[str, Command]:
        """Every zone's command of step k from the plans of k (as ``ZoneLogic.command``)."""
        arg: PlanTable | Mapping[str, NeighbourPlan | None] = plans
        if self._table is not None and plans is self._last:
            arg = self._table
        cmds: dict[str, Command] = {}
        for b in self.batches:
            for c in b.command(arg):
                cmds[c.zone] = c
        for i in self.solo:
            zl = self.zones[i]
            cmds[zl.zone] = zl.command(plans)
        return {z: cmds[z] for z in self.names}

    def y_cand(self, zone: str) -> np.ndarray | None:
        """A zone's candidates' predictions (n_pred, S) of the last plan (``ZoneLogic.y_cand``)."""
        hit = self._of.get(zone)
        if hit is not None:
            return hit[0].y_cand(hit[1])
        zl = self.zones[self.names.index(zone)]
        cand = getattr(zl, "y_cand", None)
        return cand if isinstance(cand, np.ndarray) else None
