"""run.json's ``controller`` says what the zones ran (orchestrator.results.controller_meta).

``zonempc simulate`` (and ``zonempc run``) take it from the scenario's zone controller settings;
``zonempc compare`` names the compared controller and runs it in every zone.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from typer.testing import CliRunner

from building.scenario import builtin_text, parse_scenario
from orchestrator.cli import app
from orchestrator.compare import compare

WEST_SETPOINT = 'setpoint_c = { kind = "steps", initial = 21.0, times_s = [21600.0], values = [24.0] }\n'


def _all_pid_text() -> str:
    """paper-six-offices with ``kind = "pid"`` in its ``[controller]`` defaults: every zone runs PID."""
    text = builtin_text("paper-six-offices")
    assert text.count("[controller]\n") == 1
    return text.replace("[controller]\n", '[controller]\nkind = "pid"\n')


def _west_pid_text() -> str:
    """paper-six-offices with a ``[zones.controller]`` table that makes only west a PID zone."""
    text = builtin_text("paper-six-offices")
    assert text.count(WEST_SETPOINT) == 1
    return text.replace(WEST_SETPOINT, WEST_SETPOINT + '\n[zones.controller]\nkind = "pid"\n')


def _modes(run_dir: Path) -> set[str]:
    with (run_dir / "timeseries.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {v for row in rows for k, v in row.items() if k.endswith(".mode")}


def test_controller_meta_of_uniform_and_mixed_buildings() -> None:
    from orchestrator.results import controller_meta

    assert controller_meta(parse_scenario(builtin_text("paper-six-offices"), "gpc.toml")) == {
        "controller": "gpc"
    }
    assert controller_meta(parse_scenario(_all_pid_text(), "pid.toml")) == {"controller": "pid"}
    scn = parse_scenario(_west_pid_text(), "mixed.toml")
    assert controller_meta(scn) == {
        "controller": "mixed: gpc 5, pid 1",
        "zone_controllers": {z.name: ("pid" if z.name == "west" else "gpc") for z in scn.zones},
    }


def test_simulate_of_an_all_pid_scenario_writes_controller_pid(tmp_path: Path) -> None:
    scn_path = tmp_path / "all-pid.toml"
    scn_path.write_text(_all_pid_text())
    assert {z.controller.kind for z in parse_scenario(scn_path.read_text(), str(scn_path)).zones} == {"pid"}
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["simulate", str(scn_path), "--out", str(out), "--no-report"])
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "run.json").read_text())
    assert meta["command"] == "simulate"
    assert meta["controller"] == "pid"
    assert "zone_controllers" not in meta
    assert _modes(out) == {"pid"}  # and the zones did run PID


def test_simulate_of_a_mixed_scenario_names_the_zones(tmp_path: Path) -> None:
    scn_path = tmp_path / "west-pid.toml"
    scn_path.write_text(_west_pid_text())
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["simulate", str(scn_path), "--out", str(out), "--no-report"])
    assert r.exit_code == 0, r.output
    meta = json.loads((out / "run.json").read_text())
    assert meta["controller"] == "mixed: gpc 5, pid 1"
    assert meta["zone_controllers"]["west"] == "pid"
    assert {k for k, v in meta["zone_controllers"].items() if v == "gpc"} == set(meta["zones"]) - {"west"}


def test_compare_gpc_on_an_all_pid_scenario_runs_gpc(tmp_path: Path) -> None:
    """A compare entry is the same controller in every zone, whatever kind the scenario gives them."""
    scn = parse_scenario(_all_pid_text(), "all-pid.toml")
    compare(scn, ["gpc", "pid"], tmp_path)
    for name in ("gpc", "pid"):
        assert json.loads((tmp_path / name / "run.json").read_text())["controller"] == name
    gpc_modes = _modes(tmp_path / "gpc")
    assert gpc_modes, "no mode column read"
    assert "pid" not in gpc_modes
    assert _modes(tmp_path / "pid") == {"pid"}


def test_memory_problem_counts_a_process_per_zone_and_the_plant(tmp_path: Path) -> None:
    from orchestrator.launch import available_mb, memory_problem

    info = tmp_path / "meminfo"
    info.write_text("MemTotal:       24000000 kB\nMemAvailable:    2048000 kB\n")
    assert available_mb(info) == 2000.0
    assert available_mb(tmp_path / "missing") is None
    assert memory_problem(17, 2000.0, per_node_mb=110.0) is None  # 18 × 110 = 1980 MB fit
    msg = memory_problem(18, 2000.0, per_node_mb=110.0)  # 19 × 110 = 2090 MB do not
    assert msg is not None
    assert "18 zones need about 2.0 GB" in msg
    assert "about 17 zones fit" in msg
    assert memory_problem(10_000, None) is None  # unknown memory: no claim
    # an EnergyPlus plant's worker counts too: 6 × 110 + 320 = 980 MB
    assert memory_problem(5, 1000.0, per_node_mb=110.0, extra_mb=320.0) is None
    msg = memory_problem(5, 900.0, per_node_mb=110.0, extra_mb=320.0)
    assert msg is not None
    assert "and 320 MB for EnergyPlus" in msg
    assert "about 4 zones fit" in msg  # (900 − 320) // 110 = 5 processes: the plant and 4 zones


def test_available_memory_takes_a_cgroup_limit(tmp_path: Path) -> None:
    from orchestrator.launch import available_mb

    info = tmp_path / "meminfo"
    info.write_text("MemAvailable:   20480000 kB\n")
    root = tmp_path / "cg"
    (root / "memory" / "job").mkdir(parents=True)
    (root / "memory" / "job" / "memory.limit_in_bytes").write_text(str(4 * 2**30))
    (root / "memory" / "job" / "memory.usage_in_bytes").write_text(str(1 * 2**30))
    (root / "box").mkdir()
    (root / "box" / "memory.max").write_text(str(2 * 2**30) + "\n")
    (root / "box" / "memory.current").write_text(str(2**29))
    v1, v2, none = tmp_path / "v1", tmp_path / "v2", tmp_path / "none"
    v1.write_text("4:memory:/job\n3:cpu:/\n")
    v2.write_text("0::/box\n")
    none.write_text("0::/\n")
    import orchestrator.launch as launch

    assert launch._cgroup_free_mb(v1, root) == 3 * 1024.0
    assert launch._cgroup_free_mb(v2, root) == 1536.0
    assert launch._cgroup_free_mb(none, root) is None  # no memory.max there: unknown, no claim
    assert available_mb(info, none, root) == 20000.0
    assert available_mb(info, v2, root) == 1536.0  # the lower of the two
