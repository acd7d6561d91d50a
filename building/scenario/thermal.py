"""Geometry → thermal coefficients of the coupled zone model (paper eq. 2, generalised).

Zone i with air capacity C_i = ρ c_p V_i and supply-air conductance g_flow_i = ρ c_p Q_i:

    C_i dT_i/dt = K_i + g_fac_i (T0 − T_i) + g_flow_i (Tu_i − T_i)
                  + Σ_j g_ij (T_j − T_i) + Σ_b g_ib (T_b − T_i)

j runs over modelled neighbours (walls), b over surfaces to unmodelled spaces at a fixed temperature
T_b, T0 is the outdoor temperature behind the glass facade, K_i the internal gains and Tu_i the
supply-air temperature (the control input).

Shapes: per-zone vectors are ``(n_zones,)``; the wall conductance matrix is ``(n_zones, n_zones)``,
symmetric with a zero diagonal. Units are in every name.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from building.scenario.spec import Scenario

__all__ = ["LocalModel", "ThermalNetwork", "local_model", "network_from_scenario"]


@dataclass(frozen=True, slots=True)
class ThermalNetwork:
    """Continuous-time coefficients of the whole building.

    Attributes
    ----------
    zones : tuple of str, (n_zones,)
    c_j_per_k : (n_zones,) ndarray          air heat capacity ρ c_p V
    g_flow_w_per_k : (n_zones,) ndarray     ρ c_p Q of the supply air
    g_wall_w_per_k : (n_zones, n_zones)     U·A of shared surfaces, symmetric, zero diagonal
    g_boundary_w_per_k : (n_zones,)         Σ U·A to unmodelled spaces
    q_boundary_w : (n_zones,)               Σ U·A·T_b of those spaces (their contribution at T_i = 0)
    g_facade_w_per_k : (n_zones,)           nominal Σ U·A of glass facades (windows closed)
    """

    zones: tuple[str, ...]
    c_j_per_k: np.ndarray
    g_flow_w_per_k: np.ndarray
    g_wall_w_per_k: np.ndarray
    g_boundary_w_per_k: np.ndarray
    q_boundary_w: np.ndarray
    g_facade_w_per_k: np.ndarray

    @property
    def n_zones(self) -> int:
        return len(self.zones)

    def system_matrix(self, g_facade_w_per_k: np.ndarray | None = None) -> np.ndarray:
        """Return A (n_zones, n_zones) of dT/dt = A T + diag(g_flow/C) Tu + exogenous/C.

        ``g_facade_w_per_k`` (n_zones,) overrides the nominal facade U·A (an open window).
        """
        g_fac = self.g_facade_w_per_k if g_facade_w_per_k is None else g_facade_w_per_k
        loss = self.g_flow_w_per_k + g_fac + self.g_boundary_w_per_k + self.g_wall_w_per_k.sum(axis=1)
        a = self.g_wall_w_per_k - np.diag(loss)
        out: np.ndarray = a / self.c_j_per_k[:, None]
        return out


@dataclass(frozen=True, slots=True)
class LocalModel:
    """What one zone's controller knows of its own physics and its neighbours.

    Attributes
    ----------
    zone : str
    neighbours : tuple of str, (n_nb,)     zones sharing a wall, in scenario order
    c_j_per_k, g_flow_w_per_k, g_facade_w_per_k : float
    g_loss_w_per_k : float                 every conductance on T_i: flow + facade + boundaries + walls
    g_neighbour_w_per_k : (n_nb,) ndarray  wall U·A to each neighbour
    q_boundary_w : float                   Σ U·A·T_b of the surfaces to unmodelled spaces
    """

    zone: str
    neighbours: tuple[str, ...]
    c_j_per_k: float
    g_flow_w_per_k: float
    g_facade_w_per_k: float
    g_loss_w_per_k: float
    g_neighbour_w_per_k: np.ndarray
    q_boundary_w: float = 0.0  # Σ U·A·T_b to unmodelled spaces at fixed temperature

    @property
    def tau_flow_s(self) -> float:
        """V/Q of the zone (= C / g_flow), the paper's decoupled time constant Tc."""
        return self.c_j_per_k / self.g_flow_w_per_k


def network_from_scenario(scn: Scenario) -> ThermalNetwork:
    """Build the coefficient arrays of eq. 2 for every zone of ``scn``."""
    names = scn.zone_names
    n = len(names)
    idx = {z: i for i, z in enumerate(names)}
    rho_cp = scn.physics.rho_kg_per_m3 * scn.physics.cp_j_per_kgk
    c = np.array([rho_cp * z.volume_m3 for z in scn.zones])
    g_flow = np.array([rho_cp * z.airflow_m3_per_h / 3600.0 for z in scn.zones])
    g_wall = np.zeros((n, n))
    for w in scn.walls:
        i, j = idx[w.zones[0]], idx[w.zones[1]]
        ua = w.area_m2 * w.u_w_per_m2k
        g_wall[i, j] += ua
        g_wall[j, i] += ua
    g_bnd = np.zeros(n)
    q_bnd = np.zeros(n)
    for b in scn.boundaries:
        ua = b.area_m2 * b.u_w_per_m2k
        g_bnd[idx[b.zone]] += ua
        q_bnd[idx[b.zone]] += ua * b.t_c
    g_fac = np.zeros(n)
    for f in scn.facades:
        g_fac[idx[f.zone]] += f.area_m2 * f.u_w_per_m2k
    return ThermalNetwork(names, c, g_flow, g_wall, g_bnd, q_bnd, g_fac)


def local_model(net: ThermalNetwork, zone: str) -> LocalModel:
    """Extract the view of one zone: own coefficients and wall conductances to its neighbours."""
    i = net.zones.index(zone)
    nb = tuple(z for j, z in enumerate(net.zones) if j != i and net.g_wall_w_per_k[i, j] > 0.0)
    g_nb = np.array([net.g_wall_w_per_k[i, net.zones.index(z)] for z in nb])
    g_loss = float(net.g_flow_w_per_k[i] + net.g_facade_w_per_k[i] + net.g_boundary_w_per_k[i] + g_nb.sum())
    return LocalModel(
        zone=zone,
        neighbours=nb,
        c_j_per_k=float(net.c_j_per_k[i]),
        g_flow_w_per_k=float(net.g_flow_w_per_k[i]),
        g_facade_w_per_k=float(net.g_facade_w_per_k[i]),
        g_loss_w_per_k=g_loss,
        g_neighbour_w_per_k=g_nb,
        q_boundary_w=float(net.q_boundary_w[i]),
    )
