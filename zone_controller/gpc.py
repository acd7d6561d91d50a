"""Generalized Predictive Control of one zone: CARIMA model with a measured disturbance (eq. 6–8, 11).

Numpy only: no Zenoh, no clock. One control step is:

1. ``prepare(y, v_forecast)``: take the new measurement y(k) and the disturbance forecast
   v(k) … v(k+n_pred−1); build the free response plus the known disturbance effect (``base``), and
   decide the eq. 11 mode (Λu = 0 while a future disturbance increment is in the horizon and for n_pred
   steps after the last one).
2. the unconstrained receding-horizon law of eq. 8, Δu_f = K (w − base) with
   K = (GᵀΛyG + Λu)⁻¹GᵀΛy (``k_normal``, or ``k_dist`` with Λu = 0 in the eq. 11 mode
   ``dist_mode``), and the predicted trajectory ŷ = G Δu_f + base (``zone.ZoneLogic`` evaluates it
   for all its candidate references in one product, together with the rows of its limits);
3. ``commit(u)``: the input actually applied at k (after any clipping) enters the past.

Shapes: trajectories over the horizon are (n_pred,); move sequences (n_ctrl,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zone_controller.carima import Carima, Prediction, prediction_matrices

__all__ = ["Gpc", "GpcTuning", "gain_matrix"]

_DIST_EPS = 1e-9  # a disturbance increment smaller than this is "no disturbance" (eq. 11 detection)


@dataclass(frozen=True, slots=True)
class GpcTuning:
    """Horizons and weights; the defaults are the paper's (N1 = 1, N2 = 20, Nu = 20, λy = 50, λu = 80)."""

    n_pred: int = 20
    n_ctrl: int = 20
    lambda_y: float = 50.0
    lambda_u: float = 80.0
    disturbance_comp: bool = True
    dist_threshold: float = 1e-9  # |Δv| above which a future increment counts as a disturbance (eq. 11)

    def __post_init__(self) -> None:
        if not 1 <= self.n_ctrl <= self.n_pred:
            raise ValueError(f"need 1 <= n_ctrl <= n_pred, got n_ctrl={self.n_ctrl}, n_pred={self.n_pred}")
        if self.lambda_y <= 0 or self.lambda_u < 0:
            raise ValueError(f"need lambda_y > 0 and lambda_u >= 0, got {self.lambda_y}, {self.lambda_u}")


def gain_matrix(g: np.ndarray, lambda_y: float, lambda_u: float) -> np.ndarray:
    """K = (GᵀΛyG + Λu)⁻¹ GᵀΛy (n_ctrl, n_pred); with λu = 0 the least-squares inverse of G."""
    if lambda_u == 0.0:
        return np.linalg.pinv(g)
    hess = lambda_y * g.T @ g + lambda_u * np.eye(g.shape[1])
    return np.linalg.solve(hess, lambda_y * g.T)


class Gpc:
    """Unconstrained GPC with disturbance compensation; see the module docstring for the call order."""

    def __init__(self, model: Carima, tuning: GpcTuning | None = None) -> None:
        self.model = model
        self.tuning = tuning or GpcTuning()
        t = self.tuning
        self.pred: Prediction = prediction_matrices(model, t.n_pred, t.n_ctrl)
        self.k_normal = gain_matrix(self.pred.g, t.lambda_y, t.lambda_u)
        self.k_dist = gain_matrix(self.pred.g, t.lambda_y, 0.0) if t.disturbance_comp else self.k_normal
        self._has_v = bool(np.any(model.d != 0.0))
        # past, newest first: three views of one vector, so the free response is one product
        n_y, n_u = model.na + 1, model.nb + model.nk
        self._hist = np.zeros(n_y + n_u + model.nd + model.nkv)
        self.y_hist = self._hist[:n_y]
        self.du_hist = self._hist[n_y : n_y + n_u]
        self.dv_hist = self._hist[n_y + n_u :]
        p = self.pred
        w_past = p.w if self._has_v else np.zeros_like(p.w)
        self._p_hist = np.hstack([p.s, p.h, w_past])  # s y_p + h Δu_p + w Δv_p = p_hist @ hist
        self.u_prev = 0.0
        self.v_prev = 0.0
        self.hold = 0  # steps left with Λu = 0 after the last detected disturbance increment
        self.base = np.zeros(t.n_pred)
        self.dv_fut = np.zeros(t.n_pred)
        self.dist_seen = False
        self.dist_mode = False
        self._v_now = 0.0
        self._started = False

    # -- state ---------------------------------------------------------------------------------
    def reset(self, y: float, u: float, v: float) -> None:
        """Start from steady state: constant past output y, input u, disturbance v."""
        self.y_hist[:] = y
        self.du_hist[:] = 0.0
        self.dv_hist[:] = 0.0
        self.u_prev = float(u)
        self.v_prev = float(v)
        self.hold = 0
        self._started = True

    def prepare(self, y: float, v_forecast: np.ndarray) -> np.ndarray:
        """Take y(k) and v(k … k+n_pred−1) (n_pred,); return base = free response + disturbance (n_pred,)."""
        if not self._started:
            self.reset(y, self.u_prev, float(v_forecast[0]))
        self.y_hist[1:] = self.y_hist[:-1]
        self.y_hist[0] = y
        n = self.tuning.n_pred
        base = self._p_hist @ self._hist  # s y_p + h Δu_p + w Δv_p
        dv = self.dv_fut
        v0 = float(v_forecast[0])
        dv[0] = v0 - self.v_prev
        np.subtract(v_forecast[1:n], v_forecast[: n - 1], out=dv[1:])
        # eq. 11 detection; V Δv_f is only computed when there is an increment to act on
        if self._has_v:
            dvl = dv.tolist()  # max/min of a short list: cheaper than two numpy reductions
            hi, lo = max(dvl), min(dvl)
            thr = self.tuning.dist_threshold
            moving = hi > _DIST_EPS or lo < -_DIST_EPS
            self.dist_seen = moving and (hi > thr or lo < -thr)
            if moving:
                base += self.pred.v @ dv
        else:
            self.dist_seen = False
        self._v_now = v0
        self.dist_mode = self.tuning.disturbance_comp and (self.dist_seen or self.hold > 0)
        self.base = base
        return base

    def commit(self, u: float) -> None:
        """Record the input u(k) actually applied (after clipping) and close the step."""
        du0 = u - self.u_prev
        if self.du_hist.size:
            self.du_hist[1:] = self.du_hist[:-1]
            self.du_hist[0] = du0
        if self.dv_hist.size:
            self.dv_hist[1:] = self.dv_hist[:-1]
            self.dv_hist[0] = self.dv_fut[0]
        self.u_prev = float(u)
        self.v_prev = self._v_now
        if self.dist_seen:
            self.hold = self.tuning.n_pred
        elif self.hold > 0:
            self.hold -= 1
