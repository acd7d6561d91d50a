"""The joint N-zone predictor of the centralised MPC on identified (ARX) zone models.

Each zone i has its model (``building.scenario.zone_model``, any order, delay nk, the D terms of the
outdoor temperature, the coupling polynomials C_ij on its neighbours' outputs, lag 0 included):

    y_i(k+1) = −Σ_{l≥1} a_il y_i(k+1−l) + Σ_{m≥0} b̃_im u_i(k−m) + Σ_l d_il T0(k−l)
               + Σ_j Σ_{l≥0} c_ijl y_j(k+1−l) + offset_i + r_i

with b̃_i B_i delayed by nk_i (b̃_i,nk+l = b_il), u_i the model's input (the supply air minus the gains
feed-forward, which cancels the scheduled occupant gains as the zone's GPC cancels them, so neither
appears in the model) and r_i the held one-step residual (offset-free: the integral action of GPC).
The coupling terms couple the zones' outputs: the lag-0 terms make one step a small linear system.

The zones' inputs are parametrised as the decoupled GPC parametrises them
(``zone_controller.decoupling.ArxDecoupler``): u_i = e_v,i v_i + e_y,i y_i + δ_i with

    δ_i(k) = −(1/b_i0) [ Σ_{l≥1} b_il δ_i(k−l) + Σ_j Σ_l c_ijl y_j(k+1−l) ]

(zones with decoupling; the others δ = 0, e_v = 1, e_y = 0) where the zone's GPC takes y_j(k+1…) from
its neighbours' plans and the central MPC from the joint prediction. One step, unknowns y(k+1) and δ(k):

    (I − C0 + B̃0 C0/b0) y(k+1) = known_y + B̃0 (e_v v(k) + e_y y(k) + known_δ),
    δ(k) = known_δ − (C0/b0) y(k+1)

(B̃0 = diag(b̃_i0), C0 the lag-0 coupling matrix; for a decoupled zone with nk = 0 its row of the
matrix is the identity row: the decoupling cancels the lag-0 coupling exactly).

The prediction is affine in the past, the v trajectory, the outdoor forecast and r: :meth:`JointArx.rollout`
runs the recursion, the centralised MPC takes its linear part from impulses (once) and its free response
per step.

Shapes: zone index in scenario order; trajectories (n_steps, n).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from building.scenario.thermal import LocalModel
from building.scenario.zone_model import ZoneModel, model_from_arrays
from zone_controller.decoupling import _zoh_gains, make_arx_decoupler

__all__ = ["ArxHistory", "JointArx", "physical_arx"]


def physical_arx(local: LocalModel, dt_s: float) -> ZoneModel:
    """The first-order ARX model of a zone's sampled physics (neighbours linear inside a step, the
    decoupler's assumption, ``zone_controller.decoupling``): a = [1, −φ], b = [γ g_flow/C],
    d_out = [γ g_fac/C], d_gains = [γ/C], c_j = [γ₁ g_j/C, (γ − γ₁) g_j/C], offset = γ q_bnd/C."""
    alpha = local.g_loss_w_per_k / local.c_j_per_k
    phi, gam, gam1 = _zoh_gains(alpha, dt_s)
    c = local.c_j_per_k
    coupling = {
        z: np.array([gam1 * g / c, (gam - gam1) * g / c])
        for z, g in zip(local.neighbours, np.asarray(local.g_neighbour_w_per_k, dtype=float), strict=True)
        if g > 0
    }
    return model_from_arrays(
        local.zone,
        dt_s,
        np.array([1.0, -phi]),
        np.array([gam * local.g_flow_w_per_k / c]),
        d={"t_out_c": np.array([gam * local.g_facade_w_per_k / c]), "gains_w": np.array([gam / c])},
        coupling=coupling,
        offset_c=gam * local.q_boundary_w / c,
    )


@dataclass
class ArxHistory:
    """The past the recursion needs, newest last, each h columns (h = :attr:`JointArx.h`): y (n, h) up
    to y(k), u and δ (n, h) and T0 (h,) up to step k−1 (between closing step k and the next
    measurement, u, δ and T0 run to step k: :meth:`add_step` then :meth:`add_y`)."""

    y: np.ndarray
    u: np.ndarray
    delta: np.ndarray
    t0: np.ndarray

    def add_step(self, u_k: np.ndarray, delta_k: np.ndarray, t0_k: float) -> None:
        """Step k closed with the model input u(k), δ(k) and T0(k) (n,)."""
        self.u = np.concatenate([self.u[:, 1:], u_k[:, None]], axis=1)
        self.delta = np.concatenate([self.delta[:, 1:], delta_k[:, None]], axis=1)
        self.t0 = np.concatenate([self.t0[1:], [float(t0_k)]])

    def add_y(self, y_k: np.ndarray) -> None:
        """The measurement y(k+1) (n,) after step k closed."""
        self.y = np.concatenate([self.y[:, 1:], y_k[:, None]], axis=1)


class JointArx:
    """The joint predictor of n zones' ARX models (module docstring).

    Parameters
    ----------
    models : the zones' models, in zone order (names ``zones``)
    zones : tuple of str
    decouple : (n,) bool   the zones whose input has the decoupling term δ (the zone's ``decoupling``)
    n_ctrl : int           the control horizon (the GPC's decoupler horizon)
    tc_s, kc : per zone    the pole assignment of a first-order model (``make_arx_decoupler``)
    """

    def __init__(
        self,
        models: Sequence[ZoneModel],
        zones: Sequence[str],
        decouple: Sequence[bool],
        n_ctrl: int,
        tc_s: Sequence[float | None],
        kc: Sequence[float],
    ) -> None:
        n = len(models)
        self.n = n
        self.zones = tuple(zones)
        idx = {z: i for i, z in enumerate(zones)}
        la = max(m.na for m in models)
        lb = max(m.nk + len(m.b) for m in models)
        ld = max(len(m.d_of("t_out_c")) for m in models)
        lc = max([len(c) for m in models for _, c in m.coupling] + [1])
        lbd = max(len(m.b) for m in models)
        self.la, self.lb, self.ld, self.lc = la, lb, ld, lc
        self.h = max(la, lb, ld, lc, lbd, 1)
        a = np.zeros((n, la))
        bt = np.zeros((n, lb))
        d = np.zeros((n, ld))
        c = np.zeros((n, n, lc))
        bd = np.zeros((n, lbd))  # b_il / b_i0, l ≥ 1 (δ's own recursion), decoupled zones
        cd = np.zeros((n, n, lc))  # c_ijl / b_i0, decoupled zones
        self.ev, self.ey = np.ones(n), np.zeros(n)
        self.offset = np.array([m.offset_c for m in models])
        self.dec = np.array(decouple, dtype=bool)
        for i, m in enumerate(models):
            a[i, : m.na] = m.a[1:]
            bt[i, m.nk : m.nk + len(m.b)] = m.b
            dm = m.d_of("t_out_c")
            d[i, : dm.size] = dm
            for z, cz in m.coupling:
                if z not in idx:
                    raise ValueError(f"zone {m.zone}: the model couples to {z!r}, not a zone of the scenario")
                c[i, idx[z], : len(cz)] = cz
            if self.dec[i]:
                arx = make_arx_decoupler(m, m.neighbours, n_ctrl, tc_s[i], kc[i])
                self.ev[i], self.ey[i] = arx.e_v, arx.e_y
                b0 = m.b[0]
                bd[i, 1 : len(m.b)] = np.array(m.b[1:]) / b0
                cd[i] = c[i] / b0
        self.a, self.bt, self.d, self.c, self.bd, self.cd = a, bt, d, c, bd, cd
        b0t = np.diag(bt[:, 0])
        self.b0t = bt[:, 0]
        self.m_y = np.eye(n) - c[:, :, 0] + b0t @ cd[:, :, 0]
        self.m_y_inv = np.linalg.inv(self.m_y)
        self.m_c_inv = np.linalg.inv(np.eye(n) - c[:, :, 0])  # a step with u given (no δ unknown)
        self.has_t_out = np.any(d != 0.0, axis=1)

    # -- one step ------------------------------------------------------------------------------
    def _known(
        self, y: np.ndarray, u: np.ndarray, dl: np.ndarray, t0: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(known_y, known_δ) (n,) of the step predicting y(k+1) from buffers whose last column is
        y(k) (y) and u(k−1), δ(k−1), T0(k) (u, δ, t0; u and δ one column short of y's time)."""
        la, lb, ld, lc = self.la, self.lb, self.ld, self.lc
        ky = -np.einsum("il,il->i", self.a, y[:, ::-1][:, :la])
        if lb > 1:
            ky += np.einsum("il,il->i", self.bt[:, 1:], u[:, ::-1][:, : lb - 1])
        ky += self.d @ t0[::-1][:ld]
        kd = np.zeros(self.n)
        if lc > 1:
            yl = y[:, ::-1][:, : lc - 1]  # y(k), y(k−1), … = lags 1 …
            ky += np.einsum("ijl,jl->i", self.c[:, :, 1:], yl)
            kd -= np.einsum("ijl,jl->i", self.cd[:, :, 1:], yl)
        if self.bd.shape[1] > 1:
            kd -= np.einsum("il,il->i", self.bd[:, 1:], dl[:, ::-1][:, : self.bd.shape[1] - 1])
        ky += self.offset + r
        return ky, kd

    def initial(self, y0: np.ndarray, t0: float) -> tuple[ArxHistory, np.ndarray]:
        """The steady past holding ``y0`` (n,) at outdoor ``t0`` with no residual (the bumpless start)
        and the v (n,) that holds it."""
        h = self.h
        a1 = 1.0 + self.a.sum(axis=1)
        c1 = self.c.sum(axis=2)
        u = (a1 * y0 - self.d.sum(axis=1) * t0 - c1 @ y0 - self.offset) / self.bt.sum(axis=1)
        b1 = 1.0 + self.bd.sum(axis=1)
        delta = np.where(self.dec, -(self.cd.sum(axis=2) @ y0) / b1, 0.0)
        v = (u - self.ey * y0 - delta) / self.ev
        hist = ArxHistory(
            y=np.tile(y0[:, None], (1, h)),
            u=np.tile(u[:, None], (1, h)),
            delta=np.tile(delta[:, None], (1, h)),
            t0=np.full(h, float(t0)),
        )
        return hist, v

    def residual(self, hist: ArxHistory, y_meas: np.ndarray) -> np.ndarray:
        """r(k+1) (n,): y(k+1) measured minus its one-step prediction from ``hist`` after step k closed
        (y up to y(k); u, δ, T0 up to step k), the lag-0 coupling on the measured y_j(k+1)."""
        ky, _ = self._known(hist.y, hist.u[:, :-1], hist.delta[:, :-1], hist.t0, np.zeros(self.n))
        pred = ky + self.bt[:, 0] * hist.u[:, -1] + self.c[:, :, 0] @ y_meas
        r: np.ndarray = y_meas - pred
        return r

    def close(
        self, hist: ArxHistory, u_k: np.ndarray, t0_k: float, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step k with the model input u(k) (n,) given: (v(k), δ(k), ŷ(k+1)) of the parametrisation
        (``hist``: y up to y(k), the rest up to k−1)."""
        t0 = np.concatenate([hist.t0, [t0_k]])
        ky, kd = self._known(hist.y, hist.u, hist.delta, t0, r)
        y1 = self.m_c_inv @ (ky + self.b0t * u_k)
        delta = np.where(self.dec, kd - self.cd[:, :, 0] @ y1, 0.0)
        v = (u_k - self.ey * hist.y[:, -1] - delta) / self.ev
        return v, delta, y1

    def rollout(
        self, hist: ArxHistory, v: np.ndarray, t0_fc: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The recursion from ``hist`` (y up to y(k), the rest up to k−1) with v(k … k+N−1) (N, n),
        T0(k … k+N−1) (N,) and the residual r (n,) held: (y(k+1 … k+N), u(k … k+N−1), δ(k … k+N−1)),
        each (N, n)."""
        n_steps = v.shape[0]
        h = self.h
        y = np.concatenate([hist.y, np.zeros((self.n, n_steps))], axis=1)
        u = np.concatenate([hist.u, np.zeros((self.n, n_steps))], axis=1)
        dl = np.concatenate([hist.delta, np.zeros((self.n, n_steps))], axis=1)
        t0 = np.concatenate([hist.t0, np.asarray(t0_fc, dtype=float)])
        for j in range(n_steps):
            # buffers up to y(k+j) (column h−1+j), u/δ up to k+j−1, T0 up to k+j
            ky, kd = self._known(y[:, : h + j], u[:, : h + j], dl[:, : h + j], t0[: h + j + 1], r)
            u_kn = self.ev * v[j] + self.ey * y[:, h - 1 + j] + np.where(self.dec, kd, 0.0)
            y1 = self.m_y_inv @ (ky + self.b0t * u_kn)
            dk = np.where(self.dec, kd - self.cd[:, :, 0] @ y1, 0.0)
            y[:, h + j] = y1
            dl[:, h + j] = dk
            u[:, h + j] = u_kn - np.where(self.dec, kd, 0.0) + dk
        return y[:, h:].T.copy(), u[:, h:].T.copy(), dl[:, h:].T.copy()
