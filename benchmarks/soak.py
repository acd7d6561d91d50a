"""Soak: a year of 10-min steps of the default building, distributed in lockstep (printed, not asserted).

Runs the default scenario with ``dt_s = 600`` for ``--days`` days (default 365: 52,560 steps) the way
``benchmarks/distributed_step.py`` does (``orchestrator.launch.run_distributed``: the router in this
process, the plant and one process per zone over loopback TCP), and samples the resident set size
(VmRSS from /proc/<pid>/status) of the plant, of every zone and of this process (orchestrator and
router) from the States the orchestrator receives: after the first simulated day, every
``--every-days`` days, and the last sample before the last State (the orchestrator samples every
0.2 s: the end is about 0.2 s, some 100 steps, before the last step; a sample after the last State
can catch the plant shutting down, which frees memory). Prints a table per process: RSS after day 1,
at the end, the difference and whether it is within 10 MB (issue 13), the RSS at the points between,
and the steps/s, failsafe steps and stale plans of the run.

The plant's recorder is preallocated for the whole run when the plant starts (about 140 B per zone
and step), so it is in the day-1 figure already.
Usage: ``python benchmarks/soak.py [--days 365] [--every-days 30] [--deadline-s 2]``.
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from building.scenario import DEFAULT_SCENARIO, builtin_text, parse_scenario
from orchestrator.launch import RunError, run_distributed

DT_S = 600.0
LIMIT_MB = 10.0


def rss_mb(pid: int) -> float | None:
    """VmRSS of ``pid`` [MB], or None once it has gone."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(r"^VmRSS:\s+(\d+) kB", text, re.MULTILINE)
    return int(m.group(1)) / 1024.0 if m else None


def node_pids() -> dict[str, int]:
    """This process's children that are nodes, by name ("plant", "zone <name>")."""
    me, found = os.getpid(), {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid != me or b"-m" not in argv:
            continue
        module = argv[argv.index(b"-m") + 1].decode()
        if module == "plant_sim":
            found["plant"] = int(d.name)
        elif module == "zone_controller":
            found[f"zone {argv[argv.index(b'-m') + 2].decode()}"] = int(d.name)
    return dict(sorted(found.items(), key=lambda kv: (kv[0] != "plant", kv[0])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=365.0, help="scenario length [days] (default 365)")
    ap.add_argument("--every-days", type=float, default=30.0, help="RSS sampled every N days (default 30)")
    ap.add_argument("--deadline-s", type=float, default=2.0)
    args = ap.parse_args()

    text = builtin_text(DEFAULT_SCENARIO)
    text = re.sub(r"(?m)^dt_s\s*=.*$", f"dt_s = {DT_S:.1f}", text)
    text = re.sub(r"(?m)^duration_s\s*=.*$", f"duration_s = {args.days * 86400.0:.1f}", text)
    scn = parse_scenario(text, f"soak:{DEFAULT_SCENARIO}")
    day = round(86400.0 / scn.dt_s)
    print(f"scenario {scn.name}: {len(scn.zones)} zones, {scn.n_steps} steps of {scn.dt_s:g} s")

    # sampling points [steps]: day 1, then every --every-days days
    every = max(1, round(args.every_days * day))
    points = [p for p in [day, *range(every, scn.n_steps, every)] if day <= p < scn.n_steps]
    points = sorted(set(points))
    samples: dict[str, list[tuple[int, float]]] = {}  # process -> [(k, MB)] at the points
    last: dict[str, tuple[int, float]] = {}  # process -> its newest (k, MB) while alive
    pids: dict[str, int] = {}

    def make_progress() -> Callable[[int], None]:
        pids.update(node_pids())
        pids["orchestrator"] = os.getpid()
        todo = list(points)

        def progress(k: int) -> None:
            due = bool(todo) and k >= todo[0]
            while todo and k >= todo[0]:
                todo.pop(0)
            for name, pid in pids.items():
                mb = rss_mb(pid)
                if mb is None:
                    continue
                if k < scn.n_steps:  # after State(n_steps - 1) the plant may be past its loop already
                    last[name] = (k, mb)
                if due and k < scn.n_steps:  # a sample at the end can catch a node shutting down
                    samples.setdefault(name, []).append((k, mb))

        return progress

    with tempfile.TemporaryDirectory(prefix="zonempc-soak-") as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        try:
            meta = run_distributed(
                scn,
                out,
                building="soak",
                deadline_s=args.deadline_s,
                make_progress=make_progress,
            )
        except RunError:
            for log in sorted((out / "logs").glob("*.log")):
                tail = log.read_text(errors="replace").splitlines()[-25:]
                print(f"===== {log.name} (last lines)", *tail, sep="\n")
            raise
        wall = time.perf_counter() - t0
    p = meta["plant"]
    zs = meta["zones"]
    n = p["steps_done"]
    print(
        f"distributed lockstep:  {p['steps_per_s']:.0f} steps/s ({p['wall_s']:.1f} s for {n} steps;"
        f" {wall:.1f} s in all, nodes up in {meta['startup_s']:.2f} s)"
    )
    print(
        f"failsafe steps {sum(p['failsafe_steps'].values())}, "
        f"stale plans {sum(z['stale_plans'] for z in zs.values())}"
    )
    print(f"RSS (VmRSS) [MB]: day 1 = first sample at k >= {day}; end = last sample before the last State")
    between = [k for k, _ in samples.get("plant", [])[1:]]
    within = f"<={LIMIT_MB:g} MB"
    head = f"{'process':14s} {'day 1':>8s} {'end':>8s} {'diff':>7s} {within:>8s} |"
    print(head + "".join(f" {'d' + format(k / day, '.0f'):>6s}" for k in between))
    for name in pids:
        got, end = samples.get(name, []), last.get(name)
        if not got or end is None:
            print(f"{name:14s} (no sample)")
            continue
        d1 = got[0][1]
        diff = end[1] - d1
        ok = "yes" if abs(diff) <= LIMIT_MB else "NO"
        row = f"{name:14s} {d1:8.1f} {end[1]:8.1f} {diff:+7.1f} {ok:>8s} |"
        print(row + "".join(f" {mb:6.1f}" for _, mb in got[1:]))
    ks = {name: (got[0][0], last[name][0]) for name, got in samples.items() if name in last}
    if ks:
        k1, ke = ks.get("plant", next(iter(ks.values())))
        print(f"(plant sampled at k = {k1} and k = {ke} of {scn.n_steps})")
    print(f"peak RSS (VmHWM) reported at exit: plant {p['peak_rss_mb']:.1f} MB", end="")
    print("".join(f", {z} {st['peak_rss_mb']:.1f}" for z, st in zs.items()))


if __name__ == "__main__":
    main()
