"""Distributed lockstep vs in-process simulation for the default building (printed, not asserted).

Measures, for the default scenario stretched to ``--days`` days:

* steps/s of ``orchestrator.simulate.simulate`` (one process) and of the distributed lockstep run
  (router in this process, the plant and six zone processes over loopback TCP), counted by the plant
  from State(0) to the last step (start-up excluded);
* messages per step: published by the plant and the zones, and delivered to them;
* CPU per step of every process (all its threads, from getrusage; the plant over its stepping loop,
  a zone over its steps, sampled every 32) and context switches per step: on two cores the
  lockstep is CPU-bound, so the sum against 2 x the wall time per step says how busy the cores were;
* peak memory (VmHWM from /proc/<pid>/status) of every process, as reported by each node at exit;
* whether the distributed trajectory equals simulate's (max abs difference).

The machine is noisy (other tenants): compare variants by alternating runs, not one run each.
Usage: ``python benchmarks/distributed_step.py [--days 5] [--deadline-s 2]``.
Targets (issue): >= 1,000 steps/s lockstep, each zone process <= 120 MB.
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
import time
from pathlib import Path

import numpy as np

from building.scenario import DEFAULT_SCENARIO, builtin_text, parse_scenario
from building.transport.proc import cpu_s
from orchestrator.launch import RunError, run_distributed
from orchestrator.results import recorder_from_csv
from orchestrator.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=5.0, help="scenario length [days] (default 5)")
    ap.add_argument("--deadline-s", type=float, default=2.0)
    args = ap.parse_args()

    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {args.days * 86400.0:.1f}", builtin_text(DEFAULT_SCENARIO)
    )
    scn = parse_scenario(text, f"benchmark:{DEFAULT_SCENARIO}")
    print(f"scenario {scn.name}: {len(scn.zones)} zones, {scn.n_steps} steps of {scn.dt_s:g} s")

    simulate(parse_scenario(text, "warm-up"))
    t0 = time.perf_counter()
    ref = simulate(scn)
    sim_s = time.perf_counter() - t0
    print(f"simulate (1 process):        {scn.n_steps / sim_s:8.0f} steps/s  ({sim_s:.2f} s)")

    with tempfile.TemporaryDirectory(prefix="zonempc-bench-") as tmp:
        out = Path(tmp) / "run"
        cpu0 = cpu_s()
        try:
            meta = run_distributed(
                scn,
                out,
                building="bench",
                deadline_s=args.deadline_s,
            )
        except RunError:
            for log in sorted((out / "logs").glob("*.log")):  # before the temporary directory goes
                tail = log.read_text(errors="replace").splitlines()[-25:]
                print(f"===== {log.name} (last lines)", *tail, sep="\n")
            raise
        cpu_orch = cpu_s() - cpu0
        p = meta["plant"]
        n = p["steps_done"]
        print(
            f"distributed lockstep:   {p['steps_per_s']:8.0f} steps/s  ({p['wall_s']:.2f} s for {n} steps;"
            f" nodes up in {meta['startup_s']:.2f} s)"
        )
        zs = meta["zones"]
        pub = p["messages_out"] + sum(z["msgs_out"] for z in zs.values())
        recv = p["messages_in"] + sum(z["msgs_in"] for z in zs.values())
        print(
            f"messages per step:           {pub / n:.1f} published (1 state + 1 plan and 1 command per zone),"
            f" {recv / n:.1f} delivered to the nodes"
        )
        win = {z: st["cpu_window"] for z, st in zs.items()}
        cpu_z = {z: w["cpu_s"] / max(1, w["steps"]) * 1e6 for z, w in win.items()}
        ctx_z = sum(w["ctx_switches"] / max(1, w["steps"]) for w in win.values())
        cpu_p = p["cpu_run_s"] / n * 1e6
        print(
            f"CPU per step (all threads):  plant {cpu_p:.0f} us, zones {sum(cpu_z.values()):.0f} us,"
            f" total {cpu_p + sum(cpu_z.values()):.0f} us on {os.cpu_count()} CPUs"
            f" (wall {1e6 / p['steps_per_s']:.0f} us per step)"
        )
        print(f"context switches per step:   plant {p['ctx_switches_run'] / n:.1f}, zones {ctx_z:.1f}")
        print(
            f"orchestrator + router:       {cpu_orch / n * 1e6:.0f} us per step"
            " (whole run, start-up and shut-down included)"
        )
        print(f"peak RSS (VmHWM), CPU/step:  plant {p['peak_rss_mb']:.1f} MB")
        for z, st in zs.items():
            print(f"                             zone {z:8s} {st['peak_rss_mb']:.1f} MB  {cpu_z[z]:.0f} us")
        rec = recorder_from_csv(out / "timeseries.csv", scn.dt_s)
        r = ref.recorder
        diff = max(
            float(np.max(np.abs(rec.num[f] - r.num[f][: rec.n_done]))) for f in ("t_room_c", "t_supply_c")
        )
        stale = sum(z["stale_plans"] for z in zs.values())
        print(
            f"max |distributed - simulate|: {diff:.2e} (CSV has 12 significant digits); failsafe steps "
            f"{sum(p['failsafe_steps'].values())}, stale plans {stale}"
        )


if __name__ == "__main__":
    main()
