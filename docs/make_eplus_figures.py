"""Regenerate the EnergyPlus comparison of docs/figures.md: docs/figures/eplus/numbers.json, its PNGs and
the block between the ``BEGIN eplus`` / ``END eplus`` markers (orchestrator/eplus_figures.py). Needs
``pip install 'zonempc[energyplus]'``; about four minutes on this machine (two identifications, ten
EnergyPlus weeks).

    python docs/make_eplus_figures.py            # everything
    python docs/make_eplus_figures.py --keep DIR # keep the runs (models, compare directories) in DIR
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from orchestrator.eplus_figures import CONTROLLERS, WEEKS, make_all


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--keep", type=Path, help="a new directory for the runs (default: a temporary one)")
    ap.add_argument("--no-png", action="store_true", help="skip the PNGs (numbers and docs only)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    docs = Path(__file__).resolve().parent
    if args.keep is not None:
        args.keep.mkdir(parents=True, exist_ok=False)
        numbers = make_all(docs, args.keep, pngs=not args.no_png)
    else:
        with tempfile.TemporaryDirectory(prefix="zonempc-eplus-fig-") as tmp:
            numbers = make_all(docs, Path(tmp), pngs=not args.no_png)
    for week in WEEKS:
        print(week, {c: round(numbers[week][c]["discomfort_kh"], 3) for c in CONTROLLERS})
    print(f"docs/figures/eplus and docs/figures.md regenerated in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
