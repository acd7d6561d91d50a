"""The comparison on EnergyPlus's small office, short: Monday and Tuesday of the January week
(``zonempc compare eplus-small-office`` with thermostat, pid-os and gpc-physical; about 15 s). Only
what holds with margin is asserted (the week's figures: docs/figures.md, docs/make_eplus_figures.py).
Skipped without ``zonempc[energyplus]``."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("pyenergyplus")

from building.scenario import load_scenario
from orchestrator.compare import check_controllers, compare
from orchestrator.results import recorder_from_csv

NAMES = ("thermostat", "pid-os", "gpc-physical")


@pytest.fixture(scope="module")
def two_days(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    scn = dataclasses.replace(load_scenario("eplus-small-office"), duration_s=2 * 86400.0)
    out = tmp_path_factory.mktemp("eplus-compare")
    return out, compare(scn, list(NAMES), out)


def test_gpc_pre_heats_where_the_thermostat_starts_short(two_days: tuple[Path, dict[str, Any]]) -> None:
    """The ideal thermostat (EnergyPlus's own, the heating setpoint 17 → 21 °C at 8:00) starts every
    occupied day 4 K short; decoupled GPC with the occupancy shift sees the rise in its horizon and
    pre-heats: less than half the thermostat's discomfort and first-hour deviation (measured 1.8 vs
    5.0 K·h, 0.64 vs 4.0 K), at less than 40 % more heat (measured +24 % over these two days, +7 % over
    the week) and within 10 % of PID with optimum start's heat (measured +6 %)."""
    _, res = two_days
    t = {n: res[n]["total"] for n in NAMES}
    assert t["thermostat"]["start_dev_k"] > 3.5
    assert t["gpc-physical"]["discomfort_kh"] < 0.5 * t["thermostat"]["discomfort_kh"]
    assert t["gpc-physical"]["start_dev_k"] < 0.5 * t["thermostat"]["start_dev_k"]
    assert t["pid-os"]["start_dev_k"] < t["thermostat"]["start_dev_k"]
    assert t["gpc-physical"]["heating_kwh"] < 1.4 * t["thermostat"]["heating_kwh"]
    assert t["gpc-physical"]["heating_kwh"] <= 1.1 * t["pid-os"]["heating_kwh"]
    for n in NAMES:  # the heat the ideal loads reported (not the supply-air estimate)
        assert res[n]["settings"]["heat_source"] == "ideal loads"
        assert res[n]["settings"]["comfort_range"]


def test_a_heating_week_does_not_cool(two_days: tuple[Path, dict[str, Any]]) -> None:
    """``hvac_mode = "heating"``: the controllers' supply air is never colder than the room at the
    step (the GPC's QP row and PID's clip), so the ideal loads' cooling is what the room does within a
    step, under 2 % of the heat (it was 48 % when the controllers tracked 21 °C both ways)."""
    out, res = two_days
    for n in ("pid-os", "gpc-physical"):
        rec = recorder_from_csv(out / n / "timeseries.csv", 600.0)
        assert np.min(rec.num["t_supply_c"] - rec.num["t_room_c"]) >= -1e-9, n
        assert res[n]["total"]["cooling_kwh"] < 0.02 * res[n]["total"]["heating_kwh"], n


def test_thermostat_needs_energyplus() -> None:
    with pytest.raises(ValueError, match=r"'thermostat' is EnergyPlus's own thermostat; .*engine 'model'"):
        check_controllers(load_scenario("paper-six-offices"), ["gpc", "thermostat"])
