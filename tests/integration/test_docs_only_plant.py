"""Conformance: the real zone processes, controlled by a plant written from the docs alone.

``docs_only_plant`` imports nothing from the project; this test does (the reference ``simulate``, the
fixtures). The zones get their scenario from the plant's ``scenario`` queryable (no local copy), are
run for 3 × the scenario's steps (past ``duration_s``: zones run for as long as States arrive), and
over the scenario's span the room temperatures and supply air equal ``zonempc simulate``'s.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from docs_only_plant import DocsOnlyPlant

from building.scenario import parse_scenario
from building.transport.bus import wait_for_liveliness
from orchestrator.simulate import simulate

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

ROOT = Path(__file__).parents[2]
SCENARIO_FILE = ROOT / "building" / "scenario" / "builtin" / "paper-six-offices.toml"


def docs_example() -> str:
    """The example scenario of docs/scenario-format.md (two offices, GPC and PID, daily weather, an
    outdoor step, an open window, occupant gains): what a vendor would start from."""
    page = (ROOT / "docs" / "scenario-format.md").read_text()
    start = page.index("```toml", page.index("## Example")) + len("```toml")
    return page[start : page.index("```", start)]


@pytest.mark.parametrize("which", ["paper-six-offices", "docs-example"])
def test_zones_controlled_by_a_docs_only_plant_for_three_scenario_durations(
    spawn_node, router: zenoh.Session, endpoint: str, which: str
) -> None:
    b = "docsonly"
    text = SCENARIO_FILE.read_text() if which == "paper-six-offices" else docs_example()
    plant = DocsOnlyPlant(text, b, endpoint, deadline_s=5.0)
    try:
        names = plant.model.zones
        n = plant.model.n_steps
        assert n == 173  # 1 day at dt 500 s
        for z in names:  # no scenario argument: each zone queries the plant's
            spawn_node(f"zone {z}", "zone_controller", z, "--connect", endpoint, "--building", b)
        wait_for_liveliness(router, f"zonempc/{b}/alive/zone/*", len(names), timeout_s=30)
        t0 = time.monotonic()
        plant.run(3 * n)
        elapsed = time.monotonic() - t0
    finally:
        plant.close()

    assert len(plant.rows) == 3 * n
    assert plant.failsafe == dict.fromkeys(names, 0), plant.failsafe
    assert all(m != "failsafe" for r in plant.rows for m in r.mode)
    assert plant.dropped == {}, plant.dropped
    assert elapsed < 90, f"{3 * n} steps took {elapsed:.1f} s"  # about 5 s when quiet

    ref = simulate(parse_scenario(text, str(SCENARIO_FILE))).recorder  # (the example needs no file)
    assert ref.zones == tuple(names)
    t_room = np.array([r.t_room_c for r in plant.rows[:n]])
    t_supply = np.array([r.t_supply_c for r in plant.rows[:n]])
    d_room = float(np.max(np.abs(t_room - ref.num["t_room_c"])))
    d_supply = float(np.max(np.abs(t_supply - ref.num["t_supply_c"])))
    print(f"docs-only plant: {3 * n} steps in {elapsed:.2f} s; max |ΔT| {d_room:.3g}, |ΔTu| {d_supply:.3g} K")
    assert d_room <= 1e-9
    assert d_supply <= 1e-9
    # past the span the building is still controlled: the setpoints are tracked
    expected = {"paper-six-offices": [24.0, 24.0, 21.0, 21.0, 21.0, 21.0], "docs-example": [19.0, 21.0]}
    last = np.array(plant.rows[-1].t_room_c)
    assert np.all(np.abs(last - expected[which]) < 0.05), last


def test_docs_only_plant_restarted_with_a_new_run_and_zones_in_reverse_order(
    spawn_node, router: zenoh.Session, endpoint: str
) -> None:
    """A second docs-only plant takes over at k = 60 with a new run id, its own (reversed) zone order
    and the first one's log as history: the zones resync from it and the run equals simulate."""
    b = "docsonly2"
    text = SCENARIO_FILE.read_text()
    first = DocsOnlyPlant(text, b, endpoint, deadline_s=5.0)
    names = first.model.zones
    n = first.model.n_steps
    logs = []
    try:
        for z in names:
            c = spawn_node(f"zone {z}", "zone_controller", z, "--connect", endpoint, "--building", b)
            logs.append(c.log_path)
        wait_for_liveliness(router, f"zonempc/{b}/alive/zone/*", len(names), timeout_s=30)
        first.run(60)
    finally:
        first.close()
    second = DocsOnlyPlant(text, b, endpoint, deadline_s=5.0, order=list(range(len(names)))[::-1])
    try:
        assert second.run_id != first.run_id
        second.rows = list(first.rows)
        second.t_room, second.k_next = first.t_room, first.k_next
        second.run(2 * n - 60)
    finally:
        second.close()

    assert first.failsafe == dict.fromkeys(names, 0), first.failsafe
    assert second.failsafe == dict.fromkeys(names, 0), second.failsafe
    assert first.dropped == {}, first.dropped
    assert second.dropped == {}, second.dropped
    for log in logs:
        assert "resynced from the plant's history" in log.read_text(), log
    ref = simulate(parse_scenario(text, str(SCENARIO_FILE))).recorder
    t_room = np.array([r.t_room_c for r in second.rows[:n]])
    t_supply = np.array([r.t_supply_c for r in second.rows[:n]])
    d = max(
        float(np.max(np.abs(t_room - ref.num["t_room_c"]))),
        float(np.max(np.abs(t_supply - ref.num["t_supply_c"]))),
    )
    print(f"restarted docs-only plant: max difference {d:.3g}")
    assert d <= 1e-9


def test_docs_only_plant_with_a_supply_rate_limit(spawn_node, router: zenoh.Session, endpoint: str) -> None:
    """The docs' example with ``dt_supply_max_c = 1.0``: its GPC zone must answer State(0)."""
    b = "docsonly3"
    text = docs_example().replace("lambda_u = 40.0\n", "lambda_u = 40.0\ndt_supply_max_c = 1.0\n", 1)
    assert "dt_supply_max_c" in text
    plant = DocsOnlyPlant(text, b, endpoint, deadline_s=2.0)
    try:
        for z in plant.model.zones:
            spawn_node(f"zone {z}", "zone_controller", z, "--connect", endpoint, "--building", b)
        wait_for_liveliness(router, f"zonempc/{b}/alive/zone/*", len(plant.model.zones), timeout_s=30)
        plant.run(3)
    finally:
        plant.close()
    assert plant.failsafe == dict.fromkeys(plant.model.zones, 0), plant.failsafe
