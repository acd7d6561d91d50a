"""zone_niceness: the hubs keep their CPU priority, the other zones of a one-machine run get LEAF_NICE."""

from __future__ import annotations

import re

from building.scenario import DEFAULT_SCENARIO, builtin_text, load_scenario, parse_scenario
from orchestrator.launch import LEAF_NICE, zone_niceness


def test_default_building_central_is_the_hub() -> None:
    scn = load_scenario(DEFAULT_SCENARIO)
    nice = zone_niceness(scn)
    assert nice.pop("central") == 0
    assert set(nice) == {"west", "east", "north", "above", "below"}
    assert set(nice.values()) == {LEAF_NICE}
    assert LEAF_NICE > 0


def test_no_walls_between_zones_means_no_hub_and_no_change() -> None:
    """Every zone has the same number of neighbours (none): nobody is deprioritised."""
    text = builtin_text(DEFAULT_SCENARIO)
    text = re.sub(r"(?ms)^\[\[walls\]\].*?(?=^\[\[|\Z)", "", text)
    scn = parse_scenario(text, "test:no-walls")
    assert all(not scn.neighbours(z) for z in scn.zone_names)
    assert set(zone_niceness(scn).values()) == {0}
