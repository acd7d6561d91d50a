"""Per-zone controller step time: unconstrained path, 15-candidate shift search, and the QP path.

One zone-step is the zone's own compute in a step: begin (free response) + plan + command, as
recorded in ``compute_s`` by the in-process simulation (the waits for neighbours are not counted).
Printed, not asserted. Targets (issue 3): unconstrained <= 50 us median, with the shift <= 150 us,
QP path <= 1 ms median; the solver skipped in >= 90 % of the default scenario's zone-steps.

    python benchmarks/controller_step.py [--days 7]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses as dc

import numpy as np

from building.scenario import DEFAULT_SCENARIO, Scenario, load_scenario
from orchestrator.simulate import simulate
from plant_sim.timeseries import Recorder


def run(name: str, days: float, **override: object) -> tuple[Scenario, Recorder]:
    scn = load_scenario(name)
    scn = dc.replace(scn, duration_s=max(scn.duration_s, days * 86400.0))
    settings = {z.name: dc.replace(z.controller, **override) for z in scn.zones}
    return scn, simulate(scn, settings=settings).recorder


def show(label: str, t: np.ndarray, target_us: float) -> None:
    med, p99 = np.median(t) * 1e6, np.percentile(t, 99) * 1e6
    print(
        f"{label:40s} n={t.size:6d}  median {med:7.1f} us  p99 {p99:7.1f} us  "
        f"target {target_us:5.0f} us  ratio {med / target_us:.2f}"
    )


def skipped(rec: Recorder) -> str:
    cnt = collections.Counter(s for row in rec.text["qp_status"] for s in row)
    total = sum(cnt.values())
    pct = 100 * cnt["skipped"] / total
    return f"solver skipped in {cnt['skipped']}/{total} zone-steps ({pct:.1f} %) {dict(cnt)}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--days", type=float, default=7.0)
    args = ap.parse_args()
    _, rec = run(DEFAULT_SCENARIO, args.days, shift=False)
    show("unconstrained (default scenario, no shift)", rec.num["compute_s"].ravel(), 50)
    print(f"  default scenario: {skipped(rec)}  (target >= 90 %)")
    _, rec = run(DEFAULT_SCENARIO, args.days, shift=True)
    show("15-candidate shift (default, as it runs)", rec.num["compute_s"].ravel(), 150)
    _, rec = run("paper-constrained", args.days)
    qp = np.array([[s not in ("skipped",) for s in row] for row in rec.text["qp_status"]])
    show("QP path (paper-constrained, solver ran)", rec.num["compute_s"][qp], 1000)
    show("  same run, skipped steps", rec.num["compute_s"][~qp], 50)
    print(f"  paper-constrained: {skipped(rec)}")


if __name__ == "__main__":
    main()
