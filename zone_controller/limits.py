"""Constraints of the GPC step (paper eq. 16–17) as linear inequalities in the moves x = Δu_f.

Over the control horizon j = 0 … n_c−1 the supply-air temperature is, through the decoupling law,

    Tu(k+j) = e_v v(k+j) + e_y ŷ(k+j) + Σ_n e_n T̂_n(k+j) + Σ_n f_n ΔT̂_n(k+j)
            = (M x)_j + c_j,      M = e_v L + e_y G_sh,   c = e_v u(k−1) + e_y y_sh + nb_off

with L the lower-triangular ones (v(k+j) = u(k−1) + Σ_{m≤j} x_m), G_sh the prediction rows shifted by
one (ŷ(k) = y(k) is measured, ŷ(k+j) = (G x + base)_{j−1}), and nb_off the neighbours' part built from
their published predicted trajectories. Without decoupling e_v = 1, e_y = 0 and there are no
neighbours: Tu = u. So a supply-air limit is a limit on v that moves with the own prediction (linear in
x) and the neighbours' predictions — what the controllers exchange.

Hard (input) rows: Tu_min ≤ Tu ≤ Tu_max, |Tu(k+j) − Tu(k+j−1)| ≤ ΔTu_max (Tu(k−1) = the last
applied) and |Tu(k+j) − ŷ(k+j)| ≤ (Tu − T)_max (the paper's "maximal difference between room
temperature and temperature of incoming air"; ŷ(k) = y(k)), j = 0 … n_c−1; the air handler's mode
makes the last one-sided or tightens it: heating only Tu(k+j) − ŷ(k+j) ≥ 0 (the supply air never
colder than the room: no cooling), cooling only ≤ 0. Soft (output) rows:
|ŷ(k+j) − ŷ(k+j−1)| ≤ Δy_max + σ and T_min − σ ≤ ŷ(k+j) ≤ T_max + σ, j = 1 … n_pred (one slack σ).

The matrices depend only on the zone's own model and are built once; each step builds the right-hand
sides. Shapes are in each docstring.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ACTIVE_LATER",
    "ACTIVE_OUTPUT_LEVEL",
    "ACTIVE_OUTPUT_RATE",
    "ACTIVE_RATE",
    "ACTIVE_TU_MAX",
    "ACTIVE_TU_MIN",
    "ACTIVE_TU_ROOM",
    "LimitRhs",
    "Limits",
    "clamp_supply",
]

INF = float("inf")


def clamp_supply(
    t_supply_c: float,
    box_c: tuple[float, float],
    t_room_c: float,
    room_k: tuple[float | None, float | None],
    t_supply_prev_c: float,
    dtu_c: float | None,
) -> float:
    """The applied supply temperature within the hard limits, exactly (a solver's tolerance must not
    reach the actuator). Should they conflict: the box ``[Tu_min, Tu_max]`` wins over the air handler's
    ``Tu − T(k)`` limits ``room_k`` (a heating-only unit cannot blow air colder than the room), and both
    over the rate limit ``|Tu − Tu_prev| <= dtu_c``. Shared by the zones' GPC and the centralised MPC."""
    lo, hi = box_c
    if room_k[0] is not None:
        lo = max(lo, min(t_room_c + room_k[0], hi))
    if room_k[1] is not None:
        hi = min(hi, max(t_room_c + room_k[1], lo))
    if dtu_c is not None:
        lo = max(lo, min(t_supply_prev_c - dtu_c, hi))
        hi = min(hi, max(t_supply_prev_c + dtu_c, lo))
    return min(max(t_supply_c, lo), hi)


ACTIVE_TU_MIN = 1  # supply air at its minimum at the applied step
ACTIVE_TU_MAX = 2  # supply air at its maximum at the applied step
ACTIVE_RATE = 4  # |ΔTu| limit binding at the applied step
ACTIVE_OUTPUT_RATE = 8  # soft output-rate limit binding (or relaxed) somewhere in the horizon
ACTIVE_LATER = 16  # a hard limit binds later in the horizon
ACTIVE_TU_ROOM = 32  # |Tu − T| limit binding at the applied step
ACTIVE_OUTPUT_LEVEL = 64  # soft output level bound binding (or relaxed) somewhere in the horizon

_TOL = 1e-7  # [K] slack for "satisfies the limit" (skip test) and "binding" (active bits)


class LimitRhs:
    """The per-step data of the limits: Tu = M x + c with c (n_c,), plus what the rate rows need.

    A plain slotted class (built twice per step on the hot path).
    """

    __slots__ = ("base", "c", "off0", "t_supply_prev_c", "y")

    def __init__(
        self, c: np.ndarray, y: float, base: np.ndarray, t_supply_prev_c: float, off0: float
    ) -> None:
        self.c = c
        self.y = y  # y(k)
        self.base = base  # (n_pred,) free response + known disturbance
        self.t_supply_prev_c = t_supply_prev_c  # Tu(k−1)
        self.off0 = off0  # Tu(k) = e_v v(k) + off0: the v-independent part at the applied step


class Limits:
    """Constraint rows of one zone's QP.

    Parameters
    ----------
    g : (n_pred, n_ctrl) ndarray     prediction matrix G
    e_v, e_y : float                 decoupling coefficients (1, 0 without decoupling)
    e_nb, f_nb : (n_nb,) ndarray     neighbours' coefficients (empty without decoupling)
    t_supply_min_c, t_supply_max_c : float
    dt_supply_max_c : float or None  |ΔTu| per step
    dt_room_max_c : float or None    |Δy| per step (soft)
    dt_supply_room_max_c : float or None   |Tu − T| (hard)
    hvac_mode : str                  "both"; "heating": Tu − T ≥ 0 (hard); "cooling": Tu − T ≤ 0
    t_room_min_c, t_room_max_c : float or None   output level bounds (soft)
    nb_map : (n_nb (n_c+1), n_c) ndarray, optional
        the neighbours' part of c as a map of their flattened trajectories, given directly (the
        generalised decoupling of an identified model, ``decoupling.ArxDecoupler``); default: built
        from e_nb and f_nb
    """

    def __init__(
        self,
        g: np.ndarray,
        e_v: float,
        e_y: float,
        e_nb: np.ndarray,
        f_nb: np.ndarray,
        t_supply_min_c: float,
        t_supply_max_c: float,
        dt_supply_max_c: float | None = None,
        dt_room_max_c: float | None = None,
        dt_supply_room_max_c: float | None = None,
        t_room_min_c: float | None = None,
        t_room_max_c: float | None = None,
        *,
        nb_map: np.ndarray | None = None,
        hvac_mode: str = "both",
    ) -> None:
        n_pred, n_c = g.shape
        self.n_c, self.n_pred = n_c, n_pred
        self.e_v, self.e_y = float(e_v), float(e_y)
        self.e_nb = np.asarray(e_nb, dtype=float)
        self.f_nb = np.asarray(f_nb, dtype=float)
        self.tu_min, self.tu_max = float(t_supply_min_c), float(t_supply_max_c)
        self.dtu = dt_supply_max_c
        self.dy = dt_room_max_c
        # Tu − ŷ within [tr_lo, tr_hi] over the control horizon (None: no limit on that side)
        self.tr_lo: float | None = None if dt_supply_room_max_c is None else -float(dt_supply_room_max_c)
        self.tr_hi: float | None = None if dt_supply_room_max_c is None else float(dt_supply_room_max_c)
        if hvac_mode == "heating":
            self.tr_lo = 0.0
        elif hvac_mode == "cooling":
            self.tr_hi = 0.0
        elif hvac_mode != "both":
            raise ValueError(f"hvac_mode must be 'both', 'heating' or 'cooling', got {hvac_mode!r}")
        self.dtr = self.tr_lo is not None or self.tr_hi is not None  # any row on Tu − ŷ
        self.y_min, self.y_max = t_room_min_c, t_room_max_c
        self.has_soft = self.dy is not None or self.y_min is not None or self.y_max is not None
        lower = np.tril(np.ones((n_c, n_c)))
        g_sh = np.zeros((n_c, n_c))
        g_sh[1:] = g[: n_c - 1]
        self.m = self.e_v * lower + self.e_y * g_sh  # Tu = M x + c   (n_c, n_c)
        diff_c = np.eye(n_c) - np.eye(n_c, k=-1)
        self.dm = diff_c @ self.m  # ΔTu = DM x + (D c − Tu_prev e0)
        self.tr = self.m - g_sh  # Tu − ŷ over the control horizon = TR x + (c − [y, base_0 … base_{n_c−2}])
        rows = [self.m, -self.m]
        if self.dtu is not None:
            rows += [self.dm, -self.dm]
        if self.tr_hi is not None:
            rows.append(self.tr)
        if self.tr_lo is not None:
            rows.append(-self.tr)
        self.a_hard = np.vstack(rows)
        soft = []
        if self.dy is not None:
            diff_y = np.eye(n_pred) - np.eye(n_pred, k=-1)
            self.dg = diff_y @ g  # Δŷ = DG x + (D base − y e0)
            soft += [self.dg, -self.dg]
        else:
            self.dg = np.zeros((0, n_c))
        self.g = g
        if self.y_max is not None:
            soft.append(g)
        if self.y_min is not None:
            soft.append(-g)
        self.a_soft = np.vstack(soft) if soft else np.zeros((0, n_c))
        # the neighbours' part of c as one product with their flattened trajectories (n_nb (n_c+1),):
        # c_j += (e_n − f_n) T̂_n(k+j) + f_n T̂_n(k+j+1)
        n_nb = self.e_nb.size
        if nb_map is not None:
            self.nb_map = np.asarray(nb_map, dtype=float).reshape(n_nb * (n_c + 1), n_c)
        else:
            built = np.zeros((n_nb, n_c + 1, n_c))
            for i in range(n_nb):
                built[i, np.arange(n_c), np.arange(n_c)] = self.e_nb[i] - self.f_nb[i]
                built[i, np.arange(1, n_c + 1), np.arange(n_c)] += self.f_nb[i]
            self.nb_map = built.reshape(n_nb * (n_c + 1), n_c)  # (n_nb (n_c+1), n_c)
        # the part of c that does not depend on the moves nor the neighbours, as one map (n_c, n_pred + 2 +
        # n_c) over [y(k) | base (n_pred) | u(k−1) | Tu feed-forward (n_c)]: e_y ŷ(k … k+n_c−1) + e_v u(k−1)
        # + ff, with ŷ(k) = y(k) measured and ŷ(k+j) = base_{j−1} (the moves' part of ŷ is in M)
        own_map = np.zeros((n_c, n_pred + 2 + n_c))
        own_map[np.arange(n_c), np.arange(n_c)] = self.e_y
        own_map[:, 1 + n_pred] = self.e_v
        own_map[:, 2 + n_pred :] = np.eye(n_c)
        self.own_map = own_map
        self._range_of: np.ndarray | None = None  # the Tu trajectory admits() tested last …
        self._range = (0.0, 0.0)  # … and its min and max (active() of the same trajectory reuses them)

    def rhs(
        self,
        u_prev: float,
        t_supply_prev_c: float,
        y: float,
        base: np.ndarray,
        t_nb_traj_c: np.ndarray,
        tu_ff_c: np.ndarray | None = None,
        nb_extra_c: np.ndarray | None = None,
    ) -> LimitRhs:
        """The step's data.

        Parameters
        ----------
        u_prev : float                 u(k−1) (v with decoupling)
        t_supply_prev_c : float        Tu(k−1) actually applied
        y : float                      y(k)
        base : (n_pred,) ndarray       free response + known disturbance effect
        t_nb_traj_c : (n_nb, n_c+1)    neighbours' T(k), T̂(k+1), …, T̂(k+n_c)
        tu_ff_c : (n_c,) ndarray       feed-forward added to Tu (scheduled gains), optional
        nb_extra_c : (n_c,) ndarray    the neighbours' part from the measured past (identified models)
        """
        c = self.own_part(u_prev, y, base, tu_ff_c)
        if self.e_nb.size:  # Σ e_n T̂_n(k+j) + f_n (T̂_n(k+j+1) − T̂_n(k+j))
            c += t_nb_traj_c.ravel() @ self.nb_map
        if nb_extra_c is not None:
            c += nb_extra_c
        return LimitRhs(
            c=c, y=y, base=base, t_supply_prev_c=t_supply_prev_c, off0=float(c[0]) - self.e_v * u_prev
        )

    def own_part(
        self, u_prev: float, y: float, base: np.ndarray, tu_ff_c: np.ndarray | None = None
    ) -> np.ndarray:
        """The part of c (n_c,) that does not depend on the neighbours: e_v u(k−1) + e_y ŷ + feed-forward
        (``own_map`` applied; a new array)."""
        n_pred = self.n_pred
        c = self.own_map[:, : n_pred + 2] @ np.concatenate(((y,), base, (u_prev,)))
        if tu_ff_c is not None:
            c += tu_ff_c[: self.n_c]
        return c

    def b_hard(self, r: LimitRhs) -> np.ndarray:
        """Right-hand side of A_hard x ≤ b_hard (rows: Tu max, Tu min, ΔTu max, −ΔTu max, Tu − T ≤ hi,
        −(Tu − T) ≤ −lo)."""
        c = r.c
        parts = [self.tu_max - c, c - self.tu_min]
        if self.dtu is not None:
            d = np.empty(self.n_c)
            d[0] = c[0] - r.t_supply_prev_c
            d[1:] = c[1:] - c[:-1]
            parts += [self.dtu - d, self.dtu + d]
        if self.dtr:
            d = c - self._y_ctrl(r)
            if self.tr_hi is not None:
                parts.append(self.tr_hi - d)
            if self.tr_lo is not None:
                parts.append(d - self.tr_lo)
        return np.concatenate(parts)

    def _y_ctrl(self, r: LimitRhs) -> np.ndarray:
        """The moves-free part of ŷ(k … k+n_c−1): y(k), base_0 … base_{n_c−2} (n_c,)."""
        y = np.empty(self.n_c)
        y[0] = r.y
        y[1:] = r.base[: self.n_c - 1]
        return y

    def _dbase(self, r: LimitRhs) -> np.ndarray:
        d = np.empty(self.n_pred)
        d[0] = r.base[0] - r.y
        d[1:] = r.base[1:] - r.base[:-1]
        return d

    def b_soft(self, r: LimitRhs) -> np.ndarray:
        """Right-hand side of A_soft x − σ ≤ b_soft (rows: Δŷ ≤ Δy_max, −Δŷ ≤ Δy_max, ŷ ≤ T_max,
        −ŷ ≤ −T_min)."""
        parts = []
        if self.dy is not None:
            d = self._dbase(r)
            parts += [self.dy - d, self.dy + d]
        if self.y_max is not None:
            parts.append(self.y_max - r.base)
        if self.y_min is not None:
            parts.append(r.base - self.y_min)
        return np.concatenate(parts) if parts else np.zeros(0)

    def trajectories(self, x: np.ndarray, r: LimitRhs) -> tuple[np.ndarray, np.ndarray | None]:
        """Tu(k … k+n_c−1) (n_c,) and, with an output-rate limit, Δŷ(k+1 … k+n_pred) (n_pred,) for the
        moves x (else None): what :meth:`admits` and :meth:`active` test."""
        dy = self.dg @ x + self._dbase(r) if self.dy is not None else None
        return self.m @ x + r.c, dy

    @property
    def level(self) -> bool:
        """Rows on the output itself (|Tu − T|, T_min, T_max): the skip test needs ŷ."""
        return self.dtr or self.y_min is not None or self.y_max is not None

    def outputs(self, x: np.ndarray, r: LimitRhs) -> np.ndarray:
        """y(k), ŷ(k+1 … k+n_pred) (n_pred+1,) for the moves x."""
        return np.concatenate(((r.y,), self.g @ x + r.base))

    def feasible(self, x: np.ndarray, r: LimitRhs) -> bool:
        """Does the move sequence x (n_c,) satisfy every hard and soft limit (within _TOL)?"""
        t, dy = self.trajectories(x, r)
        return self.admits(t, r.t_supply_prev_c, dy, self.outputs(x, r) if self.level else None)

    def admits(
        self,
        t_c: np.ndarray,
        t_supply_prev_c: float,
        dy_c: np.ndarray | None,
        y_c: np.ndarray | None = None,
    ) -> bool:
        """Do the supply air Tu(k … k+n_c−1) (n_c,), the output steps Δŷ (n_pred,; None without an
        output-rate limit) and the outputs y(k), ŷ(k+1 …) (n_pred+1,; needed when :attr:`level`) meet
        every hard and soft limit (within _TOL)? The skip test of a step."""
        tl = t_c.tolist()  # min/max of a short list are cheaper in Python than numpy reductions
        t_lo, t_hi = min(tl), max(tl)
        self._range_of, self._range = t_c, (t_lo, t_hi)
        if t_lo < self.tu_min - _TOL or t_hi > self.tu_max + _TOL:
            return False
        if self.dtu is not None:
            if abs(tl[0] - t_supply_prev_c) > self.dtu + _TOL:
                return False
            if np.abs(t_c[1:] - t_c[:-1]).max(initial=0.0) > self.dtu + _TOL:
                return False
        if self.dy is not None:
            assert dy_c is not None
            if np.abs(dy_c).max() > self.dy + _TOL:
                return False
        if self.level:
            assert y_c is not None
            if self.dtr:
                d = t_c - y_c[: self.n_c]
                if self.tr_hi is not None and d.max() > self.tr_hi + _TOL:
                    return False
                if self.tr_lo is not None and d.min() < self.tr_lo - _TOL:
                    return False
            if self.y_max is not None and y_c[1:].max() > self.y_max + _TOL:
                return False
            if self.y_min is not None and y_c[1:].min() < self.y_min - _TOL:
                return False
        return True

    def v_limits(self, r: LimitRhs, t_supply_prev_c: float) -> tuple[float, float]:
        """The range of v(k) the hard limits allow at the applied step (box ∩ rate)."""
        return self.v_limits_at(r.off0, t_supply_prev_c)

    def v_limits_at(self, off0: float, t_supply_prev_c: float) -> tuple[float, float]:
        """``v_limits`` from the v-independent part of Tu(k) alone (``LimitRhs.off0``)."""
        lo = (self.tu_min - off0) / self.e_v
        hi = (self.tu_max - off0) / self.e_v
        if self.dtu is not None:
            lo = max(lo, (t_supply_prev_c - self.dtu - off0) / self.e_v)
            hi = min(hi, (t_supply_prev_c + self.dtu - off0) / self.e_v)
        return lo, hi

    def active(
        self,
        t_c: np.ndarray,
        t_supply_prev_c: float,
        dy_c: np.ndarray | None,
        slack: float = 0.0,
        y_c: np.ndarray | None = None,
    ) -> int:
        """Bitmask of binding limits (ACTIVE_*) for the applied trajectories: Tu (n_c,) and Δŷ (n_pred,;
        None without an output-rate limit), as :meth:`trajectories` gives them, and the outputs
        (n_pred+1,; with :attr:`level`); ``slack`` the QP's σ."""
        tol = 10 * _TOL
        if t_c is self._range_of:  # the trajectory admits() just tested
            t_lo, t_hi = self._range
        else:
            tl = t_c.tolist()  # min/max of a short list are cheaper in Python than numpy reductions
            t_lo, t_hi = min(tl), max(tl)
        if (
            self.dtu is None
            and not self.has_soft
            and not self.dtr
            and t_lo > self.tu_min + tol
            and t_hi < self.tu_max - tol
        ):
            return 0  # the common case: nothing near a limit
        lo = t_c - self.tu_min <= tol
        hi = self.tu_max - t_c <= tol
        bits = (ACTIVE_TU_MIN if lo[0] else 0) | (ACTIVE_TU_MAX if hi[0] else 0)
        later = bool(lo[1:].any() or hi[1:].any())
        if self.dtu is not None:
            d = np.empty(self.n_c)
            d[0] = t_c[0] - t_supply_prev_c
            d[1:] = t_c[1:] - t_c[:-1]
            bind = self.dtu - np.abs(d) <= tol
            if bind[0]:
                bits |= ACTIVE_RATE
            later = later or bool(bind[1:].any())
        if self.dtr and y_c is not None:
            d = t_c - y_c[: self.n_c]
            bind = np.zeros(self.n_c, dtype=bool)
            if self.tr_hi is not None:
                bind |= self.tr_hi - d <= tol
            if self.tr_lo is not None:
                bind |= d - self.tr_lo <= tol
            if bind[0]:
                bits |= ACTIVE_TU_ROOM
            later = later or bool(bind[1:].any())
        if later:
            bits |= ACTIVE_LATER
        if self.dy is not None:
            assert dy_c is not None
            if slack > _TOL or np.max(np.abs(dy_c)) >= self.dy - tol:
                bits |= ACTIVE_OUTPUT_RATE
        if (self.y_min is not None or self.y_max is not None) and y_c is not None:
            hi_b = self.y_max is not None and y_c[1:].max() >= self.y_max - tol
            lo_b = self.y_min is not None and y_c[1:].min() <= self.y_min + tol
            if hi_b or lo_b or (slack > _TOL and self.dy is None):
                bits |= ACTIVE_OUTPUT_LEVEL
        return bits
