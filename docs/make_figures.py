"""Regenerate every committed figure in docs/figures/, docs/figures/numbers.json and the generated
blocks of docs/figures.md (orchestrator/paper_figures.py). About a minute on one core.

    python docs/make_figures.py            # everything
    python docs/make_figures.py --no-png   # the numbers and the docs only
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from orchestrator.paper_figures import make_all


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--no-png", action="store_true", help="skip the PNGs (numbers and docs only)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    numbers = make_all(Path(__file__).resolve().parent, pngs=not args.no_png)
    n = sum(len(v) for v in numbers.values())
    wall = time.perf_counter() - t0
    print(f"{n} numbers in {len(numbers)} groups, docs and figures regenerated in {wall:.1f} s")


if __name__ == "__main__":
    main()
