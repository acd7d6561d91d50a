"""Geometry → thermal coefficients of the coupled zone model (paper eq. 2, generalised).

Zone i with air capacity C_i = ρ c_p V_i and supply-air conductance g_flow_i = ρ c_p Q_i:

    C_i dT_i/dt = K_i + g_fac_i (T0 − T_i) + g_flow_i (Tu_i − T_i)
                  + Σ_j g_ij (T_j − T_i) + Σ_b g_ib (T_b − T_i)

j runs over modelled neighbours (walls), b over surfaces to unmodelled spaces at a fixed temperature
T_b, T0 is the outdoor temperature behind the glass facade, K_i the internal gains and Tu_i the
supply-air temperature (the control input).

A zone with a ``mass`` node (2R2C) adds g_am,i (T_m,i − T_i) to the air and a second state

    C_m,i dT_m,i/dt = g_am,i (T_i − T_m,i) + g_mo,i (T0 − T_m,i)

(:meth:`ThermalNetwork.state_space`: the plant's full model). The controllers' air-only view
(:meth:`ThermalNetwork.system_matrix`, :func:`local_model`) holds the mass at its temperature: g_am,i
counts among the air's losses and the heat from the mass is an unmeasured disturbance.

Shapes: per-zone vectors are ``(n_zones,)``; the wall conductance matrix is ``(n_zones, n_zones)``,
symmetric with a zero diagonal. Units are in every name.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
    c_mass_j_per_k : (n_zones,)             heat capacity of the zone's mass node (0: none)
    g_air_mass_w_per_k : (n_zones,)         U·A air ↔ mass (0 without a mass node)
    g_mass_out_w_per_k : (n_zones,)         U·A mass ↔ outdoor (0 without a mass node)
    """

    zones: tuple[str, ...]
    c_j_per_k: np.ndarray
    g_flow_w_per_k: np.ndarray
    g_wall_w_per_k: np.ndarray
    g_boundary_w_per_k: np.ndarray
    q_boundary_w: np.ndarray
    g_facade_w_per_k: np.ndarray
    c_mass_j_per_k: np.ndarray = field(default_factory=lambda: np.zeros(0))
    g_air_mass_w_per_k: np.ndarray = field(default_factory=lambda: np.zeros(0))
    g_mass_out_w_per_k: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        n = len(self.zones)
        for name in ("c_mass_j_per_k", "g_air_mass_w_per_k", "g_mass_out_w_per_k"):
            if getattr(self, name).size == 0:
                object.__setattr__(self, name, np.zeros(n))

    @property
    def n_zones(self) -> int:
        return len(self.zones)

    @property
    def mass_zones(self) -> np.ndarray:
        """Indices (n_mass,) of the zones with a mass node, in zone order (states n … n+n_mass−1)."""
        return np.flatnonzero(self.c_mass_j_per_k > 0.0)

    def state_space(self, g_facade_w_per_k: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The plant's full model dx/dt = A x + B_u Tu + e, x = [T (n); T_m of the mass zones (n_mass)].

        Returns A (n_s, n_s) and B_u (n_s, n), n_s = n + n_mass; the exogenous rates e (n_s,) are
        (K + g_fac T0 + q_bnd)/C for the air and g_mo T0 / C_m for the masses (:meth:`exogenous`).
        """
        n = self.n_zones
        mz = self.mass_zones
        m = mz.size
        a = np.zeros((n + m, n + m))
        a[:n, :n] = self.system_matrix(g_facade_w_per_k)
        g_am = self.g_air_mass_w_per_k[mz]
        c_m = self.c_mass_j_per_k[mz]
        a[mz, n + np.arange(m)] = g_am / self.c_j_per_k[mz]
        a[n + np.arange(m), mz] = g_am / c_m
        a[n + np.arange(m), n + np.arange(m)] = -(g_am + self.g_mass_out_w_per_k[mz]) / c_m
        b_u = np.zeros((n + m, n))
        b_u[:n] = np.diag(self.g_flow_w_per_k / self.c_j_per_k)
        return a, b_u

    def exogenous(self, gains_w: np.ndarray, g_facade_w_per_k: np.ndarray, t_out_c: float) -> np.ndarray:
        """e (n_s,) of :meth:`state_space` for held gains (n,), facade U·A (n,) and outdoor temperature."""
        mz = self.mass_zones
        e_air = (gains_w + g_facade_w_per_k * t_out_c + self.q_boundary_w) / self.c_j_per_k
        if mz.size == 0:
            return np.asarray(e_air)
        e_mass = self.g_mass_out_w_per_k[mz] * t_out_c / self.c_mass_j_per_k[mz]
        return np.concatenate([e_air, e_mass])

    def system_matrix(self, g_facade_w_per_k: np.ndarray | None = None) -> np.ndarray:
        """Return A (n_zones, n_zones) of dT/dt = A T + diag(g_flow/C) Tu + exogenous/C.

        ``g_facade_w_per_k`` (n_zones,) overrides the nominal facade U·A (an open window). The air only:
        a mass node is held at its temperature (its U·A to the air is among the losses).
        """
        g_fac = self.g_facade_w_per_k if g_facade_w_per_k is None else g_facade_w_per_k
        loss = (
            self.g_flow_w_per_k
            + g_fac
            + self.g_boundary_w_per_k
            + self.g_wall_w_per_k.sum(axis=1)
            + self.g_air_mass_w_per_k
        )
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
                                           (+ air ↔ mass, the mass held at its temperature)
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
    c_m, g_am, g_mo = (
        np.array([getattr(z.mass, a) if z.mass is not None else 0.0 for z in scn.zones])
        for a in ("c_j_per_k", "ua_air_w_per_k", "ua_out_w_per_k")
    )
    return ThermalNetwork(names, c, g_flow, g_wall, g_bnd, q_bnd, g_fac, c_m, g_am, g_mo)


def local_model(net: ThermalNetwork, zone: str) -> LocalModel:
    """Extract the view of one zone: own coefficients and wall conductances to its neighbours."""
    i = net.zones.index(zone)
    row = net.g_wall_w_per_k[i]
    js = [j for j in np.flatnonzero(row > 0.0).tolist() if j != i]  # one pass over the row, not n
    nb = tuple(net.zones[j] for j in js)
    g_nb = np.array(row[js], dtype=float)
    g_loss = float(
        net.g_flow_w_per_k[i]
        + net.g_facade_w_per_k[i]
        + net.g_boundary_w_per_k[i]
        + g_nb.sum()
        + net.g_air_mass_w_per_k[i]
    )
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
