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

Timing convention (written once, used by plant and controllers alike): the outdoor temperature and the
supply air held over [t_k, t_k+1) act on T(k+1).

Shapes: every per-zone signal is ``(n_zones,)``; the state ``(n_zones + n_mass,)``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from building.scenario.thermal import ThermalNetwork

__all__ = ["CoupledPlant", "discretise", "discretise_state"]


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
    """

    def __init__(
        self,
        net: ThermalNetwork,
        dt_s: float,
        t_init_c: np.ndarray,
        t_mass_init_c: np.ndarray | None = None,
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

    def step(
        self,
        t_supply_c: np.ndarray,
        t_out_c: float,
        gains_w: np.ndarray,
        g_facade_w_per_k: np.ndarray,
    ) -> np.ndarray:
        """Advance one step with every input held; return the new T (n_zones,) (a view of the state)."""
        phi, gam_u, gam_e = self._matrices(g_facade_w_per_k)
        e = self.net.exogenous(gains_w, g_facade_w_per_k, t_out_c)
        self.x = phi @ self.x + gam_u @ t_supply_c + gam_e @ e
        return self.t_room_c
