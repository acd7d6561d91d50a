"""The building generator: the grid's topology counted independently (walls to the four neighbours and
the storeys above and below, facades exactly on the edges and the roof, the ground slab), areas that
agree between the two offices of a wall, seeded determinism, and the CLI's one-line errors."""

from __future__ import annotations

import itertools
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from building.scenario import parse_scenario
from building.scenario.generate import ACH, generate_building
from orchestrator.cli import app

F, R, C = 3, 4, 5


def _grid_neighbours(f: int, r: int, c: int) -> set[tuple[int, int, int]]:
    cand = [(f, r, c - 1), (f, r, c + 1), (f, r - 1, c), (f, r + 1, c), (f - 1, r, c), (f + 1, r, c)]
    return {(a, b, d) for a, b, d in cand if 0 <= a < F and 0 <= b < R and 0 <= d < C}


def _name(f: int, r: int, c: int) -> str:
    return f"f{f}-r{r}-c{c}"


def test_topology_is_the_grid() -> None:
    text = generate_building(F, R, C, seed=3)
    scn = parse_scenario(text, "gen")
    assert scn.name == f"campus-{F * R * C}"
    assert len(scn.zones) == F * R * C
    assert len(scn.walls) == F * (R * (C - 1) + (R - 1) * C) + (F - 1) * R * C
    for f, r, c in itertools.product(range(F), range(R), range(C)):
        want = {_name(*n) for n in _grid_neighbours(f, r, c)}
        assert set(scn.neighbours(_name(f, r, c))) == want
    edge = {
        _name(f, r, c)
        for f, r, c in itertools.product(range(F), range(R), range(C))
        if f == F - 1 or r in (0, R - 1) or c in (0, C - 1)
    }
    assert {fa.zone for fa in scn.facades} == edge
    assert len(scn.facades) == len(edge)  # one lumped facade each
    assert {b.zone for b in scn.boundaries} == {_name(0, r, c) for r in range(R) for c in range(C)}


def test_dimensions_agree_across_each_wall_and_airflow_is_the_ach() -> None:
    doc = tomllib.loads(generate_building(F, R, C, seed=5))
    zones = {z["name"]: z for z in doc["zones"]}
    for w in doc["walls"]:
        a, b = (zones[n] for n in w["zones"])
        fa, ra, ca = (int(p[1:]) for p in a["name"].split("-"))
        fb, rb, cb = (int(p[1:]) for p in b["name"].split("-"))
        if fa != fb:  # a slab: the two offices have the same footprint
            assert (a["length_m"], a["width_m"]) == (b["length_m"], b["width_m"])
            assert w["area_m2"] == pytest.approx(a["length_m"] * a["width_m"], rel=1e-5)
        elif ra != rb:  # along a column: same width, the wall is width × height
            assert a["length_m"] == b["length_m"]
            assert w["area_m2"] == pytest.approx(a["length_m"] * a["height_m"], rel=1e-5)
        else:  # along a row: same depth
            assert ca != cb
            assert a["width_m"] == b["width_m"]
            assert w["area_m2"] == pytest.approx(a["width_m"] * a["height_m"], rel=1e-5)
    for z in zones.values():
        volume = z["length_m"] * z["width_m"] * z["height_m"]
        assert z["airflow_m3_per_h"] == pytest.approx(ACH * volume, rel=1e-5)


def test_seeded_and_varied() -> None:
    a, b = generate_building(2, 2, 2, seed=1), generate_building(2, 2, 2, seed=1)
    assert a == b
    assert generate_building(2, 2, 2, seed=2) != a
    flat = generate_building(2, 2, 2, seed=1, spread=0.0)
    us = {w["u_w_per_m2k"] for w in tomllib.loads(flat)["walls"]}
    assert us == {0.3, 0.5}  # no spread: the nominal partition and slab values
    assert len({w["u_w_per_m2k"] for w in tomllib.loads(a)["walls"]}) == len(tomllib.loads(a)["walls"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (dict(floors=0, rows=1, cols=1), "floors must be an integer >= 1, got 0"),
        (dict(floors=1, rows=1, cols=1, spread=0.7), "spread must be within [0, 0.5)"),
    ],
)
def test_bad_arguments(args: dict[str, int | float], message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        generate_building(**args)  # type: ignore[arg-type]


def test_cli_writes_once_and_refuses_bad_sizes_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "b.toml"
    argv = [
        "scenarios",
        "generate",
        "--floors",
        "2",
        "--rows",
        "2",
        "--cols",
        "3",
        "--seed",
        "4",
        "--out",
        str(out),
    ]
    r = CliRunner().invoke(app, argv)
    assert r.exit_code == 0, r.output
    assert "12 zones" in r.output
    assert out.read_text() == generate_building(2, 2, 3, seed=4)
    again = CliRunner().invoke(app, argv)
    assert again.exit_code == 1
    assert "cannot write" in again.output
    assert out.read_text() == generate_building(2, 2, 3, seed=4)  # never overwritten
    big = CliRunner().invoke(app, ["scenarios", "generate", "--floors", "11", "--rows", "10", "--cols", "10"])
    assert big.exit_code == 1
    assert big.output.strip().splitlines() == [
        "error: generated 11x10x10: zones: at most 1000 zones, got 1100"
    ]
