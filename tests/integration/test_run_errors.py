"""`zonempc run` and the nodes fail clearly: a zone that dies ends the run with a non-zero exit and an
error naming it and its log, with every other process stopped; an unreachable router and a broken Zenoh
config file are one-line errors, never tracebacks; `--zenoh-config` is what a node really uses."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from integration_helpers import alive, children_of, run_cli, wait_for_state

from building.scenario import builtin_text
from building.transport.bus import free_tcp_port
from orchestrator.launch import stop_group

pytestmark = pytest.mark.integration


def test_dead_zone_fails_the_run_clearly(tmp_path: Path, router: zenoh.Session, endpoint: str) -> None:
    out = tmp_path / "out"
    log = tmp_path / "orchestrator.log"
    argv = [
        sys.executable,
        "-m",
        "orchestrator",
        "run",
        "--out",
        str(out),
        "--connect",
        endpoint,
        "--insecure",
    ]
    argv += ["--building", "diezone", "--realtime", "--speed", "500", "--no-report"]  # 1 s per step
    with log.open("wb") as fh:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_for_state(router, "diezone", 1, timeout_s=40)  # under way
        kids = children_of(p.pid)
        assert len(kids) == 7, kids
        (west,) = [pid for pid, cmd in kids if "zone_controller" in cmd and " west " in f"{cmd} "]
        os.kill(west, signal.SIGKILL)
        rc = p.wait(timeout=30)
        text = log.read_text()
        assert rc == 1, text
        assert "west" in text
        assert "zone-west.log" in text
        assert "Traceback" not in text
        assert [pid for pid, _ in kids if alive(pid)] == []  # every other node was stopped
    finally:
        stop_group(p, grace_s=2.0)


def test_unreachable_router_is_a_one_line_error(tmp_path: Path) -> None:
    dead = f"tcp/127.0.0.1:{free_tcp_port()}"
    r = run_cli("orchestrator", "run", "--connect", dead, "--insecure", "--out", str(tmp_path / "o"))
    assert r.returncode == 1
    assert dead.split("/")[1] in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_node_uses_its_zenoh_config_file(tmp_path: Path) -> None:
    """A zone given --zenoh-config connects where the file says (here: nowhere), and says so."""
    port = free_tcp_port()
    cfg = tmp_path / "zone.json5"
    cfg.write_text(
        f'{{ mode: "client", connect: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},'
        " scouting: { multicast: { enabled: false } } }"
    )
    r = run_cli("zone_controller", "west", "--building", "cfgtest", "--zenoh-config", str(cfg))
    assert r.returncode != 0
    assert f"127.0.0.1:{port}" in r.stderr + r.stdout
    assert "Traceback" not in r.stderr + r.stdout
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    r = run_cli("zone_controller", "west", "--building", "cfgtest", "--zenoh-config", str(broken))
    assert r.returncode != 0
    assert "broken.json5" in r.stderr + r.stdout
    assert "Traceback" not in r.stderr + r.stdout


def _bad_scenarios(tmp_path: Path) -> list[tuple[Path, str]]:
    """The issue's bad inputs as files, with the field each error must name."""
    base = builtin_text("paper-six-offices")
    cases = {
        "setpoint-1e308": (base.replace("t_c = 20.0", "t_c = 1e308", 1), "boundaries[0].t_c"),
        "dt-1e-9": (re.sub(r"(?m)^dt_s\s*=.*$", "dt_s = 1e-9", base), "scenario.dt_s"),
        "horizon-10000": (re.sub(r"(?m)^n_pred\s*=.*$", "n_pred = 10000", base), "controller.n_pred"),
        "zones-10000": (
            '[scenario]\nname = "huge"\ndt_s = 600.0\nduration_s = 86400.0\n[weather]\nt_out_c = 5.0\n'
            + "".join(
                f'[[zones]]\nname = "z{i}"\nvolume_m3 = 48.0\nairflow_m3_per_h = 100.0\n'
                for i in range(10_000)
            ),
            "zones: at most 1000 zones",
        ),
    }
    out = []
    for name, (text, field) in cases.items():
        path = tmp_path / f"{name}.toml"
        path.write_text(text)
        out.append((path, field))
    return out


@pytest.mark.parametrize("command", ["simulate", "run"])
def test_out_of_bounds_scenarios_are_one_line_errors(tmp_path: Path, command: str) -> None:
    """`zonempc simulate|run BAD.toml`: exit 1, one line naming the file and the field, nothing started
    and nothing written."""
    procs = []
    for path, field in _bad_scenarios(tmp_path):  # side by side: each is a Python start-up (~2 s)
        out = tmp_path / f"out-{path.stem}"
        argv = [sys.executable, "-m", "orchestrator", command, str(path), "--out", str(out)]
        procs.append(
            (path, field, out, subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
        )
    for path, field, out, p in procs:
        stdout, stderr = p.communicate(timeout=60)
        assert p.returncode == 1, (path.name, stdout, stderr)
        lines = (stdout + stderr).decode().strip().splitlines()
        assert len(lines) == 1, (path.name, lines)
        assert path.name in lines[0], lines[0]
        assert field in lines[0], lines[0]
        assert not out.exists()


def test_a_building_that_does_not_fit_in_memory_is_refused_before_any_process(tmp_path: Path) -> None:
    """1,000 zones (the scenario bound) at one process each need ~110 GB: `zonempc run` says so in one
    line, names the way out, starts nothing and creates no run directory."""
    from orchestrator.launch import NODE_RSS_MB, available_mb

    n = 1000
    avail = available_mb()
    assert avail is not None
    if (n + 1) * NODE_RSS_MB <= avail:
        pytest.skip(f"this machine has {avail / 1024:.0f} GB available: 1,000 zone processes fit")
    zone = '[[zones]]\nname = "z{}"\nvolume_m3 = 50.0\nairflow_m3_per_h = 100.0\n'
    zones = "".join(zone.format(i) for i in range(n))
    scn = tmp_path / "campus.toml"
    scn.write_text(
        '[scenario]\nname = "campus"\ndt_s = 600.0\nduration_s = 6000.0\n[weather]\nt_out_c = 0.0\n' + zones
    )
    out = tmp_path / "out"
    r = run_cli("orchestrator", "run", str(scn), "--out", str(out))
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert re.search(r"campus: 1000 zones need about \d+\.\d GB here .* about \d+ zones fit", lines[0])
    assert "--ignore-memory" in lines[0]
    assert not out.exists()
