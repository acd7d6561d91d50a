"""The committed figures cannot go stale: the numbers behind them (docs/figures/numbers.json, written by
``python docs/make_figures.py``) equal what the code gives now, docs/figures.md is rendered from that
JSON, and every committed PNG is one the script makes.

Recomputed here: every group of numbers except ``winter_week`` (half a minute; set
``ZONEMPC_FIGURES_ALL=1`` to include it). The PNGs themselves are not compared pixel by pixel (they
depend on the matplotlib version); the numbers they plot are."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from orchestrator.paper_figures import FIGURES, GROUPS, compute, render_docs, stale

DOCS = Path(__file__).resolve().parents[2] / "docs"
COMMITTED = json.loads((DOCS / "figures" / "numbers.json").read_text())


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_numbers_behind_the_figures_are_fresh(group: str) -> None:
    _, slow = GROUPS[group]
    if slow and os.environ.get("ZONEMPC_FIGURES_ALL") != "1":
        pytest.skip(
            f"{group}: slow group, recomputed with ZONEMPC_FIGURES_ALL=1 (and by docs/make_figures.py)"
        )
    fresh = compute([group])[group]
    bad = stale(COMMITTED[group], fresh)
    assert not bad, f"docs/figures/numbers.json is stale ({group}); run `python docs/make_figures.py`: {bad}"


def test_a_changed_number_is_caught() -> None:
    """The check the freshness test makes fails on a value off by more than 1e-6 relative, and on a
    missing or extra key."""
    ref = {"a": 1.0, "b": 0.0}
    assert stale(ref, {"a": 1.0 + 1e-8, "b": 1e-12}) == []
    assert stale(ref, {"a": 1.001, "b": 0.0}) == ["a: committed 1.0, code 1.001"]
    assert stale(ref, {"a": 1.0}) == ["b"]


def test_figures_page_is_rendered_from_the_numbers() -> None:
    for path, text in render_docs(COMMITTED, DOCS).items():
        assert path.read_text(encoding="utf-8") == text, (
            f"{path} differs from numbers.json: run docs/make_figures.py"
        )


def test_every_committed_figure_is_made_by_the_script() -> None:
    pngs = {p.name for p in (DOCS / "figures").glob("*.png")}
    assert pngs == set(FIGURES)
    assert set(COMMITTED) == set(GROUPS)
    assert {spec[4] for spec in FIGURES.values()} <= set(GROUPS)
