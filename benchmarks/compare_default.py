"""``zonempc compare`` on the default scenario with all controllers, report included.

Target (issue 5): under two minutes on the project machine. Printed, not asserted:

    python benchmarks/compare_default.py [--controllers gpc,pid]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

ALL = "gpc,gpc-nodecoupling,pid,pid-ff,pid-os,central"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--controllers", default=ALL, help=f"comma-separated (default: {ALL})")
    args = ap.parse_args()
    n = len(args.controllers.split(","))
    with tempfile.TemporaryDirectory() as d:
        cmd = [
            sys.executable,
            "-m",
            "orchestrator",
            "compare",
            "--controllers",
            args.controllers,
            "--out",
            f"{d}/cmp",
        ]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
    print(r.stdout[-2000:])
    if r.returncode != 0:
        print(r.stderr[-2000:])
    print(
        f"zonempc compare (default scenario, {n} controllers, with report): {wall:.1f} s, "
        f"target < 120 s, ratio {wall / 120:.2f}, exit {r.returncode}"
    )


if __name__ == "__main__":
    main()
