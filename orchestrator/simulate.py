"""The whole building in one process, step by step in the order of the distributed runtime.

The plant's side of each step is ``plant_sim.lockstep.Lockstep``, the same object the plant node runs;
the zones are the same controller objects the zone nodes run.

Per step k (design.md, "One step over Zenoh"): the plant's state(k) goes to every zone; every zone
solves with its neighbours' plans of k−1 and publishes plan(k); every zone re-solves with the
neighbours' plan(k) and sends command(k); the plant integrates over dt and records. Plans are handed
over in memory here, over Zenoh in ``zonempc run``; the zone logic is the same object either way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from building.scenario import ControllerSettings, Scenario
from building.scenario.series import Series, compile_series, forecast_window, horizon_extra
from building.scenario.thermal import network_from_scenario
from plant_sim.lockstep import Lockstep
from plant_sim.timeseries import Recorder
from zone_controller.batch import BatchStepper
from zone_controller.controller import NeighbourPlan
from zone_controller.factory import ZoneController, make_zone_controller

__all__ = ["SimResult", "forecast_window", "horizon_extra", "make_zones", "plan_steps", "simulate"]


@dataclass
class SimResult:
    scenario: Scenario
    recorder: Recorder
    series: Series
    plans: dict[str, np.ndarray] | None = None  # predicted trajectories at chosen steps (plans.npz)
    interrupted: bool = False  # Ctrl-C: the recorder holds the steps done (rec.n_done)
    engine: dict[str, Any] | None = None  # the plant engine's statistics (Lockstep.finish)


def plan_steps(scn: Scenario, series: Series) -> list[int]:
    """Steps worth a predictions plot (paper Fig. 5): before the first occupancy start, else before the
    first setpoint change, of any zone; four steps spread over the horizon before it."""
    occ = series.occupancy[: scn.n_steps]
    sp = series.setpoint_c[: scn.n_steps]
    starts = np.flatnonzero(np.diff(occ, axis=0).max(axis=1) > 0) + 1
    if starts.size == 0:
        starts = np.flatnonzero(np.abs(np.diff(sp, axis=0)).max(axis=1) > 0) + 1
    if starts.size == 0:
        return []
    ks = int(starts[0])
    return sorted({k for k in (ks - 14, ks - 9, ks - 5, ks - 1) if 0 <= k < scn.n_steps})


def make_zones(scn: Scenario, settings: dict[str, ControllerSettings] | None = None) -> list[ZoneController]:
    """One controller per zone (GPC or PID by its settings), with optional per-zone overrides."""
    settings = settings or {}
    net = network_from_scenario(scn)  # once for the building, not once per zone
    return [make_zone_controller(z, scn, settings.get(z), net=net) for z in scn.zone_names]


def simulate(
    scn: Scenario,
    *,
    settings: dict[str, ControllerSettings] | None = None,
    central: bool = False,
    progress: Callable[[int], None] | None = None,
    progress_every: int = 500,
    batch: bool = True,
) -> SimResult:
    """Run ``scn`` in-process; ``progress(n)`` is called with the number of steps done every few steps.

    ``central=True`` replaces the zone controllers by one centralised MPC (orchestrator.central).
    ``batch``: step the GPC zones of one shape as batches (``zone_controller.batch``; the same
    results, bit for bit); False steps every zone alone, as the zone nodes do.
    """
    series = compile_series(scn, horizon_extra(scn, (settings or {}).values()))
    names = scn.zone_names
    if central:
        from orchestrator.central import make_central_zones

        zones: Sequence[ZoneController] = make_central_zones(scn, series.setpoint_c, series.occupancy)
    else:
        zones = make_zones(scn, settings)
    idx = {z: i for i, z in enumerate(names)}
    nb_idx = [np.array([idx[n] for n in zl.neighbours], dtype=int) for zl in zones]
    stepper = BatchStepper(zones, names) if batch and not central else None
    lock = Lockstep(scn, series=series, n_forecast=max(zl.n_pred for zl in zones))
    plans_prev: Mapping[str, NeighbourPlan | None] = dict.fromkeys(names)
    want = set(plan_steps(scn, series))
    cap_k: list[int] = []
    cap_zone: list[str] = []
    cap_pred: list[np.ndarray] = []
    cap_cand: list[np.ndarray] = []
    cap_shift: list[int] = []
    interrupted = False
    try:
        while not lock.done:
            k, t_room, fc = lock.open()
            t_s = k * scn.dt_s  # what the plant node sends as State.t_s
            if stepper is not None:
                stepper.begin(k, t_s, t_room, fc)
                plans = stepper.plan(plans_prev)
                commands = stepper.command(plans)
            else:
                for zi, zl in enumerate(zones):
                    zl.begin(k, t_s, t_room[zi], t_room[nb_idx[zi]], fc)
                plans = {zl.zone: zl.plan(plans_prev) for zl in zones}  # plans of k−1 are used shifted by one
                commands = {zl.zone: zl.command(plans) for zl in zones}
            lock.close(commands)
            lock.record()
            if k in want:
                for zl in zones:
                    cand = stepper.y_cand(zl.zone) if stepper is not None else getattr(zl, "y_cand", None)
                    pred = np.array(plans[zl.zone].t_pred_c, dtype=float)  # (n_pred,)
                    cap_k.append(k)
                    cap_zone.append(zl.zone)
                    cap_pred.append(pred)
                    cap_cand.append(cand.copy() if cand is not None else pred[:, None])
                    cap_shift.append(commands[zl.zone].shift)
            plans_prev = plans
            if progress is not None and (k + 1) % progress_every == 0:
                progress(k + 1)
    except KeyboardInterrupt:  # Ctrl-C: keep what was done; the caller writes it
        interrupted = True
    finally:
        engine_stats = lock.finish()
    if progress is not None and not interrupted:
        progress(scn.n_steps)
    captured = None
    if cap_k and len({c.shape for c in cap_cand}) == 1:
        captured = {
            "k": np.array(cap_k),
            "zone": np.array(cap_zone, dtype=str),
            "t_pred_c": np.array(cap_pred),
            "t_pred_cand_c": np.array(cap_cand),
            "shift": np.array(cap_shift),
        }
    return SimResult(scn, lock.rec, series, captured, interrupted, engine_stats)
