"""Key expressions: builders give the documented strings, parsers invert them, bad names are refused."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from building.wire import keys

names = st.from_regex(r"[A-Za-z0-9_-]{1,12}", fullmatch=True)


def test_concrete_keys() -> None:
    assert keys.plant_state("hq") == "zonempc/hq/plant/state"
    assert keys.plant_history("hq") == "zonempc/hq/plant/history"
    assert keys.scenario("hq") == "zonempc/hq/scenario"
    assert keys.zone_plan("hq", "west") == "zonempc/hq/zone/west/plan"
    assert keys.zone_command("hq", "west") == "zonempc/hq/zone/west/command"
    assert keys.zone_telemetry("hq", "west") == "zonempc/hq/zone/west/telemetry"
    assert keys.alive("hq", "zone", "west") == "zonempc/hq/alive/zone/west"
    assert keys.alive("hq", "plant", "sim") == "zonempc/hq/alive/plant/sim"
    assert keys.alive("hq", "orchestrator", "o-1") == "zonempc/hq/alive/orchestrator/o-1"
    assert keys.history_selector("hq", 12) == "zonempc/hq/plant/history?since=12"


def test_wildcards() -> None:
    assert keys.all_plans("hq") == "zonempc/hq/zone/*/plan"
    assert keys.all_commands("hq") == "zonempc/hq/zone/*/command"
    assert keys.all_telemetry("hq") == "zonempc/hq/zone/*/telemetry"
    assert keys.all_alive("hq") == "zonempc/hq/alive/*/*"
    assert keys.all_alive("hq", "zone") == "zonempc/hq/alive/zone/*"
    assert keys.everything("hq") == "zonempc/hq/**"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a*", "$*", "a b", "é", "a?b", "a#", "a\n", 7, None])
def test_invalid_names_raise(bad: object) -> None:
    with pytest.raises(ValueError, match="invalid"):
        keys.plant_state(bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="invalid"):
        keys.zone_plan("hq", bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="invalid"):
        keys.alive("hq", "zone", bad)  # type: ignore[arg-type]
    assert not keys.is_valid_name(bad)


def test_invalid_role_raises() -> None:
    with pytest.raises(ValueError, match="role"):
        keys.alive("hq", "controller", "a")
    with pytest.raises(ValueError, match="role"):
        keys.all_alive("hq", "x")


@pytest.mark.parametrize("since", [-1, True, 1.0, "3"])
def test_history_selector_rejects_bad_since(since: object) -> None:
    with pytest.raises(ValueError, match="since"):
        keys.history_selector("hq", since)  # type: ignore[arg-type]


@given(building=names, zone=names)
def test_zone_of_inverts_builders(building: str, zone: str) -> None:
    for key in (
        keys.zone_plan(building, zone),
        keys.zone_command(building, zone),
        keys.zone_telemetry(building, zone),
        keys.alive(building, "zone", zone),
    ):
        assert keys.zone_of(key) == zone
        assert keys.building_of(key) == building
    assert keys.alive_of(keys.alive(building, "zone", zone)) == ("zone", zone)
    assert keys.alive_of(keys.alive(building, "plant", zone)) == ("plant", zone)


@pytest.mark.parametrize(
    "key",
    [
        "zonempc/hq/plant/state",
        "zonempc/hq/scenario",
        "zonempc/hq/zone/*/plan",
        "zonempc/hq/zone/west/other",
        "zonempc/hq/zone/west/plan/extra",
        "zonempc/hq/alive/plant/sim",
        "other/hq/zone/west/plan",
        "zonempc/h q/zone/west/plan",
        "zonempc//zone/west/plan",
        "",
        "zonempc",
    ],
)
def test_zone_of_rejects(key: str) -> None:
    assert keys.zone_of(key) is None


def test_zone_of_non_str_is_none() -> None:
    assert keys.zone_of(None) is None  # type: ignore[arg-type]
    assert keys.alive_of("zonempc/hq/alive/robot/x") is None
    assert keys.building_of("zonempc/*/plant/state") is None


@pytest.mark.parametrize(
    ("params", "since"),
    [(None, 0), ("", 0), ("since=7", 7), ("a=1;since=12", 12), ({"since": "3"}, 3), ({}, 0)],
)
def test_parse_since(params: object, since: int) -> None:
    assert keys.parse_since(params) == since  # type: ignore[arg-type]


@pytest.mark.parametrize("params", ["since=-1", "since=x", {"since": "1.5"}, "since=٣"])
def test_parse_since_rejects(params: object) -> None:
    with pytest.raises(ValueError, match="since"):
        keys.parse_since(params)  # type: ignore[arg-type]
