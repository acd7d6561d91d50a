"""Coupled N-zone thermal plant (eq. 2, with optional mass nodes), integrated exactly over each step with
zero-order hold.

Over one step [t_k, t_k + dt) the supply-air temperatures, the outdoor temperature, the internal gains
and the facade U·A are held constant (zero-order hold). With the state x = [T (n); T_m (n_mass)] (the
air of every zone, then the mass node of each zone that has one, ``ThermalNetwork.state_space``):

    x(k+1) = Φ x(k) + Γ_u Tu(k) + Γ_e e(k),   e = [(K + g_fac T0 + q_boundary) / C ; g_mo T0 / C_m]

with [Φ, Γ_u, Γ_e] read off the matrix exponential of the augmented system
``expm([[A, B_u, I], [0, 0, 0]] dt)``. An open window changes g_fac and therefore A; the discretisation
is cached per distinct facade vector, so a year with a few window openings computes a handful of
exponentials. Without mass nodes x = T and this is the paper's eq. 2.

A large building (``SPARSE_MIN_STATES`` states or more: a campus) is not discretised densely: Φ of a
grid of offices is a full n × n matrix (at 1,000 zones three 8 MB matrices, ~7 ms a product loaded,
and an exponential of a 3n × 3n matrix, ~5 s, to begin with), while A has a handful of entries a row
(the zone, its walls, its mass node). The sparse plant integrates the same ZOH step from A directly:
with r = B_u Tu + e held, x(t + h) = x + Σ_{j≥1} hʲ/j! A^{j−1} (A x + r), the Taylor series of the
exact solution, summed to a remainder below 1e-17 of the series' first term ‖h(Ax + r)‖∞ (round-off
dominates at that level; ``_series_terms``: the number
of terms from the bound ‖hA‖^J e^‖hA‖ / (J+1)!, in ``n_sub`` substeps of h = dt/n_sub so that
‖hA‖∞ ≤ 2). Each term is one sparse product, O(nnz); no n × n matrix is formed. It agrees with the
dense plant to round-off (tests/unit/test_sparse_plant.py: ≤ 1e-12 K over a day of a generated building).

Timing convention (written once, used by plant and controllers alike): the outdoor temperature and the
supply air held over [t_k, t_k+1) act on T(k+1).

Shapes: every per-zone signal is ``(n_zones,)``; the state ``(n_zones + n_mass,)``.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
import scipy.sparse as sp
from scipy.linalg import expm

from building.scenario.thermal import ThermalNetwork

__all__ = ["SPARSE_MIN_STATES", "CoupledPlant", "discretise", "discretise_state"]

SPARSE_MIN_STATES: Final = 400
"""From this many states (zones + mass nodes) on, ``CoupledPlant`` integrates sparsely (module docstring)."""

_SERIES_TOL: Final = 1e-17  # the Taylor remainder, relative to the first term ‖h(Ax + r)‖∞
_SERIES_NORM_MAX: Final = 2.0  # ‖hA‖∞ of one substep


def _series_terms(nu: float) -> int:
    """The smallest J with ν^J e^ν / (J+1)! ≤ _SERIES_TOL: the tail of Σ_j ν^(j−1)/j! after J terms."""
    j, term = 1, nu / 2.0  # term = ν^j / (j+1)!
    while term * math.exp(nu) > _SERIES_TOL:
        j += 1
        term *= nu / (j + 1)
    return j


def _zoh(a: np.ndarray, b_u: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ns, nu = b_u.shape
    m = np.zeros((2 * ns + nu, 2 * ns + nu))
    m[:ns, :ns] = a
    m[:ns, ns : ns + nu] = b_u
    m[:ns, ns + nu :] = np.eye(ns)
    em = expm(m * dt_s)
    return em[:ns, :ns].copy(), em[:ns, ns : ns + nu].copy(), em[:ns, ns + nu :].copy()


def discretise(
    net: ThermalNetwork, dt_s: float, g_facade_w_per_k: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the air-only coupled model (mass nodes held at their temperature).

    Returns
    -------
    phi : (n, n) ndarray     state transition
    gam_u : (n, n) ndarray   effect of the held supply-air temperatures
    gam_e : (n, n) ndarray   effect of the held exogenous rates e = (K + g_fac T0 + q_bnd)/C [K/s]
    """
    a = net.system_matrix(g_facade_w_per_k)
    return _zoh(a, np.diag(net.g_flow_w_per_k / net.c_j_per_k), dt_s)


def discretise_state(
    net: ThermalNetwork, dt_s: float, g_facade_w_per_k: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the plant's full model (air and mass nodes).

    Returns phi (n_s, n_s), gam_u (n_s, n), gam_e (n_s, n_s), n_s = n + n_mass (module docstring).
    """
    a, b_u = net.state_space(g_facade_w_per_k)
    return _zoh(a, b_u, dt_s)


class CoupledPlant:
    """The building: state x = [T (n_zones,); T_m (n_mass,)] advanced one step at a time.

    Parameters
    ----------
    net : ThermalNetwork
    dt_s : float
    t_init_c : (n_zones,) array_like
    t_mass_init_c : (n_mass,) array_like, optional
        Initial temperatures of the mass nodes (``net.mass_zones`` order); default: their zones' air.
    sparse : bool, optional
        Integrate with the sparse series (module docstring) instead of the dense ZOH matrices;
        default: from ``SPARSE_MIN_STATES`` states on.
    """

    def __init__(
        self,
        net: ThermalNetwork,
        dt_s: float,
        t_init_c: np.ndarray,
        t_mass_init_c: np.ndarray | None = None,
        *,
        sparse: bool | None = None,
    ) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.net = net
        self.dt_s = float(dt_s)
        n = net.n_zones
        t_air = np.array(t_init_c, dtype=float).reshape(n)
        mz = net.mass_zones
        t_mass = t_air[mz] if t_mass_init_c is None else np.array(t_mass_init_c, dtype=float).reshape(mz.size)
        self.x = np.concatenate([t_air, t_mass])
        self._n = n
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.sparse = self.x.size >= SPARSE_MIN_STATES if sparse is None else bool(sparse)
        self._b_u = net.g_flow_w_per_k / net.c_j_per_k  # B_u's diagonal (the air rows)
        self._r = np.zeros(self.x.size)
        self._sparse_cache: dict[bytes, tuple[sp.csr_array, int, int]] = {}

    @property
    def t_room_c(self) -> np.ndarray:
        """The air temperatures T (n_zones,) (a view of the state)."""
        return self.x[: self._n]

    @property
    def t_mass_c(self) -> np.ndarray:
        """The mass-node temperatures (n_mass,) in ``net.mass_zones`` order (a view of the state)."""
        return self.x[self._n :]

    def _matrices(self, g_fac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = g_fac.tobytes()
        mats = self._cache.get(key)
        if mats is None:
            mats = discretise_state(self.net, self.dt_s, g_fac)
            self._cache[key] = mats
        return mats

    def _sparse_system(self, g_fac: np.ndarray) -> tuple[sp.csr_array, int, int]:
        """(h·A as CSR, substeps, series terms) for this facade vector (cached like the dense matrices)."""
        key = g_fac.tobytes()
        got = self._sparse_cache.get(key)
        if got is None:
            a, _ = self.net.state_space(g_fac)
            nu = float(np.abs(a).sum(axis=1).max()) * self.dt_s  # ‖A dt‖∞
            n_sub = max(1, math.ceil(nu / _SERIES_NORM_MAX))
            h = self.dt_s / n_sub
            got = (sp.csr_array(a * h), n_sub, _series_terms(nu / n_sub))
            self._sparse_cache[key] = got
        return got

    def _step_sparse(self, t_supply_c: np.ndarray, e: np.ndarray, g_fac: np.ndarray) -> None:
        ha, n_sub, n_terms = self._sparse_system(g_fac)
        h = self.dt_s / n_sub
        r = self._r  # h (B_u Tu + e), held over the step
        r[:] = e
        r[: self._n] += self._b_u * t_supply_c
        r *= h
        x = self.x
        for _ in range(n_sub):
            term = ha @ x + r  # h (A x + r): the first term of the series
            acc = x + term
            for j in range(2, n_terms + 1):
                term = ha @ term
                term /= j
                acc += term
            x = acc
        self.x = x

    def step(
        self,
        t_supply_c: np.ndarray,
        t_out_c: float,
        gains_w: np.ndarray,
        g_facade_w_per_k: np.ndarray,
    ) -> np.ndarray:
        """Advance one step with every input held; return the new T (n_zones,) (a view of the state)."""
        e = self.net.exogenous(gains_w, g_facade_w_per_k, t_out_c)
        if self.sparse:
            self._step_sparse(t_supply_c, e, g_facade_w_per_k)
            return self.t_room_c
        phi, gam_u, gam_e = self._matrices(g_facade_w_per_k)
        self.x = phi @ self.x + gam_u @ t_supply_c + gam_e @ e
        return self.t_room_c
