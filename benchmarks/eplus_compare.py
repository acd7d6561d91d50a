"""Controllers on EnergyPlus's small office against EnergyPlus's own ideal thermostat (printed).

For the January and the July week (``eplus-small-office``, ``eplus-small-office-july``), in one
process each (``orchestrator.compare.compare``, the same engine as ``zonempc run``), the controllers
of ``--controllers`` (default: ``thermostat``, the energy reference, ``pid-os`` and ``gpc``, on the
scenario's geometric first-order models or on ``--models``). Per controller: the discomfort against
the zones' comfort range [K·h], heat and cold the ideal loads reported [kWh], the worst deviation in
the first hour of occupancy [K] and the wall time [s]. The issue's full workflow (identify, then
compare with every entry) is ``docs/make_eplus_figures.py``.

Usage: ``python benchmarks/eplus_compare.py [--days 7] [--controllers thermostat,pid-os,gpc]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from building.scenario import load_scenario
from orchestrator.compare import check_controllers, compare, parse_controllers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=7.0)
    ap.add_argument("--controllers", default="thermostat,pid-os,gpc")
    args = ap.parse_args()
    names = parse_controllers(args.controllers)
    heads = ("discomf K·h", "heat kWh", "cool kWh", "start dev K", "wall s")
    for builtin in ("eplus-small-office", "eplus-small-office-july"):
        scn = dataclasses.replace(load_scenario(builtin), duration_s=args.days * 86400.0)
        check_controllers(scn, names)
        start = scn.calendar.start_date if scn.calendar else "?"
        print(f"\n{builtin}: {scn.n_steps} steps from {start}")
        print(f"{'':14s}", *(f"{h:>13s}" for h in heads))
        with tempfile.TemporaryDirectory(prefix="zonempc-eplus-cmp-") as tmp:
            for name in names:
                t0 = time.perf_counter()
                tot = compare(scn, [name], Path(tmp))[name]["total"]
                wall = time.perf_counter() - t0
                keys = ("discomfort_kh", "heating_kwh", "cooling_kwh", "start_dev_k")
                values = (*(tot[k] for k in keys), wall)
                print(f"{name:14s}", *(f"{v:13.2f}" for v in values))


if __name__ == "__main__":
    main()
