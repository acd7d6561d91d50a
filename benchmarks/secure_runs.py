"""Secure against insecure distributed runs of the default building (printed, not asserted).

Runs ``--runs`` pairs of distributed lockstep runs (router in this process, the plant and six zone
processes over loopback), alternating: a secure run (mutual TLS with credentials made for the run,
as ``zonempc run`` does, and the building's access control on every link, every node counting what it
refuses: ``building.transport.acl_audit``, installed in this process too, like the ``zonempc run`` CLI
does for the router it embeds) then an insecure one (plain TCP, ``--insecure``). Prints:

* how many secure runs started and finished (issue 14: 20 consecutive secure runs must), and the
  start-up time (all nodes' tokens up) of each kind;
* lockstep steps/s of each kind (counted by the plant from State(0) to the last step), and the
  throughput ratio secure ÷ insecure, of the medians and the median of the paired ratios (target >= 0.8);
* CPU per step of the plant and the zones together, of each kind (steadier than steps/s when the
  machine is busy);
* failsafe steps and stale plans (both 0 when nothing went wrong), and the refusals the secure runs'
  nodes counted (0: nobody attacked).

The machine is noisy (other tenants): the pairs alternate, and the paired ratio is the figure to quote.
``--uncounted`` adds a third run to each pair: secure with the counting of refusals off
(``ZONEMPC_COUNT_REFUSALS=0``), and prints the paired ratio counting ÷ not counting (its cost).
Usage: ``python benchmarks/secure_runs.py [--runs 20] [--days 2] [--uncounted]``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from building.scenario import DEFAULT_SCENARIO, Scenario, builtin_text, parse_scenario
from building.transport import acl_audit
from building.transport.credentials import init_keys
from orchestrator.launch import RunError, run_distributed


def _one(scn: Scenario, tmp: Path, name: str, secure: bool) -> dict[str, Any] | str:
    out = tmp / name
    creds = init_keys(tmp / f"{name}-keys", "bench", scn.zone_names) if secure else None
    try:
        meta = run_distributed(scn, out, building="bench", creds=creds)
    except RunError as exc:
        return str(exc).splitlines()[0]
    return meta


def _cpu_ms(meta: dict[str, Any]) -> float | None:
    """CPU per lockstep step of the plant and every zone together [ms] (all their threads: Zenoh's, TLS
    and access control included): less sensitive to a busy machine than steps/s."""
    p = meta["plant"]
    if not p.get("cpu_run_s") or not p.get("steps_done"):
        return None
    total = p["cpu_run_s"] / p["steps_done"]
    for z in meta["zones"].values():
        w = z.get("cpu_window")
        if not w or not w["steps"]:
            return None
        total += w["cpu_s"] / w["steps"]
    return 1e3 * total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="pairs of runs (default 20)")
    ap.add_argument("--days", type=float, default=2.0, help="scenario length [days] (default 2)")
    ap.add_argument("--uncounted", action="store_true", help="also secure runs that count no refusals")
    args = ap.parse_args()
    acl_audit.install()  # as the `zonempc run` CLI: its embedded router counts refusals
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {args.days * 86400.0:.1f}", builtin_text(DEFAULT_SCENARIO)
    )
    scn = parse_scenario(text, f"benchmark:{DEFAULT_SCENARIO}")
    print(f"scenario {scn.name}: {len(scn.zones)} zones, {scn.n_steps} steps; {args.runs} pairs of runs")
    rate: dict[bool, list[float]] = {True: [], False: []}
    up: dict[bool, list[float]] = {True: [], False: []}
    failed: dict[bool, list[str]] = {True: [], False: []}
    bad = {True: 0, False: 0}
    refused = 0
    cpu: dict[str, list[float]] = {"secure": [], "insecure": [], "secure, not counting": []}
    paired: list[float] = []
    uncounted: list[float] = []  # secure counting ÷ secure not counting, paired
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="zonempc-secure-") as tmp:
        for i in range(args.runs):
            got: dict[bool, float] = {}
            for secure in (True, False):
                meta = _one(scn, Path(tmp), f"{'s' if secure else 'i'}{i}", secure)
                if isinstance(meta, str):
                    failed[secure].append(meta)
                    print(f"  run {i} {'secure' if secure else 'insecure'}: FAILED {meta}")
                    continue
                p = meta["plant"]
                ok = p["steps_done"] == scn.n_steps
                if not ok:
                    failed[secure].append(f"{p['steps_done']} of {scn.n_steps} steps")
                    continue
                got[secure] = p["steps_per_s"]
                if (c := _cpu_ms(meta)) is not None:
                    cpu["secure" if secure else "insecure"].append(c)
                rate[secure].append(p["steps_per_s"])
                up[secure].append(meta["startup_s"])
                bad[secure] += sum(p["failsafe_steps"].values()) + sum(
                    z["stale_plans"] for z in meta["zones"].values()
                )
                if secure:  # what the nodes' access control refused (drops.json): nothing
                    denied = json.loads((Path(tmp) / f"s{i}" / "drops.json").read_text())["access_denied"]
                    refused += sum(n for node in denied.values() for s in node.values() for n in s.values())
            if args.uncounted:
                os.environ[acl_audit.ENV_COUNT] = "0"  # the nodes of this run count nothing
                meta = _one(scn, Path(tmp), f"u{i}", True)
                del os.environ[acl_audit.ENV_COUNT]
                if isinstance(meta, dict) and meta["plant"]["steps_done"] == scn.n_steps and True in got:
                    rate_u = meta["plant"]["steps_per_s"]
                    if (c := _cpu_ms(meta)) is not None:
                        cpu["secure, not counting"].append(c)
                    uncounted.append(got[True] / rate_u)
                    print(f"  run {i} secure, not counting refusals: {rate_u:6.0f} steps/s")
            if len(got) == 2:
                paired.append(got[True] / got[False])
                print(
                    f"  pair {i:2d}: secure {got[True]:6.0f} steps/s, insecure {got[False]:6.0f} steps/s,"
                    f" ratio {paired[-1]:.2f}"
                )
    n_ok = len(rate[True])
    print(f"secure runs started and finished: {n_ok} of {args.runs} ({len(failed[True])} failed)")
    print(f"insecure runs started and finished: {len(rate[False])} of {args.runs}")
    print(f"access-control refusals counted by the secure runs' nodes: {refused}")
    for secure in (True, False):
        if rate[secure]:
            med = statistics.median(rate[secure])
            print(
                f"{'secure' if secure else 'insecure':8s}: median {med:6.0f} steps/s"
                f" (range {min(rate[secure]):.0f}-{max(rate[secure]):.0f}), start-up median"
                f" {statistics.median(up[secure]):.2f} s (max {max(up[secure]):.2f} s);"
                f" failsafe steps + stale plans {bad[secure]}"
            )
    if rate[True] and rate[False]:
        ratio = statistics.median(rate[True]) / statistics.median(rate[False])
        print(
            f"throughput secure / insecure: {ratio:.2f}"
            f" (medians), {statistics.median(paired):.2f} (median of {len(paired)} paired ratios;"
            f" target >= 0.8)"
        )
    for kind, values in cpu.items():
        if values:
            print(f"CPU per step, plant + zones, {kind}: median {statistics.median(values):.2f} ms")
    if uncounted:
        print(
            f"secure counting refusals / not counting: {statistics.median(uncounted):.2f}"
            f" (median of {len(uncounted)} paired ratios)"
        )
    print(f"wall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
