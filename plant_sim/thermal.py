"""Coupled N-zone thermal plant (eq. 2), integrated exactly over each step with zero-order hold.

Over one step [t_k, t_k + dt) the supply-air temperatures, the outdoor temperature, the internal gains
and the facade U·A are held constant (zero-order hold). Then

    T(k+1) = Φ T(k) + Γ_u Tu(k) + Γ_e e(k),   e = (K + g_fac T0 + q_boundary) / C

with [Φ, Γ_u, Γ_e] read off the matrix exponential of the augmented system
``expm([[A, B_u, I], [0, 0, 0]] dt)``. An open window changes g_fac and therefore A; the discretisation
is cached per distinct facade vector, so a year with a few window openings computes a handful of
exponentials.

Timing convention (written once, used by plant and controllers alike): the outdoor temperature and the
supply air held over [t_k, t_k+1) act on T(k+1).

Shapes: every per-zone signal is ``(n_zones,)``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from building.scenario.thermal import ThermalNetwork

__all__ = ["CoupledPlant", "discretise"]


def discretise(
    net: ThermalNetwork, dt_s: float, g_facade_w_per_k: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the coupled model.

    Returns
    -------
    phi : (n, n) ndarray     state transition
    gam_u : (n, n) ndarray   effect of the held supply-air temperatures
    gam_e : (n, n) ndarray   effect of the held exogenous rates e = (K + g_fac T0 + q_bnd)/C [K/s]
    """
    n = net.n_zones
    a = net.system_matrix(g_facade_w_per_k)
    m = np.zeros((3 * n, 3 * n))
    m[:n, :n] = a
    m[:n, n : 2 * n] = np.diag(net.g_flow_w_per_k / net.c_j_per_k)
    m[:n, 2 * n :] = np.eye(n)
    em = expm(m * dt_s)
    return em[:n, :n].copy(), em[:n, n : 2 * n].copy(), em[:n, 2 * n :].copy()


class CoupledPlant:
    """The building: state T (n_zones,) advanced one step at a time.

    Parameters
    ----------
    net : ThermalNetwork
    dt_s : float
    t_init_c : (n_zones,) array_like
    """

    def __init__(self, net: ThermalNetwork, dt_s: float, t_init_c: np.ndarray) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.net = net
        self.dt_s = float(dt_s)
        self.t_room_c = np.array(t_init_c, dtype=float).reshape(net.n_zones)
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._inv_c = 1.0 / net.c_j_per_k

    def _matrices(self, g_fac: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        key = g_fac.tobytes()
        mats = self._cache.get(key)
        if mats is None:
            mats = discretise(self.net, self.dt_s, g_fac)
            self._cache[key] = mats
        return mats

    def step(
        self,
        t_supply_c: np.ndarray,
        t_out_c: float,
        gains_w: np.ndarray,
        g_facade_w_per_k: np.ndarray,
    ) -> np.ndarray:
        """Advance one step with every input held; return the new T (n_zones,) (a view of the state)."""
        phi, gam_u, gam_e = self._matrices(g_facade_w_per_k)
        e = (gains_w + g_facade_w_per_k * t_out_c + self.net.q_boundary_w) * self._inv_c
        self.t_room_c = phi @ self.t_room_c + gam_u @ t_supply_c + gam_e @ e
        return self.t_room_c
