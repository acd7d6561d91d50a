"""Writing a run directory: time series CSV, KPI JSON, the scenario used, and run metadata.

Layout of ``--out DIR``::

    timeseries.csv   one row per step (building.timeseries)
    kpis.json        orchestrator.kpi.compute_kpis
    scenario.toml    the scenario text the run used
    run.json         command, controller, scenario name, steps, wall time
"""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

import numpy as np

from building.scenario import Scenario
from building.timeseries import Recorder
from orchestrator.kpi import Trace, compute_kpis

__all__ = ["kpis_of", "trace_of", "write_run"]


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
    )


def kpis_of(scn: Scenario, rec: Recorder) -> dict[str, Any]:
    return compute_kpis(trace_of(scn, rec))


def write_run(out: Path, scn: Scenario, rec: Recorder, meta: dict[str, Any]) -> dict[str, Any]:
    """Write the run directory and return the KPIs."""
    out.mkdir(parents=True, exist_ok=True)
    rec.write_csv(out / "timeseries.csv")
    kpis = kpis_of(scn, rec)
    (out / "kpis.json").write_text(json.dumps(kpis, indent=2) + "\n")
    if scn.text:
        (out / "scenario.toml").write_text(scn.text)
    info = {
        "scenario": scn.name,
        "source": scn.source,
        "dt_s": scn.dt_s,
        "n_steps": scn.n_steps,
        "steps_done": rec.n_done,
        "zones": list(scn.zone_names),
        "python": platform.python_version(),
        **meta,
    }
    (out / "run.json").write_text(json.dumps(info, indent=2) + "\n")
    return kpis
