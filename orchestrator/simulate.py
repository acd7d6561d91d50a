"""The whole building in one process, step by step in the order of the distributed runtime.

Per step k (design.md, "One step over Zenoh"): the plant's state(k) goes to every zone; every zone
solves with its neighbours' plans of k−1 and publishes plan(k); every zone re-solves with the
neighbours' plan(k) and sends command(k); the plant integrates over dt and records. Plans are handed
over in memory here, over Zenoh in ``zonempc run``; the zone logic is the same object either way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from building.profiles import Series, compile_series
from building.scenario import ControllerSettings, Scenario
from building.thermal import network_from_scenario
from building.timeseries import Recorder
from plant_sim.thermal import CoupledPlant
from zone_controller.factory import ZoneController, make_zone_controller
from zone_controller.zone import NeighbourPlan

__all__ = ["SimResult", "forecast_window", "make_zones", "simulate"]


@dataclass
class SimResult:
    scenario: Scenario
    recorder: Recorder
    series: Series


def horizon_extra(scn: Scenario) -> int:
    """Steps of schedule needed beyond the run: the longest horizon plus shift candidates."""
    return max(z.controller.n_pred + z.controller.shift_candidates for z in scn.zones) + 2


def forecast_window(series: Series, scn: Scenario, k: int, n: int) -> np.ndarray:
    """Outdoor temperature the controllers see at k: T0(k … k+n−1), perfect or persistent (n,)."""
    if scn.forecast == "persistent":
        return np.full(n, series.t_out_c[k])
    return series.t_out_c[k : k + n]


def make_zones(
    scn: Scenario, series: Series, settings: dict[str, ControllerSettings] | None = None
) -> list[ZoneController]:
    """One controller per zone (GPC or PID by its settings), with optional per-zone overrides."""
    settings = settings or {}
    return [
        make_zone_controller(z, scn, series.setpoint_c[:, i], series.occupancy[:, i], settings.get(z))
        for i, z in enumerate(scn.zone_names)
    ]


def simulate(
    scn: Scenario,
    *,
    settings: dict[str, ControllerSettings] | None = None,
    central: bool = False,
    progress: Callable[[int], None] | None = None,
    progress_every: int = 500,
) -> SimResult:
    """Run ``scn`` in-process; ``progress(n)`` is called with the number of steps done every few steps.

    ``central=True`` replaces the zone controllers by one centralised MPC (orchestrator.central).
    """
    series = compile_series(scn, horizon_extra(scn))
    net = network_from_scenario(scn)
    names = scn.zone_names
    nz = len(names)
    plant = CoupledPlant(net, scn.dt_s, np.array([z.t_init_c for z in scn.zones]))
    if central:
        from orchestrator.central import make_central_zones

        zones: list = make_central_zones(scn, series.setpoint_c, series.occupancy)
    else:
        zones = make_zones(scn, series, settings)
    idx = {z: i for i, z in enumerate(names)}
    nb_idx = [np.array([idx[n] for n in zl.neighbours], dtype=int) for zl in zones]
    n_pred_max = max(zl.n_pred for zl in zones)
    rec = Recorder(names, scn.n_steps, scn.dt_s)
    plans_prev: dict[str, NeighbourPlan | None] = dict.fromkeys(names)
    t_supply = np.empty(nz)
    cols = {
        f: np.empty(nz)
        for f in ("t_supply_c", "v", "shift", "v_min", "v_max", "active", "stale", "compute_s")
    }
    zero = np.zeros(nz)
    for k in range(scn.n_steps):
        t_room = plant.t_room_c.copy()
        fc = forecast_window(series, scn, k, n_pred_max)
        for zi, zl in enumerate(zones):
            zl.begin(k, t_room[zi], t_room[nb_idx[zi]], fc)
        plans = {zl.zone: zl.plan(plans_prev) for zl in zones}  # plans of k−1 are used shifted by one
        modes, qps = [], []
        for zi, zl in enumerate(zones):
            c = zl.command(plans)
            t_supply[zi] = c.t_supply_c
            cols["t_supply_c"][zi] = c.t_supply_c
            cols["v"][zi] = c.v
            cols["shift"][zi] = c.shift
            cols["v_min"][zi] = c.v_min
            cols["v_max"][zi] = c.v_max
            cols["active"][zi] = c.active
            cols["stale"][zi] = c.stale
            cols["compute_s"][zi] = c.compute_s
            modes.append(c.mode)
            qps.append(c.qp_status)
        rec.record(
            k,
            float(series.t_out_c[k]),
            {
                "t_room_c": t_room,
                "setpoint_c": series.setpoint_c[k],
                "occupancy": series.occupancy[k],
                "failsafe": zero,
                **cols,
            },
            modes,
            qps,
        )
        plant.step(t_supply, float(series.t_out_c[k]), series.gains_w[k], series.facade_ua_w_per_k[k])
        plans_prev = plans
        if progress is not None and (k + 1) % progress_every == 0:
            progress(k + 1)
    if progress is not None:
        progress(scn.n_steps)
    return SimResult(scn, rec, series)
