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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from building.scenario.thermal import LocalModel
from zone_controller.carima import Carima

__all__ = ["Decoupler", "coupled_model", "known_input_per_step", "make_decoupler"]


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
