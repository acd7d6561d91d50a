"""Decoupling law (paper eq. 4), derived for the sampled system, and the zone's discrete model.

Zone i over one step with Tu held (zero-order hold), α = g_loss/C, φ = e^{−α dt}, γ = (1 − φ)/α:

    T(k+1) = φ T(k) + γ (g_flow Tu + g_fac T0 + q_bnd + K)/C + Σ_j (g_j/C) ∫₀^dt e^{−α(dt−s)} T_j(s) ds

With the neighbour trajectory inside the step taken linear between T_j(k) and its predicted T̂_j(k+1)
(from the neighbour's published plan), ∫ e^{−α(dt−s)} T_j(s) ds = γ T_j(k) + γ₁ ΔT̂_j with
γ₁ = γ − (1 − φ(1 + α dt))/(α² dt). Asking for the decoupled first-order zone of eq. 3,

    T(k+1) = a_d T(k) + b_d v(k) + d_d T0(k) + (constant, left to the integral action),
    a_d = e^{−dt/Tc},  b_d = Kc (1 − a_d),  d_d = γ g_fac / C,

gives the supply-air temperature, linear in v, the own and the neighbours' temperatures:

    Tu = e_v v + e_y T + Σ_j e_j T_j + Σ_j f_j ΔT̂_j
    e_v = b_d C/(γ g_flow),  e_y = (a_d − φ) C/(γ g_flow),  e_j = −g_j/g_flow,  f_j = −g_j γ₁/(γ g_flow)

This is eq. 4 with its signs resolved: as dt → 0, e_v → Kc C/(Tc g_flow) = Kc/(Tc b) and
e_y → −(1/Tc + a_ii)/b, e_j = −a_ij/b, the paper's continuous-time constants. Sampling only makes the
cancellation exact at the sample instants. The inverse map (Tu → v) turns supply-air limits into limits
on v, which move with the own and the neighbours' (predicted) temperatures.

Without decoupling, the controller's model is the zone's own sampled dynamics with the neighbours'
temperatures treated as unmeasured: a = φ, b = γ g_flow/C, d = γ g_fac/C.

**Identified models** (``building.scenario.zone_model``, :class:`ArxDecoupler`): the zone's model is

    A(q⁻¹) y(k) = B(q⁻¹) u(k−1) + D(q⁻¹) T0(k−1) + Σ_j C_j(q⁻¹) y_j(k) + offset,   C_j = c_j0 + c_j1 q⁻¹ + …

and the decoupled zone is asked to follow its nominal local model A y = B v(k−1) + D T0(k−1) + offset
(the coupling removed, own dynamics kept). With u = v + δ that holds at every sample iff

    B(q⁻¹) δ(k) = −Σ_j C_j(q⁻¹) y_j(k+1),   i.e.
    δ(k) = −(1/b0) [ Σ_{i≥1} b_i δ(k−i) + Σ_j Σ_i c_ji y_j(k+1−i) ]

with y_j(k+1) the neighbour's published prediction T̂_j(k+1) (lag 0), y_j(k), y_j(k−1), … measured and
δ(k−1), … the ones applied. So Tu = v + δ: e_v = 1, e_y = 0, and δ over the control horizon is affine
in the neighbours' trajectories (the same recursion with T̂_j(k+1+j)): ``nb_map`` maps their
flattened trajectories, ``past`` the measured past, both built once from impulses of the recursion.
It needs b0 ≠ 0 and the zeros of B inside the unit circle (``zone_model.decoupling_problem``).

A first-order model (na = 1, one b) with ``tc_s`` set also gets the paper's pole assignment: the
nominal model becomes y(k+1) = a_d y + b_d v + d0 T0 + offset, a_d = e^{−dt/Tc}, b_d = Kc (1 − a_d),
by u = e_v v + e_y y + δ with e_v = b_d/b0, e_y = (a_d + a1)/b0 — the physical decoupler's law with the
identified coefficients. Higher orders keep their own dynamics (e_v = 1, e_y = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from building.scenario.thermal import LocalModel
from building.scenario.zone_model import ZoneModel
from zone_controller.carima import Carima

__all__ = [
    "ArxDecoupler",
    "Decoupler",
    "arx_model",
    "coupled_model",
    "known_input_per_step",
    "make_arx_decoupler",
    "make_decoupler",
]


def _zoh_gains(alpha_per_s: float, dt_s: float) -> tuple[float, float, float]:
    """Return (φ, γ, γ₁) for the pole −α over one step (see the module docstring)."""
    x = alpha_per_s * dt_s
    phi = math.exp(-x)
    gam = -math.expm1(-x) / alpha_per_s
    gam1 = gam - (1.0 - phi * (1.0 + x)) / (alpha_per_s**2 * dt_s)
    return phi, gam, gam1


@dataclass(frozen=True, slots=True)
class Decoupler:
    """Tu = e_v v + e_y T + e_nb · T_nb + f_nb · ΔT̂_nb and its inverse. Shapes: e_nb, f_nb (n_nb,)."""

    e_v: float
    e_y: float
    e_nb: np.ndarray
    f_nb: np.ndarray
    model: Carima  # the decoupled zone in v: a_d, b_d, d_d

    def offset(self, t_room_c: float, t_nb_c: np.ndarray, dt_nb_c: np.ndarray) -> float:
        """The part of Tu that does not depend on v."""
        return float(self.e_y * t_room_c + self.e_nb @ t_nb_c + self.f_nb @ dt_nb_c)

    def t_supply(self, v: float, t_room_c: float, t_nb_c: np.ndarray, dt_nb_c: np.ndarray) -> float:
        """Supply-air temperature [°C] for the virtual input v."""
        return self.e_v * v + self.offset(t_room_c, t_nb_c, dt_nb_c)

    def v_of(self, t_supply_c: float, t_room_c: float, t_nb_c: np.ndarray, dt_nb_c: np.ndarray) -> float:
        """Inverse map: the v that yields ``t_supply_c`` (e_v > 0, so limits keep their order)."""
        return (t_supply_c - self.offset(t_room_c, t_nb_c, dt_nb_c)) / self.e_v


def make_decoupler(local: LocalModel, dt_s: float, tc_s: float | None = None, kc: float = 1.0) -> Decoupler:
    """Decoupling law and decoupled model of one zone; ``tc_s=None`` takes the paper's Tc = V/Q."""
    tc = local.tau_flow_s if tc_s is None else float(tc_s)
    if not (tc > 0 and kc > 0 and dt_s > 0):
        raise ValueError(f"need tc_s > 0, kc > 0, dt_s > 0; got {tc=}, {kc=}, {dt_s=}")
    alpha = local.g_loss_w_per_k / local.c_j_per_k
    phi, gam, gam1 = _zoh_gains(alpha, dt_s)
    a_d = math.exp(-dt_s / tc)
    b_d = kc * (1.0 - a_d)
    d_d = gam * local.g_facade_w_per_k / local.c_j_per_k
    scale = local.c_j_per_k / (gam * local.g_flow_w_per_k)
    g_nb = np.asarray(local.g_neighbour_w_per_k, dtype=float)
    return Decoupler(
        e_v=b_d * scale,
        e_y=(a_d - phi) * scale,
        e_nb=-g_nb / local.g_flow_w_per_k,
        f_nb=-g_nb * gam1 / (gam * local.g_flow_w_per_k),
        model=Carima.first_order(a_d, b_d, d_d),
    )


def coupled_model(local: LocalModel, dt_s: float) -> Carima:
    """The zone's own sampled model in Tu, neighbours unmeasured (GPC without decoupling)."""
    alpha = local.g_loss_w_per_k / local.c_j_per_k
    phi, gam, _ = _zoh_gains(alpha, dt_s)
    return Carima.first_order(
        phi, gam * local.g_flow_w_per_k / local.c_j_per_k, gam * local.g_facade_w_per_k / local.c_j_per_k
    )


def known_input_per_step(local: LocalModel, dt_s: float, t_nb_c: np.ndarray, decoupled: bool) -> float:
    """Temperature rise per step [K] from the known constant heat inputs, for a bumpless start.

    Decoupled: the fixed-temperature surfaces, γ q_bnd/C. Without decoupling the neighbours' held
    temperatures add γ Σ g_j T_j / C. Internal gains are unknown and left to the integral action.
    """
    alpha = local.g_loss_w_per_k / local.c_j_per_k
    _, gam, _ = _zoh_gains(alpha, dt_s)
    q = local.q_boundary_w
    if not decoupled:
        q += float(np.asarray(local.g_neighbour_w_per_k) @ np.asarray(t_nb_c, dtype=float))
    return gam * q / local.c_j_per_k


def arx_model(m: ZoneModel) -> Carima:
    """The nominal local model of an identified zone: A y = B u(k−1−nk) + D_out T0(k−1) (coupling and
    offset dropped: the offset is removed by the Δ of CARIMA, the coupling by the decoupling or left
    to the integral action)."""
    return Carima(a=np.array(m.a), b=np.array(m.b), d=m.d_of("t_out_c"), nk=m.nk)


@dataclass(frozen=True, slots=True)
class ArxDecoupler:
    """Tu = v + δ for an identified model (module docstring). Shapes below.

    Attributes
    ----------
    b : (nb,)                    B of the model
    c : (n_nb, n_lag)            coupling coefficients on y_j(k+1−i), i = 0 … n_lag−1 (zeros: no term)
    n_h : int                    horizon of δ(k … k+n_h−1)
    nb_map : (n_nb (n_h+1), n_h)  δ's part in the neighbours' trajectories [T(k), T̂(k+1 … k+n_h)] (flat)
    past_map : (n_past, n_h)      δ's part in the past: [δ(k−1) … δ(k−nb+1) | y_j(k−1) … y_j(k−n_lag+2)]
    model : Carima               the nominal local model
    """

    b: np.ndarray
    c: np.ndarray
    n_h: int
    nb_map: np.ndarray
    past_map: np.ndarray
    model: Carima
    e_v: float = 1.0
    e_y: float = 0.0

    @property
    def n_past_delta(self) -> int:
        return self.b.size - 1

    @property
    def n_past_y(self) -> int:
        return max(int(self.c.shape[1]) - 2, 0)

    def delta(self, traj: np.ndarray, past_delta: np.ndarray, past_y: np.ndarray) -> np.ndarray:
        """δ(k … k+n_h−1) (n_h,) by the recursion itself (``traj`` (n_nb, n_h+1), ``past_delta``
        (nb−1,) newest first, ``past_y`` (n_nb, n_lag−2) newest first). The maps are built from it."""
        b, c, n_h = self.b, self.c, self.n_h
        out = np.zeros(n_h)
        for j in range(n_h):
            acc = 0.0
            for i in range(1, b.size):
                acc += b[i] * (out[j - i] if j - i >= 0 else past_delta[i - j - 1])
            for ln in range(c.shape[0]):
                for i in range(c.shape[1]):
                    m = j + 1 - i
                    acc += c[ln, i] * (traj[ln, m] if m >= 0 else past_y[ln, -m - 1])
            out[j] = -acc / b[0]
        return out

    def past_vector(self, past_delta: np.ndarray, past_y: np.ndarray) -> np.ndarray:
        """[past_delta | past_y.ravel()] (n_past,) for ``past_map``."""
        return np.concatenate([past_delta, past_y.ravel()])


def make_arx_decoupler(
    m: ZoneModel, neighbours: tuple[str, ...], n_h: int, tc_s: float | None = None, kc: float = 1.0
) -> ArxDecoupler:
    """The generalised decoupling of identified model ``m`` over ``n_h`` steps; ``neighbours`` the
    zone's neighbours in order (a neighbour the model has no term for gets zeros); ``tc_s``, ``kc``:
    the pole assignment of a first-order model (module docstring)."""
    n_lag = max((len(c) for _, c in m.coupling), default=1)
    c = np.zeros((len(neighbours), n_lag))
    for i, z in enumerate(neighbours):
        cz = m.coupling_of(z)
        c[i, : cz.size] = cz
    b = np.array(m.b, dtype=float)
    n_nb = len(neighbours)
    proto = ArxDecoupler(b, c, n_h, np.zeros((0, n_h)), np.zeros((0, n_h)), arx_model(m))
    n_pd, n_py = proto.n_past_delta, proto.n_past_y
    zero_t, zero_d, zero_y = np.zeros((n_nb, n_h + 1)), np.zeros(n_pd), np.zeros((n_nb, n_py))
    nb_map = np.zeros((n_nb * (n_h + 1), n_h))
    for r in range(n_nb * (n_h + 1)):
        t = zero_t.copy()
        t.flat[r] = 1.0
        nb_map[r] = proto.delta(t, zero_d, zero_y)
    past_map = np.zeros((n_pd + n_nb * n_py, n_h))
    for r in range(n_pd):
        d = zero_d.copy()
        d[r] = 1.0
        past_map[r] = proto.delta(zero_t, d, zero_y)
    for r in range(n_nb * n_py):
        y = zero_y.copy()
        y.flat[r] = 1.0
        past_map[n_pd + r] = proto.delta(zero_t, zero_d, y)
    if tc_s is not None and m.na == 1 and b.size == 1 and m.nk == 0:
        if not (tc_s > 0 and kc > 0):
            raise ValueError(f"need tc_s > 0 and kc > 0, got {tc_s=}, {kc=}")
        a_d = math.exp(-m.dt_s / tc_s)
        b_d = kc * (1.0 - a_d)
        model = Carima(a=np.array([1.0, -a_d]), b=np.array([b_d]), d=m.d_of("t_out_c"))
        e_v, e_y = b_d / b[0], (a_d + m.a[1]) / b[0]
        return ArxDecoupler(b, c, n_h, nb_map, past_map, model, e_v, e_y)
    return ArxDecoupler(b, c, n_h, nb_map, past_map, proto.model)
