"""CARIMA model with a measured disturbance and its GPC prediction matrices (paper eq. 6–7).

Convention (the zero-order-hold one, used by the plant as well):

    A(q⁻¹) y(k) = B(q⁻¹) u(k−1−nk) + D(q⁻¹) v(k−1−nkv) + e(k)/Δ,      Δ = 1 − q⁻¹

so with nk = nkv = 0 the input and the disturbance held over [t_k, t_k+1) act on y(k+1). The paper's
"z" is q⁻¹. ``a = [1, a1, …, a_na]``, ``b = [b0, …, b_nb]``, ``d = [d0, …, d_nd]`` (``d`` may be
all zeros: no measured disturbance).

The j-step predictor comes from the Diophantine identity 1 = E_j(q⁻¹) ΔA(q⁻¹) + q⁻ʲ F_j(q⁻¹):

    ŷ(k+j) = F_j y(k) + E_j B Δu(k+j−1−nk) + E_j D Δv(k+j−1−nkv)

and splitting the terms of E_j B, E_j D into future (index ≥ k) and past gives, for j = 1 … n_pred,

    ŷ = G Δu_f + V Δv_f + S y_p + H Δu_p + W Δv_p

Shapes
------
Δu_f = [Δu(k), …, Δu(k+n_ctrl−1)]            (n_ctrl,)   moves beyond n_ctrl are zero
Δv_f = [Δv(k), …, Δv(k+n_pred−1)]            (n_pred,)   Δv(k) = v(k) − v(k−1): v(k) is known at k
y_p  = [y(k), y(k−1), …, y(k−na)]            (na+1,)
Δu_p = [Δu(k−1), …, Δu(k−nb−nk)]             (nb+nk,)
Δv_p = [Δv(k−1), …, Δv(k−nd−nkv)]            (nd+nkv,)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Carima", "Prediction", "diophantine", "prediction_matrices"]


def _poly(x: object, name: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(x, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D coefficient vector, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite coefficients: {arr}")
    return arr


@dataclass(frozen=True, slots=True)
class Carima:
    """A(q⁻¹) y(k) = B u(k−1−nk) + D v(k−1−nkv) + e/Δ (see the module docstring)."""

    a: np.ndarray
    b: np.ndarray
    d: np.ndarray = field(default_factory=lambda: np.zeros(1))
    nk: int = 0
    nkv: int = 0

    def __post_init__(self) -> None:
        a = _poly(self.a, "a")
        if a[0] != 1.0:
            raise ValueError(f"a must be monic (a[0] = 1), got a[0] = {a[0]}")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", _poly(self.b, "b"))
        object.__setattr__(self, "d", _poly(self.d, "d"))
        if self.nk < 0 or self.nkv < 0:
            raise ValueError(f"delays must be >= 0, got nk={self.nk}, nkv={self.nkv}")

    @property
    def na(self) -> int:
        return self.a.size - 1

    @property
    def nb(self) -> int:
        return self.b.size - 1

    @property
    def nd(self) -> int:
        return self.d.size - 1

    @classmethod
    def first_order(cls, a1: float, b0: float, d0: float = 0.0) -> Carima:
        """y(k+1) = a1 y(k) + b0 u(k) + d0 v(k), as in the paper's eq. 9–10."""
        return cls(a=np.array([1.0, -a1]), b=np.array([b0]), d=np.array([d0]))


@dataclass(frozen=True, slots=True)
class Prediction:
    """ŷ = g Δu_f + v Δv_f + s y_p + h Δu_p + w Δv_p (shapes in the module docstring)."""

    g: np.ndarray  # (n_pred, n_ctrl)
    v: np.ndarray  # (n_pred, n_pred)
    s: np.ndarray  # (n_pred, na+1)
    h: np.ndarray  # (n_pred, nb+nk)
    w: np.ndarray  # (n_pred, nd+nkv)


def diophantine(a_tilde: np.ndarray, n_pred: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Solve 1 = E_j Ã + q⁻ʲ F_j for j = 1 … n_pred.

    Parameters
    ----------
    a_tilde : (na+2,) ndarray   Ã = Δ·A, monic

    Returns
    -------
    e : list of (j,) ndarrays       E_j coefficients
    f : list of (na+1,) ndarrays    F_j coefficients
    """
    n_f = a_tilde.size - 1
    e_j = np.array([1.0])
    f_j = -a_tilde[1:].copy()
    es, fs = [e_j.copy()], [f_j.copy()]
    for _ in range(1, n_pred):
        f0 = f_j[0]
        e_j = np.append(e_j, f0)
        f_next = np.zeros(n_f)
        f_next[: n_f - 1] = f_j[1:]
        f_j = f_next - f0 * a_tilde[1:]
        es.append(e_j.copy())
        fs.append(f_j.copy())
    return es, fs


def _split(poly: np.ndarray, j: int, delay: int, n_future: int, n_past: int) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of Δx(k+j−1−delay−i), i = 0…, split into future columns m ≥ 0 and past p ≥ 1."""
    fut = np.zeros(n_future)
    past = np.zeros(n_past)
    for i, c in enumerate(poly):
        m = j - 1 - delay - i
        if m >= 0:
            if m < n_future:
                fut[m] += c
        else:
            past[-m - 1] += c
    return fut, past


def prediction_matrices(model: Carima, n_pred: int, n_ctrl: int) -> Prediction:
    """Build the GPC prediction matrices of ``model`` for horizons n_pred (N2, with N1 = 1) and n_ctrl."""
    if not 1 <= n_ctrl <= n_pred:
        raise ValueError(f"need 1 <= n_ctrl <= n_pred, got n_ctrl={n_ctrl}, n_pred={n_pred}")
    a_tilde = np.convolve(model.a, [1.0, -1.0])
    es, fs = diophantine(a_tilde, n_pred)
    n_up = model.nb + model.nk
    n_vp = model.nd + model.nkv
    g = np.zeros((n_pred, n_ctrl))
    v = np.zeros((n_pred, n_pred))
    h = np.zeros((n_pred, n_up))
    w = np.zeros((n_pred, n_vp))
    s = np.zeros((n_pred, model.na + 1))
    for j in range(1, n_pred + 1):
        e_j = es[j - 1]
        g[j - 1], h[j - 1] = _split(np.convolve(e_j, model.b), j, model.nk, n_ctrl, n_up)
        v[j - 1], w[j - 1] = _split(np.convolve(e_j, model.d), j, model.nkv, n_pred, n_vp)
        s[j - 1] = fs[j - 1]
    return Prediction(g=g, v=v, s=s, h=h, w=w)
