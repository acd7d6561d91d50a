"""A year of 500 s steps (63,072) of the default six-office building through ``simulate``.

Target (issue 2): under 15 s on the project machine (2 cores). Prints, never asserts:

    python benchmarks/simulate_year.py [--steps N] [--scenario NAME]
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import tempfile
import time
from pathlib import Path

from building.scenario import DEFAULT_SCENARIO, load_scenario
from orchestrator.results import write_run
from orchestrator.simulate import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=63_072)
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO)
    args = ap.parse_args()
    scn = load_scenario(args.scenario)
    scn = dc.replace(scn, duration_s=args.steps * scn.dt_s)
    t0 = time.perf_counter()
    res = simulate(scn)
    t_sim = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        t1 = time.perf_counter()
        write_run(Path(d), scn, res.recorder, {"command": "benchmark"})
        t_write = time.perf_counter() - t1
    n = scn.n_steps
    nz = len(scn.zones)
    print(f"scenario {scn.name}: {n} steps x {nz} zones")
    per_zone_us = 1e6 * t_sim / n / nz
    print(f"simulate loop  : {t_sim:7.2f} s  ({n / t_sim:,.0f} steps/s, {per_zone_us:.1f} us per zone-step)")
    print(f"write CSV+KPIs : {t_write:7.2f} s")
    print(f"total          : {t_sim + t_write:7.2f} s   target < 15 s  ratio {(t_sim + t_write) / 15:.2f}")


if __name__ == "__main__":
    main()
