"""Cost per zone from 6 to 1,000 zones: in-process and distributed (printed, never asserted).

For generated office grids (``building.scenario.generate``, the generator of ``campus-100`` and
``campus-1000``; 6 zones: 1 floor of 2 × 3) of ``--steps`` steps each, one run per size:

* in-process (``orchestrator.simulate.simulate``): steps/s and CPU per zone-step (process CPU, all
  threads), both from the end of the first step to the end of the run (set-up excluded); the zones
  stepped as batches (``zone_controller.batch``, simulate's default) and, paired with it
  (``--pairs N`` alternating runs, medians), one by one as the zone nodes step them (``--no-batch``:
  one by one only);
* distributed (``orchestrator.launch.run_distributed``: the plant and zone hosts of
  ``--zones-per-process`` zones over loopback TCP, secure with credentials made for the run unless
  ``--insecure``): steps/s as the plant counts them (from State(0), start-up excluded), the
  distributed ÷ in-process ratio, CPU per zone-step of the plant plus every host (all threads, over
  their stepping windows) divided by the zones, messages per step (published, delivered) and the
  peak RSS of a host divided by its zones;
* whether the distributed trajectories equal the in-process ones (max |difference|, CSV: 12 digits).

Targets (issue 16, this 2-core machine): 1,000 zones distributed ≥ 20 steps/s with ratio ≥ 0.3; 100
zones ≥ 150 steps/s; ≤ 5 MB RSS per zone in a host; CPU per zone-step flat within 2× from 6 to 1,000.
The machine is shared: the load average is printed with each size; compare by alternating runs.

    python benchmarks/scale.py [--sizes 6,100,1000] [--steps 144] [--zones-per-process 100] [--max-hosts 4]
                               [--pairs 1] [--no-batch]
                               [--distributed-sizes 6,100] [--no-distributed] [--insecure]
                               [--insecure-from N] [--deadline-s 30]
                               [--figure docs/figures/bench/scale.png]

The run of docs/performance.md: ``--steps 144 --zones-per-process 50 --distributed-sizes 6,100
--pairs 2 --figure docs/figures/bench/scale.png`` (about 4 minutes on the loaded machine). For an A/B
against another checkout, run its copy of this script and this one in turn (``--no-distributed``).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from building.scenario import Scenario, parse_scenario
from building.scenario.generate import generate_building
from building.transport.credentials import init_keys
from orchestrator.launch import RunError, run_distributed, zone_hosts
from orchestrator.results import recorder_from_csv
from orchestrator.simulate import SimResult, simulate

GRIDS = {6: (1, 2, 3), 100: (4, 5, 5), 1000: (10, 10, 10)}  # floors, rows, cols (campus-100/-1000)


@dataclass
class Row:
    zones: int
    steps: int
    sim_steps_s: float
    sim_us: float  # CPU per zone-step in-process [µs] (batched unless --no-batch)
    zones_us: float | None = None  # the same, the zones stepped one by one (paired with sim_us)
    zones_steps_s: float | None = None
    dist_steps_s: float | None = None
    dist_us: float | None = None  # CPU per zone-step distributed, plant + hosts [µs]
    plant_us: float | None = None  # the plant's part of dist_us [µs per zone-step]
    msgs_pub: float | None = None
    msgs_recv: float | None = None  # delivered by the bus (to the plant and the hosts, once per host)
    msgs_handed: float | None = None  # plans handed between the zones of one host (no bus)
    rss_per_zone_mb: float | None = None
    max_diff: float | None = None
    failsafe_steps: int | None = None  # zone-steps the plant held a command (a zone late or gone)
    note: str = ""


def scenario(n_zones: int, steps: int) -> Scenario:
    f, r, c = GRIDS[n_zones]
    dt_s = 600.0  # the generator's default step
    text = generate_building(f, r, c, name=f"campus-{n_zones}", dt_s=dt_s, days=steps * dt_s / 86400.0)
    scn = parse_scenario(text, f"benchmark:campus-{n_zones}")
    if scn.n_steps != steps:
        raise SystemExit(f"--steps {steps}: the scenario has {scn.n_steps} steps")
    return scn


def in_process(scn: Scenario, batch: bool = True) -> tuple[SimResult, float, float]:
    """(result, steps/s, CPU µs per zone-step), both from the end of step 1 to the end of the run."""
    marks: list[tuple[int, float, float]] = []

    def progress(n: int) -> None:
        marks.append((n, time.perf_counter(), time.process_time()))

    res = simulate(scn, progress=progress, progress_every=1, batch=batch)
    (n0, w0, c0), (n1, w1, c1) = marks[0], marks[-1]
    return res, (n1 - n0) / (w1 - w0), 1e6 * (c1 - c0) / (n1 - n0) / len(scn.zones)


def distributed(
    scn: Scenario, ref: SimResult, per_process: int, secure: bool, deadline_s: float, row: Row
) -> None:
    nz = len(scn.zones)
    with tempfile.TemporaryDirectory(prefix="zonempc-scale-") as tmp:
        out = Path(tmp) / "run"
        hosts = zone_hosts(scn.zone_names, per_process)
        creds = init_keys(Path(tmp) / "keys", "scale", scn.zone_names, zone_hosts=hosts) if secure else None
        try:
            meta = run_distributed(
                scn,
                out,
                building="scale",
                creds=creds,
                zones_per_process=per_process,
                deadline_s=deadline_s,
                log_level="WARNING",
            )
        except RunError as exc:
            row.note = f"distributed failed: {str(exc).splitlines()[0]}"
            for log in sorted((out / "logs").glob("*.log"))[:3]:
                tail = log.read_text(errors="replace").splitlines()[-8:]
                print(f"===== {log.name} (last lines)", *tail, sep="\n")
            return
        p = meta["plant"]
        zs = meta["zones"]
        n = p["steps_done"]
        row.dist_steps_s = p["steps_per_s"]
        row.failsafe_steps = sum(p["failsafe_steps"].values())
        row.msgs_pub = (p["messages_out"] + sum(z["msgs_out"] for z in zs.values())) / n
        groups0 = list(hosts.values()) if hosts else [[z] for z in scn.zone_names]
        host_st = [zs[g[0]].get("host") for g in groups0 if g[0] in zs]
        if host_st and all(h is not None for h in host_st):  # a host counts what its bus delivered
            row.msgs_recv = (p["messages_in"] + sum(h["states_in"] + h["plans_in"] for h in host_st)) / n
            row.msgs_handed = sum(h["plans_handed"] for h in host_st) / n
        else:  # one process per zone (or a host that does not count): each zone's own
            row.msgs_recv = (p["messages_in"] + sum(z["msgs_in"] for z in zs.values())) / n
        # a host's zones share its process: its CPU window and peak RSS are read from its first zone
        cpu_hosts = 0.0
        rss = []
        groups = list(hosts.values()) if hosts else [[z] for z in scn.zone_names]
        no_window = []
        for group in groups:
            st = zs.get(group[0])
            if st is None:
                row.note = f"no statistics of zone {group[0]}"
                return
            rss.append(st["peak_rss_mb"] / len(group))
            w = st["cpu_window"]
            if w is None or w["steps"] < 1:
                no_window.append(group[0])
                continue
            cpu_hosts += w["cpu_s"] / w["steps"]
        row.rss_per_zone_mb = max(rss)
        cpu_plant = p["cpu_run_s"] / n
        row.plant_us = 1e6 * cpu_plant / nz
        if no_window:  # a node samples its CPU every 32 steps (zone_controller.node.USAGE_EVERY)
            row.note = f"no CPU window of {len(no_window)} host(s): give --steps >= 70"
        else:
            row.dist_us = 1e6 * (cpu_plant + cpu_hosts) / nz
        rec = recorder_from_csv(out / "timeseries.csv", scn.dt_s)
        r = ref.recorder
        row.max_diff = max(
            float(np.max(np.abs(rec.num[f] - r.num[f][: rec.n_done]))) for f in ("t_room_c", "t_supply_c")
        )


def _fmt(x: float | None, spec: str) -> str:
    return "n/a" if x is None else format(x, spec)


def figure(rows: list[Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    zs = [r.zones for r in rows]
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    ax.plot(zs, [r.sim_us for r in rows], "o-", label="in-process (simulate, zones batched)")
    one = [(r.zones, r.zones_us) for r in rows if r.zones_us is not None]
    if one:
        ax.plot(*zip(*one, strict=True), "o:", label="in-process, zones one by one")
    dist = [(r.zones, r.dist_us) for r in rows if r.dist_us is not None]
    if dist:
        ax.plot(*zip(*dist, strict=True), "s-", label="distributed: plant + zone hosts")
        plant = [(r.zones, r.plant_us) for r in rows if r.plant_us is not None]
        ax.plot(*zip(*plant, strict=True), "^--", label="distributed: the plant's part")
    ax.set_xscale("log")
    ax.set_xticks(zs, [str(z) for z in zs])
    ax.set_ylim(bottom=0)
    ax.set_xlabel("zones")
    ax.set_ylabel("CPU per zone-step [µs]")
    ax.set_title("Cost per zone-step vs building size (2-core machine, shared)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="6,100,1000", help="zone counts among 6, 100, 1000 (default all)")
    ap.add_argument("--steps", type=int, default=144, help="steps per run (default 144: one day)")
    ap.add_argument("--zones-per-process", type=int, default=100, help="zones per host (default 100)")
    ap.add_argument(
        "--max-hosts",
        type=int,
        default=None,
        help="at most this many zone hosts: more zones per host where needed (campus-1000 on 2 cores:"
        " 4 hosts of 250 rather than 20 of 50)",
    )
    ap.add_argument(
        "--deadline-s",
        type=float,
        default=30.0,
        help="the plant's deadline per step (default 30 s: on a loaded machine a 1,000-zone step must"
        " not go to failsafe, or the run measures the failsafe, not the lockstep)",
    )
    ap.add_argument("--no-distributed", action="store_true", help="in-process only")
    ap.add_argument(
        "--pairs",
        type=int,
        default=1,
        help="in-process runs of each kind (batched, one by one), alternating; medians (default 1)",
    )
    ap.add_argument("--no-batch", action="store_true", help="in-process: the zones one by one only")
    ap.add_argument(
        "--distributed-sizes",
        default=None,
        help="the sizes also run distributed (default: every size; see docs/performance.md for 1,000)",
    )
    ap.add_argument("--insecure", action="store_true", help="distributed without TLS/access control")
    ap.add_argument(
        "--insecure-from",
        type=int,
        default=None,
        help="run insecure from this many zones on (default: every size secure)",
    )
    ap.add_argument("--figure", type=Path, default=None, help="write the cost-vs-zones PNG here")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    for s in sizes:
        if s not in GRIDS:
            ap.error(f"--sizes: {s} is not one of {sorted(GRIDS)}")
    dist_sizes = (
        sizes if args.distributed_sizes is None else [int(x) for x in args.distributed_sizes.split(",")]
    )
    rows = []
    for nz in sizes:
        scn = scenario(nz, args.steps)
        load = os.getloadavg()[0]
        batched: list[tuple[float, float]] = []
        alone: list[tuple[float, float]] = []
        ref: SimResult | None = None
        same = True
        for _ in range(max(1, args.pairs)):
            if not args.no_batch:
                res_b, steps_s, us = in_process(scn, batch=True)
                batched.append((steps_s, us))
                ref = ref or res_b
            res_z, steps_s, us = in_process(scn, batch=False)
            alone.append((steps_s, us))
            if ref is None:
                ref = res_z
            else:
                same = same and all(
                    np.array_equal(ref.recorder.num[f], res_z.recorder.num[f])
                    for f in ("t_room_c", "t_supply_c", "v")
                )
        assert ref is not None
        med_z = (float(np.median([a for a, _ in alone])), float(np.median([b for _, b in alone])))
        med = (
            med_z
            if args.no_batch
            else (float(np.median([a for a, _ in batched])), float(np.median([b for _, b in batched])))
        )
        row = Row(nz, scn.n_steps, med[0], med[1])
        if not args.no_batch:
            row.zones_steps_s, row.zones_us = med_z
        one = (
            ""
            if args.no_batch
            else (
                f"; one by one {med_z[0]:7.1f} steps/s {med_z[1]:6.1f} us/zone-step"
                f" (batched ÷ one by one CPU {med[1] / med_z[1]:.2f}, pairs"
                f" {', '.join(f'{b[1]:.0f}/{a[1]:.0f}' for b, a in zip(batched, alone, strict=True))};"
                f" trajectories {'bit-identical' if same else 'DIFFER'})"
            )
        )
        print(
            f"{nz:5d} zones, {row.steps} steps (load {load:.1f}): in-process {row.sim_steps_s:7.1f} steps/s"
            f" {row.sim_us:6.1f} us/zone-step{one}",
            flush=True,
        )
        per = min(args.zones_per_process, nz)
        if args.max_hosts is not None:
            per = max(per, -(-nz // args.max_hosts))
        secure = not args.insecure and (args.insecure_from is None or nz < args.insecure_from)
        load = os.getloadavg()[0]
        if args.no_distributed or nz not in dist_sizes:
            row.note = "distributed not run (--no-distributed / --distributed-sizes)"
        else:
            distributed(scn, ref, per, secure, args.deadline_s, row)
        rows.append(row)
        ratio = row.dist_steps_s / row.sim_steps_s if row.dist_steps_s is not None else None
        print(
            f"{nz:5d} zones, distributed (load {load:.1f}; {per} zones/host,"
            f" {'secure' if secure else 'insecure'}) {_fmt(row.dist_steps_s, '7.1f')} steps/s,"
            f" ratio {_fmt(ratio, '.2f')}, {_fmt(row.dist_us, '6.1f')} us/zone-step"
            f" (plant {_fmt(row.plant_us, '.1f')}), msgs/step {_fmt(row.msgs_pub, '.0f')} published"
            f" {_fmt(row.msgs_recv, '.0f')} delivered"
            + ("" if row.msgs_handed is None else f" (+{row.msgs_handed:.0f} handed over in hosts)")
            + f", RSS/zone {_fmt(row.rss_per_zone_mb, '.2f')} MB,"
            f" max|dist - sim| {_fmt(row.max_diff, '.1e')}, failsafe"
            f" zone-steps {_fmt(row.failsafe_steps, 'd')}"
            f" {row.note}",
            flush=True,
        )
    if args.figure is not None:
        figure(rows, args.figure)
        print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
