"""Every script in benchmarks/ still runs (a short run of each) and prints its figures.

The benchmarks measure and print, never assert (these machines are noisy); this only keeps them
from rotting when the code they drive changes (one did: node_callbacks.py broke silently when the
node lock moved into ``bus.NodeLock``). The figures are checked to be numbers > 0, not compared
against targets.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.timeout(330)]

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"

# script, its shortest arguments, a pattern whose group 1 is a figure the script exists to print
CASES = [
    ("simulate_year.py", ["--steps", "1000"], r"simulate loop\s*:\s*([\d.]+) s"),
    ("controller_step.py", ["--days", "0.3"], r"15-candidate shift .* median\s+([\d.]+) us"),
    ("node_callbacks.py", ["--steps", "20", "--thrash-mb", "0"], r"MB .*?(\d+) us$"),
    ("distributed_step.py", ["--days", "0.2"], r"distributed lockstep:\s+(\d+) steps/s"),
    ("soak.py", ["--days", "8", "--every-days", "2"], r"^plant\s+([\d.]+)\s+[\d.]+"),
    ("scale.py", ["--sizes", "6", "--steps", "20", "--figure", "scale.png"], r"secure\)\s+([\d.]+) steps/s"),
    ("qp_solvers.py", ["paper-constrained", "--max-qps", "200"], r"^clarabel / daqp: ([\d.]+)x"),
    (
        "zenoh_lockstep_floor.py",
        ["--steps", "60", "--warmup", "10", "--topo", "router", "--variant", "c"],
        r"router\s+c\s+(\d+)",
    ),
    ("compare_default.py", ["--controllers", "gpc,pid"], r"with report\): ([\d.]+) s, target"),
    ("identify.py", ["--repeat", "1"], r"order selection: median ([\d.]+) s"),
    pytest.param(
        "eplus_week.py",
        ["--days", "1", "--no-simulate"],
        r"distributed \(zonempc run\):\s+([\d.]+) s",
        marks=pytest.mark.skipif(
            importlib.util.find_spec("pyenergyplus") is None, reason="zonempc[energyplus]"
        ),
        id="eplus_week.py",
    ),
    pytest.param(
        "eplus_compare.py",
        ["--days", "0.5", "--controllers", "thermostat,gpc"],
        r"^thermostat(?:\s+[\d.]+){4}\s+([\d.]+)$",  # its wall time
        marks=pytest.mark.skipif(
            importlib.util.find_spec("pyenergyplus") is None, reason="zonempc[energyplus]"
        ),
        id="eplus_compare.py",
    ),
]


@pytest.mark.parametrize(
    ("script", "args", "pattern"), CASES, ids=[c[0] if isinstance(c, tuple) else c.id for c in CASES]
)
def test_benchmark_runs_and_prints_its_figure(
    script: str, args: list[str], pattern: str, tmp_path: Path
) -> None:
    log = tmp_path / "out.txt"
    with log.open("wb") as fh:
        p = subprocess.run(
            [sys.executable, str(BENCH / script), *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            timeout=300,  # seconds when quiet; a loaded machine (load 16) took compare over 110 s
            cwd=tmp_path,
            start_new_session=True,
        )
    text = log.read_text(errors="replace")
    assert p.returncode == 0, text[-3000:]
    figures = [float(g) for m in re.finditer(pattern, text, re.MULTILINE) if (g := m.group(1))]
    assert figures, f"{script} printed no figure matching {pattern!r}:\n{text[-3000:]}"
    assert all(f > 0 for f in figures), figures
