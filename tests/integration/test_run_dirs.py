"""A run never writes into an existing run directory: `zonempc run`, `simulate`, `compare` and the
plant's `--out` refuse a directory with files in it (one line naming it, exit code 1) and leave it
exactly as it was; an `--out` that cannot be created is one line and exit 1 as well, never a
traceback. (Default names are unique: tests/unit/test_rundir.py.)"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from integration_helpers import run_cli

pytestmark = pytest.mark.integration

COMMANDS = {
    "run": ("orchestrator", "run", "paper-decoupling", "--no-report"),
    "simulate": ("orchestrator", "simulate", "paper-decoupling", "--no-report"),
    "compare": ("orchestrator", "compare", "paper-decoupling", "--controllers", "gpc,pid", "--no-report"),
    "plant": ("plant_sim", "paper-decoupling", "--building", "dirtest"),
}


def _snapshot(root: Path) -> dict[str, tuple[int, int, str]]:
    """Every file and directory under root: (mode, mtime_ns, sha256 of the content)."""
    snap = {}
    for p in sorted([root, *root.rglob("*")]):
        st = p.stat()
        digest = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""
        snap[str(p.relative_to(root))] = (st.st_mode, st.st_mtime_ns, digest)
    return snap


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_existing_run_directory_is_never_modified(command: str, tmp_path: Path) -> None:
    old = tmp_path / "old-run"
    (old / "logs").mkdir(parents=True)
    (old / "timeseries.csv").write_text("k,t_s,t_out_c\n0,0,5\n")
    (old / "kpis.json").write_text('{"total": {}}\n')
    (old / "logs" / "plant.log").write_text("an old run\n")
    before = _snapshot(old)
    module, *args = COMMANDS[command]
    r = run_cli(module, *args, "--out", str(old))
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(old) in lines[0]
    assert "not empty" in lines[0]
    assert "Traceback" not in r.stdout + r.stderr
    assert _snapshot(old) == before


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_unwritable_out_is_one_line(command: str, tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory\n")
    module, *args = COMMANDS[command]
    r = run_cli(module, *args, "--out", str(blocker / "run"))
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert str(blocker / "run") in lines[0]
    assert "Traceback" not in r.stdout + r.stderr
    assert blocker.read_text() == "not a directory\n"
