"""EnergyPlus as the plant: the January week of ``eplus-small-office``, distributed and in-process.

Prints (never asserts; the machine is shared and noisy):

* ``zonempc run`` as a user runs it (``orchestrator.launch.run_distributed``: a router in this process,
  the plant with its EnergyPlus worker and five zone processes over loopback TCP): the whole wall time
  (start-up included: Python, EnergyPlus's conversion and warm-up days, the zones' tokens), the nodes'
  start-up, the plant's stepping rate from State(0) to the last step, failsafe steps and QP fallbacks,
  the plant's peak memory;
* ``simulate`` (one process, the same engine): wall time and steps/s;
* the largest difference between the two trajectories (EnergyPlus is deterministic);
* against EnergyPlus's own ideal thermostat (``zonempc compare``'s ``thermostat``: the ideal loads on
  a dual-setpoint thermostat, the zones' comfort range as its setpoints; the energy reference): the
  heat and cold the ideal loads reported [kWh], the discomfort of docs/kpis.md against the comfort
  range [K·h] and the worst deviation in the first hour of occupancy [K].

Usage: ``python benchmarks/eplus_week.py [--days 7] [--start 2006-01-09]`` (``--start`` a Monday;
``--days 364 --start 2006-01-02`` is the year). Targets (issue 12): the January week distributed
in < 30 s, a year in < 10 min.
"""

from __future__ import annotations

import argparse
import datetime as dt
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from building.scenario import builtin_text, parse_scenario
from orchestrator.compare import thermostat_run
from orchestrator.launch import RunError, run_distributed
from orchestrator.results import engine_kpis, kpis_of, recorder_from_csv
from orchestrator.simulate import simulate


def scenario_text(days: float, start: dt.date) -> str:
    text = builtin_text("eplus-small-office")
    text = re.sub(r"(?m)^duration_s\s*=.*$", f"duration_s = {days * 86400.0:.1f}", text)
    text = re.sub(r'(?m)^start_date = "[^"]*"', f'start_date = "{start.isoformat()}"', text)
    text = re.sub(
        r"start_month = \d+, start_day = \d+", f"start_month = {start.month}, start_day = {start.day}", text
    )
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=7.0, help="run length [days] (default 7)")
    ap.add_argument("--start", default="2006-01-09", help="the first day, a Monday (default 2006-01-09)")
    ap.add_argument("--no-simulate", action="store_true", help="skip the in-process run and the reference")
    args = ap.parse_args()
    start = dt.date.fromisoformat(args.start)
    text = scenario_text(args.days, start)

    with tempfile.TemporaryDirectory(prefix="zonempc-eplus-bench-") as tmp:
        scn_file = Path(tmp) / "eplus.toml"
        scn_file.write_text(text)
        scn = parse_scenario(text, str(scn_file))
        print(
            f"scenario {scn.name}: {len(scn.zones)} zones, {scn.n_steps} steps of {scn.dt_s:g} s from {start}"
        )
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        try:
            meta = run_distributed(
                scn,
                out,
                building="eplusbench",
                wait_s=120.0,
            )
        except RunError:
            for log in sorted((out / "logs").glob("*.log")):
                tail = log.read_text(errors="replace").splitlines()[-25:]
                print(f"===== {log.name} (last lines)", *tail, sep="\n")
            raise
        wall = time.perf_counter() - t0
        p = meta["plant"]
        rec = recorder_from_csv(out / "timeseries.csv", scn.dt_s)
        fallbacks = sum(s == "fallback" for row in rec.text["qp_status"][: rec.n_done] for s in row)
        print(
            f"distributed (zonempc run): {wall:7.2f} s wall in all (targets: a week < 30 s, a year < 10 min);"
            f" nodes up in {meta['startup_s']:.2f} s; stepping {p['steps_per_s']:.0f} steps/s"
            f" ({p['wall_s']:.2f} s for {p['steps_done']} steps)"
        )
        print(
            f"failsafe steps {sum(p['failsafe_steps'].values())}, QP fallbacks {fallbacks},"
            f" plant peak RSS {p['peak_rss_mb']:.0f} MB (its EnergyPlus worker not included)"
        )
        if args.no_simulate:
            return
        t0 = time.perf_counter()
        ref = simulate(scn)
        sim_s = time.perf_counter() - t0
        print(
            f"simulate (1 process):      {sim_s:7.2f} s wall"
            f" ({scn.n_steps / sim_s:.0f} steps/s, start-up included)"
        )
        r = ref.recorder
        diff = max(
            float(np.max(np.abs(rec.num[f] - r.num[f][: rec.n_done]))) for f in ("t_room_c", "t_supply_c")
        )
        print(f"max |distributed - simulate|: {diff:.2e} K (CSV has 12 significant digits)")

        t0 = time.perf_counter()
        th_rec, th_stats = thermostat_run(scn)
        print(f"ideal thermostat (EnergyPlus alone, free-running): {time.perf_counter() - t0:.2f} s wall")
        print(f"{'':24s} {'heat kWh':>9s} {'cool kWh':>9s} {'discomfort K·h':>15s} {'start dev K':>12s}")
        for name, rr, stats in (
            ("decoupled GPC (zones)", rec, ref.engine),
            ("ideal thermostat", th_rec, th_stats),
        ):
            k = engine_kpis(kpis_of(scn, rr), stats)["total"]
            print(
                f"{name:24s} {k['heating_kwh']:9.1f} {k['cooling_kwh']:9.1f} {k['discomfort_kh']:15.2f}"
                f" {k['start_dev_k']:12.2f}"
            )


if __name__ == "__main__":
    main()
