"""The EnergyPlus comparison of docs/figures.md cannot go stale: its block is rendered from
docs/figures/eplus/numbers.json, its PNGs are the ones docs/make_eplus_figures.py makes, and (slow,
about seven minutes: two identifications and ten EnergyPlus weeks; with ``ZONEMPC_FIGURES_ALL=1``) the
numbers equal what the code gives now."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from orchestrator.eplus_figures import CONTROLLERS, PNGS, WEEKS, compute, render_doc, stale

DOCS = Path(__file__).resolve().parents[2] / "docs"
COMMITTED = json.loads((DOCS / "figures" / "eplus" / "numbers.json").read_text())


def test_eplus_block_is_rendered_from_the_numbers() -> None:
    text = (DOCS / "figures.md").read_text(encoding="utf-8")
    assert render_doc(text, COMMITTED) == text, "docs/figures.md differs: run docs/make_eplus_figures.py"
    assert set(COMMITTED) == set(WEEKS)
    for week in WEEKS:
        assert set(CONTROLLERS) <= set(COMMITTED[week])


def test_every_eplus_figure_is_made_by_the_script() -> None:
    assert {p.name for p in (DOCS / "figures" / "eplus").glob("*.png")} == set(PNGS)


def test_a_changed_eplus_number_is_caught() -> None:
    ref = {"w": {"a": 1.0, "orders": {"z": 2}}}
    assert stale(ref, {"w": {"a": 1.0 + 1e-9, "orders": {"z": 2}}}) == []
    assert stale(ref, {"w": {"a": 1.01, "orders": {"z": 2}}}) == ["w.a: committed 1.0, code 1.01"]
    assert stale(ref, {"w": {"a": 1.0, "orders": {"z": 3}}}) == ["w.orders.z: committed 2, code 3"]
    assert stale(ref, {"w": {"orders": {"z": 2}}}) == ["w.a"]


def test_eplus_numbers_are_fresh(tmp_path: Path) -> None:
    pytest.importorskip("pyenergyplus")
    if os.environ.get("ZONEMPC_FIGURES_ALL") != "1":
        pytest.skip("slow (about seven minutes): recomputed with ZONEMPC_FIGURES_ALL=1")
    bad = stale(COMMITTED, compute(tmp_path))
    assert not bad, f"docs/figures/eplus/numbers.json is stale; run docs/make_eplus_figures.py: {bad}"
