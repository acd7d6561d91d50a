"""Run directories (plant_sim.rundir, orchestrator.cli_common.claim_out): a new or empty directory is
taken, one with files in it is refused untouched, default names never collide."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer

from building.scenario import load_scenario
from orchestrator import cli_common
from plant_sim.rundir import RunDirError, claim_dir, new_dir


def test_claim_dir_takes_a_new_or_empty_directory(tmp_path: Path) -> None:
    assert claim_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert (tmp_path / "a" / "b").is_dir()
    (tmp_path / "empty").mkdir()
    assert claim_dir(tmp_path / "empty") == tmp_path / "empty"


def test_claim_dir_refuses_a_used_directory_or_a_file(tmp_path: Path) -> None:
    used = tmp_path / "used"
    (used / "logs").mkdir(parents=True)
    with pytest.raises(RunDirError, match=r"used exists and is not empty"):
        claim_dir(used)
    assert [p.name for p in used.iterdir()] == ["logs"]
    (tmp_path / "f").write_text("x")
    with pytest.raises(RunDirError, match="not a directory"):
        claim_dir(tmp_path / "f")
    with pytest.raises(RunDirError, match="cannot create the directory"):
        claim_dir(tmp_path / "f" / "run")
    assert (tmp_path / "f").read_text() == "x"


def test_new_dir_adds_a_suffix_on_collision(tmp_path: Path) -> None:
    made = [new_dir(tmp_path / "runs", "x-run-20260101-000000") for _ in range(3)]
    assert [p.name for p in made] == [
        "x-run-20260101-000000",
        "x-run-20260101-000000-2",
        "x-run-20260101-000000-3",
    ]
    assert all(p.is_dir() for p in made)


def test_two_runs_in_the_same_second_get_two_directories(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli_common.time, "strftime", lambda fmt: "20260101-120000")
    scn = load_scenario("paper-decoupling")
    a = cli_common.claim_out(None, scn, "simulate")
    b = cli_common.claim_out(None, scn, "simulate")
    assert a != b
    assert a.is_dir()
    assert b.is_dir()
    assert a.parent == b.parent == Path("runs")
    (a / "timeseries.csv").write_text("")
    with pytest.raises(typer.Exit):
        cli_common.claim_out(a, scn, "simulate")
