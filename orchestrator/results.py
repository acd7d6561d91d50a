"""Writing a run directory: time series CSV, KPI JSON, the scenario used, and run metadata.

Layout of ``--out DIR``::

    timeseries.csv   one row per step (plant_sim.timeseries)
    kpis.json        orchestrator.kpi.compute_kpis
    scenario.toml    the scenario text the run used
    run.json         command, controller, scenario name, steps, wall time

``zonempc run`` writes ``run.json`` twice: when the run starts (:func:`start_run`, ``"finished": false``,
no steps) and when it ends (with the KPIs). A run whose orchestrator or plant was killed keeps the first
one, its partial ``timeseries.csv`` and no ``kpis.json``; ``zonempc report`` computes the KPIs of the
steps on disk and keeps what the first ``run.json`` says (cli_compare).

``run.json``'s ``controller`` says what ran in the zones. ``zonempc simulate`` and ``zonempc run`` take it
from the scenario's controller settings (:func:`controller_meta`): ``"gpc"`` or ``"pid"`` when every
zone runs that controller; a building that mixes them gets ``"mixed: gpc 4, pid 2"`` (zones per kind)
and a ``zone_controllers`` object ``{zone: kind}`` naming which zone runs which. ``zonempc compare``
writes the compared controller's name (``gpc``, ``gpc-nodecoupling``, ``pid``, ``pid-ff``, ``pid-os``,
``central``, …), the same in every zone.
"""

from __future__ import annotations

import json
import platform
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from building.scenario import Scenario
from orchestrator.kpi import Trace, compute_kpis
from plant_sim.timeseries import Recorder, read_csv

__all__ = [
    "EVENT_WINDOW_S",
    "comfort_of",
    "controller_meta",
    "engine_kpis",
    "finish_run",
    "kpis_of",
    "recorder_from_csv",
    "start_run",
    "trace_of",
    "write_run",
]

EVENT_WINDOW_S = 4 * 3600.0  # peak deviation and settling time are measured over 4 h after each event


def trace_of(scn: Scenario, rec: Recorder) -> Trace:
    """KPI input from a recorder (only the recorded rows)."""
    n = rec.n_done
    events = tuple(sorted({e.t_s for e in scn.outdoor_steps} | {w.start_s for w in scn.windows}))
    return Trace(
        dt_s=scn.dt_s,
        t_s=rec.t_s[:n],
        zones=rec.zones,
        t_room_c=rec.num["t_room_c"][:n],
        setpoint_c=rec.num["setpoint_c"][:n],
        occupancy=rec.num["occupancy"][:n],
        t_supply_c=rec.num["t_supply_c"][:n],
        airflow_m3_per_h=np.array([z.airflow_m3_per_h for z in scn.zones]),
        rho_kg_per_m3=scn.physics.rho_kg_per_m3,
        cp_j_per_kgk=scn.physics.cp_j_per_kgk,
        compute_s=rec.num["compute_s"][:n],
        events_s=events,
        **comfort_of(scn, rec.t_s[:n]),
    )


def comfort_of(scn: Scenario, t_s: np.ndarray) -> dict[str, np.ndarray]:
    """The comfort range of the zones that give one (``comfort_min_c``, ``comfort_max_c``, (n, nz) each,
    the setpoint in the zones that do not), as ``Trace`` keywords; {} when no zone gives one."""
    if all(z.comfort_min_c is None and z.comfort_max_c is None for z in scn.zones):
        return {}
    t = np.asarray(t_s, dtype=float)
    lo = np.array([z.comfort_range[0].sample(t) for z in scn.zones]).T.reshape(t.size, len(scn.zones))
    hi = np.array([z.comfort_range[1].sample(t) for z in scn.zones]).T.reshape(t.size, len(scn.zones))
    return {"comfort_min_c": lo, "comfort_max_c": hi}


def controller_meta(scn: Scenario) -> dict[str, Any]:
    """run.json's ``controller`` from each zone's controller kind (``scn.zones[i].controller.kind``).

    ``{"controller": "gpc"}`` or ``{"controller": "pid"}`` when every zone runs that kind; a mix gives
    ``{"controller": "mixed: gpc 4, pid 2", "zone_controllers": {zone: kind, ...}}`` (kinds in
    alphabetical order, zones in scenario order). An identification experiment (``[excitation]``) is
    ``{"controller": "excitation (rbs)"}``; identified models add ``"models": {zone: "order 2", ...}``.
    """
    if scn.excitation is not None:
        return {"controller": f"excitation ({scn.excitation.kind})"}
    extra: dict[str, Any] = {"models": {m.zone: f"order {m.na}" for m in scn.models}} if scn.models else {}
    kinds = {z.name: z.controller.kind for z in scn.zones}
    counts = Counter(kinds.values())
    if len(counts) == 1:
        return {"controller": next(iter(counts)), **extra}
    mix = ", ".join(f"{kind} {n}" for kind, n in sorted(counts.items()))
    return {"controller": f"mixed: {mix}", "zone_controllers": kinds, **extra}


def kpis_of(scn: Scenario, rec: Recorder) -> dict[str, Any]:
    return compute_kpis(trace_of(scn, rec), window_s=EVENT_WINDOW_S)


def engine_kpis(kpis: dict[str, Any], engine: dict[str, Any] | None) -> dict[str, Any]:
    """``kpis`` with the heat an engine measured itself: for EnergyPlus the ideal loads' own heating
    and cooling [kWh] replace the supply-air estimate ρ·c_p·Q·(Tu − T(k)) per zone and in total
    (``settings.heat_source``: ``"ideal loads"``), which is kept under ``"supply_air_estimate"``;
    unchanged for the model (``settings.heat_source``: ``"supply air"``)."""
    kpis.setdefault("settings", {})["heat_source"] = "supply air"
    if not engine or "ideal_loads_heating_kwh" not in engine:
        return kpis
    heat, cool = engine["ideal_loads_heating_kwh"], engine["ideal_loads_cooling_kwh"]
    zones, total = kpis["zones"], kpis["total"]
    kpis["supply_air_estimate"] = {
        "zones": {
            z: {"heating_kwh": zones[z]["heating_kwh"], "cooling_kwh": zones[z]["cooling_kwh"]} for z in heat
        },
        "heating_kwh": total["heating_kwh"],
        "cooling_kwh": total["cooling_kwh"],
    }
    for z in heat:
        zones[z]["heating_kwh"], zones[z]["cooling_kwh"] = float(heat[z]), float(cool[z])
    total["heating_kwh"] = float(sum(heat.values()))
    total["cooling_kwh"] = float(sum(cool.values()))
    kpis["settings"]["heat_source"] = "ideal loads"
    return kpis


def _write_meta(
    out: Path,
    scn: Scenario,
    rec: Recorder,
    meta: dict[str, Any],
    *,
    keep_scenario: bool = False,
    engine: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """kpis.json, run.json and scenario.toml (kept if present and ``keep_scenario``) of a run."""
    kpis = engine_kpis(kpis_of(scn, rec), engine)
    (out / "kpis.json").write_text(json.dumps(kpis, indent=2) + "\n")
    if scn.text and not (keep_scenario and (out / "scenario.toml").exists()):
        (out / "scenario.toml").write_text(scn.text)
    (out / "run.json").write_text(json.dumps(_run_info(scn, rec.n_done, meta), indent=2) + "\n")
    return kpis


def _run_info(scn: Scenario, steps_done: int | None, meta: dict[str, Any]) -> dict[str, Any]:
    return {
        "scenario": scn.name,
        "source": scn.source,
        "dt_s": scn.dt_s,
        "n_steps": scn.n_steps,
        "steps_done": steps_done,
        "zones": list(scn.zone_names),
        "python": platform.python_version(),
        **meta,
    }


def start_run(out: Path, scn: Scenario, meta: dict[str, Any]) -> None:
    """``run.json`` of a run under way: ``meta`` with ``"finished": false`` and no steps yet."""
    info = _run_info(scn, None, {**meta, "finished": False})
    (out / "run.json").write_text(json.dumps(info, indent=2) + "\n")


def write_run(
    out: Path,
    scn: Scenario,
    rec: Recorder,
    meta: dict[str, Any],
    plans: dict[str, np.ndarray] | None = None,
    engine: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Write the run directory and return the KPIs; ``plans`` (optional) goes to plans.npz; ``engine``:
    the plant engine's statistics (``engine_kpis``)."""
    out.mkdir(parents=True, exist_ok=True)
    if plans:
        np.savez(out / "plans.npz", **plans)  # type: ignore[arg-type]  # numpy's stub: savez(file, *args, **kwds)
    rec.write_csv(out / "timeseries.csv")
    return _write_meta(out, scn, rec, meta, engine=engine)


def recorder_from_csv(path: Path, dt_s: float) -> Recorder:
    """A Recorder filled from a ``timeseries.csv`` written by ``Recorder.write_csv`` (all its rows)."""
    zones, t_s, t_out, num, text = read_csv(path)
    rec = Recorder(zones, len(t_s), dt_s)
    rec.t_s = t_s
    rec.t_out_c = t_out
    for f, arr in num.items():
        rec.num[f][:] = arr  # the columns are views of one block (Recorder): fill, do not replace
    for f, rows in text.items():
        rec.text[f] = rows
    rec.n_done = len(t_s)
    return rec


def finish_run(out: Path, scn: Scenario, meta: dict[str, Any]) -> dict[str, Any]:
    """Complete a run directory whose ``timeseries.csv`` another process wrote (the plant node).

    Reads the CSV back, computes the KPIs and writes ``kpis.json`` and ``run.json`` (and
    ``scenario.toml`` if missing). Returns the KPIs. The CSV may be partial (a killed plant's: the
    whole rows are read); ValueError when it holds no step.
    """
    rec = recorder_from_csv(out / "timeseries.csv", scn.dt_s)
    if rec.n_done == 0:
        raise ValueError("no step recorded")
    plant = out / "plant.json"
    engine = json.loads(plant.read_text()).get("engine") if plant.is_file() else None
    return _write_meta(out, scn, rec, meta, keep_scenario=True, engine=engine)
