"""Controllers on EnergyPlus's small office against EnergyPlus's own ideal thermostat (printed).

For the January and the July week (``eplus-small-office``, ``eplus-small-office-july``), in one
process each (``orchestrator.compare.compare``, the same engine as ``zonempc run``): the
scenario's decoupled GPC on its geometric first-order models, the PID baseline, optionally the
centralised MPC; and the energy reference, the ideal loads on EnergyPlus's dual-setpoint thermostat
(the zones' heating setpoints, the IDF's cooling schedule ``CLGSETP_SCH``). Per controller: heat
and cold the ideal loads reported [kWh], the discomfort of docs/kpis.md (|T − w| beyond 0.5 K while
occupied) and its part below the setpoint [K·h], and the worst shortfall below the setpoint in the
first hour of occupancy [K] (peak deviation after occupancy start).

Usage: ``python benchmarks/eplus_compare.py [--days 7] [--controllers gpc,pid]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

from building.scenario import load_scenario
from orchestrator.compare import compare, parse_controllers
from orchestrator.results import recorder_from_csv
from plant_sim.energyplus.engine import from_scenario


def figures(t_room: np.ndarray, sp: np.ndarray, occ: np.ndarray, dt_s: float) -> tuple[float, float, float]:
    """(discomfort K·h, below-setpoint K·h, worst shortfall in the first hour of occupancy K)."""
    h = dt_s / 3600.0
    e = t_room - sp
    dis = float(np.sum(occ * np.maximum(0.0, np.abs(e) - 0.5)) * h)
    below = float(np.sum(occ * np.maximum(0.0, -e - 0.5)) * h)
    starts = np.flatnonzero(np.diff(occ[:, 0]) > 0) + 1  # the same schedule in every zone
    n_hour = round(3600.0 / dt_s)
    short = max((float(np.max(-e[k : k + n_hour])) for k in starts), default=float("nan"))
    return dis, below, max(short, 0.0)


def row(name: str, *values: float) -> None:
    print(f"{name:18s}", *(f"{v:13.2f}" for v in values))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=7.0)
    ap.add_argument("--controllers", default="gpc,pid")
    args = ap.parse_args()
    names = parse_controllers(args.controllers)
    heads = ("heat kWh", "cool kWh", "discomf K·h", "below w K·h", "start short K", "wall s")
    for builtin in ("eplus-small-office", "eplus-small-office-july"):
        scn = dataclasses.replace(load_scenario(builtin), duration_s=args.days * 86400.0)
        start = scn.calendar.start_date if scn.calendar else "?"
        print(f"\n{builtin}: {scn.n_steps} steps from {start}")
        print(f"{'':18s}", *(f"{h:>13s}" for h in heads))
        with tempfile.TemporaryDirectory(prefix="zonempc-eplus-cmp-") as tmp:
            for name in names:
                t0 = time.perf_counter()
                k = compare(scn, [name], Path(tmp))[name]
                wall = time.perf_counter() - t0
                num = recorder_from_csv(Path(tmp) / name / "timeseries.csv", scn.dt_s).num
                dis, below, short = figures(num["t_room_c"], num["setpoint_c"], num["occupancy"], scn.dt_s)
                row(name, k["total"]["heating_kwh"], k["total"]["cooling_kwh"], dis, below, short, wall)
            t0 = time.perf_counter()
            ideal = from_scenario(scn, scn.n_steps, 1, thermostat_cooling="CLGSETP_SCH")
            st = ideal.run_free()
            wall = time.perf_counter() - t0
            t = np.arange(scn.n_steps) * scn.dt_s
            sp = np.array([z.setpoint_c.sample(t) for z in scn.zones]).T
            occ = np.array([z.occupancy.sample(t) for z in scn.zones]).T
            dis, below, short = figures(ideal.t_room_c, sp, occ, scn.dt_s)
            heat = sum(st["ideal_loads_heating_kwh"].values())
            cool = sum(st["ideal_loads_cooling_kwh"].values())
            row("ideal thermostat", heat, cool, dis, below, short, wall)


if __name__ == "__main__":
    main()
