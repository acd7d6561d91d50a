"""Identification timings (printed, not asserted).

* the fit: ARX orders 1–3 of every zone of a 6-zone building, 14 days of 10-min samples (2016 per
  zone: 10.5 days fitted, 3.5 held out), each order scored by its n_pred-step prediction error, and
  the choice (``orchestrator.identify.identify``); median of ``--repeat`` runs. Target (issue): < 2 s;
* with ``--experiment``: the excitation experiment through the distributed runtime (``zonempc identify``
  without ``--in-process``) against ``zonempc run`` of the same scenario for the same days: steps/s of
  each as the plant counts them (State(0) to the last step). Target: the experiment at run's throughput.

Usage: ``python benchmarks/identify.py [--repeat 5] [--experiment --days 4]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from building.scenario import builtin_text, load_scenario, parse_scenario
from building.scenario.experiment import Excitation
from orchestrator.identify import experiment_scenario, identify, trend_from_recorder


def _fit_benchmark(repeat: int) -> None:
    from building.scenario.series import compile_series
    from orchestrator.simulate import simulate

    text = builtin_text("paper-six-offices-mass").replace("dt_s = 500.0", "dt_s = 600.0", 1)
    scn = parse_scenario(text, "builtin-10min")
    exp = experiment_scenario(scn, 14, Excitation(seed=0))
    rec = simulate(exp).recorder
    gains = compile_series(exp).gains_w[: exp.n_steps]
    trend = trend_from_recorder(
        exp.zone_names, exp.dt_s, rec.t_out_c, rec.num["t_room_c"], rec.num["t_supply_c"], gains
    )
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = identify(scn, trend)
        times.append(time.perf_counter() - t0)
    days = trend.n * trend.dt_s / 86400
    print(f"data: {len(scn.zone_names)} zones x {trend.n} samples of {trend.dt_s:g} s ({days:g} days)")
    print(
        f"fit of 6 zones x orders 1-3 with order selection: median {statistics.median(times):.3f} s"
        f" (min {min(times):.3f} s, {repeat} runs), target < 2 s"
    )
    print("chosen orders: " + ", ".join(f"{s.zone} {s.chosen.order}" for s in res.selections))


def _experiment_benchmark(days: float) -> None:
    from orchestrator.launch import run_distributed

    scn = load_scenario("paper-six-offices-mass")
    text = scn.text.replace("duration_s = 172800.0", f"duration_s = {days * 86400.0!r}", 1)
    run_scn = parse_scenario(text, "bench-run")
    exp = experiment_scenario(scn, days, Excitation(seed=0))
    for label, s in (("run (GPC)", run_scn), ("identify experiment", exp)):
        with tempfile.TemporaryDirectory() as d:
            meta = run_distributed(
                s,
                Path(d) / "out",
                building=f"bench-{int(time.time() * 1000) % 100000}",
            )
            p = meta["plant"]
            rate = p.get("steps_per_s", float("nan"))
            print(f"{label:20s}: {p.get('steps_done')} steps, {rate:,.0f} steps/s distributed")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--experiment", action="store_true", help="also time the distributed experiment")
    ap.add_argument("--days", type=float, default=4.0, help="days of the experiment benchmark")
    a = ap.parse_args()
    _fit_benchmark(a.repeat)
    if a.experiment:
        _experiment_benchmark(a.days)


if __name__ == "__main__":
    main()
