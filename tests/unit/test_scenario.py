"""Scenario format: built-ins load, the facade tuning reproduces eq. 10, and broken files fail with a path."""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from building.errors import ScenarioError
from building.scenario import (
    DEFAULT_SCENARIO,
    ControllerSettings,
    Scenario,
    builtin_names,
    builtin_text,
    load_scenario,
    parse_scenario,
)
from building.scenario.profiles import Profile
from building.scenario.spec import GENERATED_BUILTINS
from orchestrator.cli_scenarios import scenarios_app

PAPER_D = 0.02384  # eq. 10 numerator
OUTER = ("west", "east", "north", "above", "below")

SMALL = """\
[scenario]
name = "small"
description = "two zones"
dt_s = 500.0
duration_s = 3600.0

[controller]
n_pred = 10
n_ctrl = 5

[weather]
t_out_c = 5.0

[[zones]]
name = "central"
volume_m3 = 48.125
airflow_m3_per_h = 100.0
setpoint_c = { kind = "steps", initial = 21.0, times_s = [600.0, 1200.0], values = [22.0, 23.0] }

[[zones]]
name = "west"
length_m = 5.5
width_m = 2.5
height_m = 3.5
airflow_m3_per_h = 100.0

[zones.controller]
lambda_u = 10.0

[[walls]]
zones = ["central", "west"]
area_m2 = 8.75
u_w_per_m2k = 0.3

[[boundaries]]
zone = "central"
area_m2 = 19.25
u_w_per_m2k = 0.3
t_c = 20.0

[[facades]]
zone = "west"
area_m2 = 4.4
u_w_per_m2k = 0.7594

[[events]]
kind = "outdoor_step"
t_s = 1800.0
delta_c = -10.0
"""


def test_small_text_parses() -> None:
    s = parse_scenario(SMALL, "small.toml")
    assert s.zone_names == ("central", "west")
    assert s.n_steps == 7
    assert s.zones[1].volume_m3 == pytest.approx(48.125)
    assert s.zones[0].controller == ControllerSettings(n_pred=10, n_ctrl=5)
    assert s.zones[1].controller.lambda_u == 10.0
    assert s.zones[1].controller.n_pred == 10  # file default kept where the zone does not override
    assert s.t_out_c == Profile("constant", value=5.0)
    assert s.neighbours("central") == ("west",)
    assert s.zone_index("west") == 1
    assert s.text == SMALL
    with pytest.raises(KeyError, match="nort"):
        s.zone_index("nort")


# ------------------------------------------------------------------------------------------ built-ins


def test_default_is_builtin() -> None:
    names = builtin_names()
    assert DEFAULT_SCENARIO in names
    assert {"paper-decoupling", "paper-disturbance", "paper-occupancy", "paper-constrained"} <= set(names)


# the built-ins that model the paper's building: not the generated campuses, not EnergyPlus's
# (eplus-small-office: its own tests)
PAPER_BUILDINGS = [
    n
    for n in builtin_names()
    if n not in GENERATED_BUILTINS
    and parse_scenario(builtin_text(n), n, weather=False).plant_engine == "model"
]


@pytest.mark.parametrize("name", builtin_names())
def test_every_builtin_loads_and_round_trips(name: str) -> None:
    import importlib.util

    engine = parse_scenario(builtin_text(name), name, weather=False).plant_engine
    if engine == "energyplus" and importlib.util.find_spec("pyenergyplus") is None:
        pytest.skip("its weather comes with zonempc[energyplus]")
    s = load_scenario(name)
    assert s.name == name
    assert s.source == f"builtin:{name}"
    assert s.description
    assert "\n" not in s.description
    assert builtin_text(name).startswith("#")
    assert parse_scenario(builtin_text(name), "copy.toml") == parse_scenario(s.text, "copy.toml")


@pytest.mark.parametrize("name", PAPER_BUILDINGS)
def test_paper_builtin_is_the_six_offices(name: str) -> None:
    s = load_scenario(name)
    assert s.zone_names == ("central", *OUTER)
    assert s.neighbours("central") == OUTER
    assert s.zones[0].controller.tc_s == pytest.approx(1718.8)
    assert -500.0 / math.log(0.7476) == pytest.approx(1718.8, abs=0.1)


def _outer_disturbance_gain(s: Scenario, zone: str) -> float:
    """d of the paper's eq. 10 by ZOH over one step of the decoupled zone, computed from the raw fields."""
    z = s.zones[s.zone_index(zone)]
    c = s.physics.rho_kg_per_m3 * s.physics.cp_j_per_kgk * z.volume_m3
    ua_walls = sum(w.area_m2 * w.u_w_per_m2k for w in s.walls if zone in w.zones)
    ua_bound = sum(b.area_m2 * b.u_w_per_m2k for b in s.boundaries if b.zone == zone)
    ua_facade = sum(f.area_m2 * f.u_w_per_m2k for f in s.facades if f.zone == zone)
    flow = s.physics.rho_kg_per_m3 * s.physics.cp_j_per_kgk * z.airflow_m3_per_h / 3600.0
    alpha = (flow + ua_walls + ua_bound + ua_facade) / c
    gamma = (1.0 - math.exp(-alpha * s.dt_s)) / alpha
    return gamma * ua_facade / c


@pytest.mark.parametrize("name", PAPER_BUILDINGS)
@pytest.mark.parametrize("zone", OUTER)
def test_facade_reproduces_paper_disturbance_gain(name: str, zone: str) -> None:
    s = load_scenario(name)
    assert s.dt_s == 500.0
    assert _outer_disturbance_gain(s, zone) == pytest.approx(PAPER_D, rel=1e-3)


def test_load_file_and_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    s = load_scenario(p)
    assert s.source == str(p)
    assert load_scenario(str(p)).name == "small"
    with pytest.raises(ScenarioError, match=r"nope\.toml: no such file.*paper-six-offices"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match=r"not a built-in.*paper-occupancy"):
        load_scenario("no-such-scenario")


# ------------------------------------------------------------------------------------- broken files


def _mutate(old: str, new: str) -> str:
    assert old in SMALL, old
    return SMALL.replace(old, new, 1)


BROKEN = [
    pytest.param(
        _mutate('zones = ["central", "west"]', 'zones = ["central", "wset"]'),
        r"walls\[0\]\.zones\[1\]: unknown zone 'wset' \(did you mean 'west'\?\) \(zones: central, west\)",
        id="unknown-zone-in-wall",
    ),
    pytest.param(
        _mutate("area_m2 = 8.75", "area_m2 = -8.75"), r"walls\[0\]\.area_m2: must be > 0", id="neg-area"
    ),
    pytest.param(_mutate("dt_s = 500.0", "dt_s = 0"), r"scenario\.dt_s: must be > 0, got 0", id="dt-zero"),
    pytest.param(
        _mutate("airflow_m3_per_h = 100.0\nsetpoint_c", "setpoint_c"),
        r"zones\[0\]: missing required key 'airflow_m3_per_h'",
        id="missing-airflow",
    ),
    pytest.param(
        _mutate("airflow_m3_per_h = 100.0\nsetpoint_c", "airflow_m3_per_hr = 100.0\nsetpoint_c"),
        r"zones\[0\]\.airflow_m3_per_hr: unknown key 'airflow_m3_per_hr'"
        r" \(did you mean 'airflow_m3_per_h'\?\)",
        id="unknown-key",
    ),
    pytest.param(
        _mutate("t_c = 20.0", "t_c = true"),
        r"boundaries\[0\]\.t_c: expected a number, got boolean \(true\)",
        id="bool-as-number",
    ),
    pytest.param(
        _mutate("n_ctrl = 5", "n_ctrl = 11"),
        r"controller\.n_ctrl: need 1 <= n_ctrl <= n_pred, got n_ctrl=11, n_pred=10",
        id="n_ctrl>n_pred",
    ),
    pytest.param(
        _mutate("lambda_u = 10.0", "n_ctrl = 12"),
        r"zones\[1\]\.controller\.n_ctrl: need 1 <= n_ctrl <= n_pred",
        id="zone-n_ctrl>n_pred",
    ),
    pytest.param(
        _mutate("times_s = [600.0, 1200.0]", "times_s = [1200.0, 600.0]"),
        r"zones\[0\]\.setpoint_c\.times_s: times must be strictly increasing",
        id="times-not-increasing",
    ),
    pytest.param(
        _mutate("values = [22.0, 23.0]", "values = [22.0]"),
        r"zones\[0\]\.setpoint_c\.values: need one value per time",
        id="steps-length-mismatch",
    ),
    pytest.param(_mutate("dt_s = 500.0", "dt_s = = 500.0"), r"invalid TOML: .*line 4", id="toml-syntax"),
    pytest.param(
        _mutate('name = "west"', 'name = "central"'),
        r"zones\[1\]\.name: duplicate zone name 'central' \(also zones\[0\]\)",
        id="duplicate-zone",
    ),
    pytest.param(
        _mutate('zones = ["central", "west"]', 'zones = ["west", "west"]'),
        r"walls\[0\]\.zones: a wall needs two distinct zones",
        id="wall-same-zone",
    ),
    pytest.param(
        SMALL + '\n[[walls]]\nzones = ["west", "central"]\narea_m2 = 1.0\nu_w_per_m2k = 0.3\n',
        r"walls\[1\]\.zones: duplicate wall between 'west' and 'central' \(also walls\[0\]\)",
        id="duplicate-wall",
    ),
    pytest.param(
        _mutate("duration_s = 3600.0", "duration_s = 100.0"),
        r"scenario\.duration_s: must be >= dt_s",
        id="duration<dt",
    ),
    pytest.param(
        _mutate("t_out_c = 5.0", "t_out_c = inf"), r"weather\.t_out_c: must be finite", id="non-finite"
    ),
    pytest.param(
        _mutate("t_out_c = 5.0", 't_out_c = { kind = "daly", hours = [0.0], values = [1.0] }'),
        r"weather\.t_out_c\.kind: unknown profile kind 'daly' \(did you mean 'daily'\?\)",
        id="profile-kind",
    ),
    pytest.param(
        _mutate("t_out_c = 5.0", 't_out_c = { kind = "daily", hours = [0.0, 25.0], values = [1.0, 2.0] }'),
        r"weather\.t_out_c\.hours: hours of day must lie in \[0, 24\]",
        id="daily-hours",
    ),
    pytest.param(
        _mutate(
            "t_out_c = 5.0", 't_out_c = { kind = "epw", file = "x.epw", start_month = 1, start_day = 9 }'
        ),
        r"weather\.t_out_c\.file: no such weather file 'x\.epw'",
        id="epw",
    ),
    pytest.param(
        _mutate("n_ctrl = 5", "n_ctrl = 5\nt_supply_min_c = 30.0\nt_supply_max_c = 20.0"),
        r"controller\.t_supply_min_c: need t_supply_min_c < t_supply_max_c",
        id="supply-limits",
    ),
    pytest.param(
        _mutate("n_ctrl = 5", "n_ctrl = 5\nlambda_y = -1.0"),
        r"controller\.lambda_y: must be > 0",
        id="neg-lambda",
    ),
    pytest.param(
        _mutate("n_ctrl = 5", "n_ctrl = 5.0"),
        r"controller\.n_ctrl: expected an integer, got float \(5\.0\)",
        id="float-as-int",
    ),
    pytest.param(
        _mutate("setpoint_c = {", "occupancy = 2.0\nsetpoint_c = {"),
        r"zones\[0\]\.occupancy: occupancy must stay within \[0, 1\]",
        id="occupancy-range",
    ),
    pytest.param(_mutate("t_s = 1800.0", "t_s = -1.0"), r"events\[0\]\.t_s: must be >= 0", id="event-time"),
    pytest.param(
        _mutate('kind = "outdoor_step"', 'kind = "door"'),
        r"events\[0\]\.kind: unknown value 'door'",
        id="event-kind",
    ),
    pytest.param(
        _mutate('[[facades]]\nzone = "west"', '[[facades]]\nzone = "nort"'),
        r"facades\[0\]\.zone: unknown zone 'nort'",
        id="unknown-zone-in-facade",
    ),
    pytest.param(
        _mutate("volume_m3 = 48.125", "volume_m3 = 48.125\nheight_m = 3.0"),
        r"zones\[0\]\.height_m: give either volume_m3 or",
        id="volume-and-dims",
    ),
    pytest.param(
        _mutate('name = "west"', 'name = "west wing"'),
        r"zones\[1\]\.name: 'west wing' is not a valid name",
        id="zone-name-chars",
    ),
    pytest.param(
        SMALL.replace("[weather]\nt_out_c = 5.0\n", ""),
        r"weather: missing required table \[weather\]",
        id="no-weather",
    ),
    pytest.param(SMALL + "\n[extra]\nx = 1\n", r"extra: unknown key 'extra'", id="unknown-table"),
]


@pytest.mark.parametrize(("text", "pattern"), BROKEN)
def test_broken_scenario_names_file_and_field(text: str, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=r"^broken\.toml: " + pattern):
        parse_scenario(text, "broken.toml")


def test_controller_settings_validate_directly() -> None:
    with pytest.raises(ScenarioError, match=r"controller\.n_ctrl"):
        ControllerSettings(n_pred=5, n_ctrl=6)
    with pytest.raises(ScenarioError, match=r"controller\.tc_s: must be > 0"):
        ControllerSettings(tc_s=0.0)
    with pytest.raises(ScenarioError, match=r"controller\.dt_supply_room_max_c: must be > 0"):
        ControllerSettings(dt_supply_room_max_c=0.0)
    with pytest.raises(ScenarioError, match=r"controller\.t_room_min_c: need t_room_min_c < t_room_max_c"):
        ControllerSettings(t_room_min_c=22.0, t_room_max_c=21.0)
    with pytest.raises(ScenarioError, match=r"controller\.t_room_max_c: must lie in \[-60, 80\]"):
        ControllerSettings(t_room_max_c=200.0)


def test_new_controller_options_parse_from_toml() -> None:
    """pid_optimum_start, disturbance_model and eq. 16-17's options are read from [controller]."""
    text = builtin_text("paper-six-offices").replace(
        "kc = 1.0\n",
        "kc = 1.0\npid_optimum_start = true\ndisturbance_model = false\ndt_supply_room_max_c = 4.0\n"
        "t_room_min_c = 18.0\nt_room_max_c = 26.0\n",
        1,
    )
    c = parse_scenario(text, "x.toml").zones[0].controller
    assert (c.pid_optimum_start, c.disturbance_model) == (True, False)
    assert (c.dt_supply_room_max_c, c.t_room_min_c, c.t_room_max_c) == (4.0, 18.0, 26.0)
    with pytest.raises(ScenarioError, match=r"^x\.toml: .*pid_optimum_start.*boolean"):
        parse_scenario(text.replace("pid_optimum_start = true", "pid_optimum_start = 1"), "x.toml")


def test_hvac_mode_and_comfort_range_parse_from_toml() -> None:
    """hvac_mode (file-wide and per zone) and the comfort range profiles; bad values end with one line
    naming the field."""
    text = builtin_text("paper-six-offices").replace("kc = 1.0\n", 'kc = 1.0\nhvac_mode = "heating"\n', 1)
    text = text.replace(
        "setpoint_c = 21.0\n",
        'setpoint_c = 21.0\ncomfort_max_c = { kind = "weekly", start_h = 8.0, end_h = 18.0, '
        "value_in = 24.0, value_out = 26.0 }\n",
        1,
    )
    scn = parse_scenario(text, "x.toml")
    z0 = scn.zones[scn.zone_index("east")]  # the first zone with `setpoint_c = 21.0`
    assert {z.controller.hvac_mode for z in scn.zones} == {"heating"}
    assert z0.controller.supply_room_bounds() == (0.0, None)
    assert z0.comfort_min_c is None
    assert z0.comfort_max_c is not None
    lo, hi = z0.comfort_range
    assert lo == z0.setpoint_c
    t = np.array([7.0, 9.0]) * 3600.0
    np.testing.assert_array_equal(hi.sample(t), [26.0, 24.0])
    z1 = scn.zones[scn.zone_index("north")]
    assert z1.comfort_range == (z1.setpoint_c, z1.setpoint_c)
    cooling = ControllerSettings(hvac_mode="cooling", dt_supply_room_max_c=3.0)
    assert cooling.supply_room_bounds() == (-3.0, 0.0)
    with pytest.raises(ScenarioError, match=r"^x\.toml: controller\.hvac_mode: unknown value 'heat' .*heat"):
        parse_scenario(text.replace('hvac_mode = "heating"', 'hvac_mode = "heat"'), "x.toml")
    with pytest.raises(ScenarioError, match=r"^x\.toml: zones\[2\]\.comfort_max_c.*within \[-60, 80\]"):
        parse_scenario(text.replace("value_in = 24.0", "value_in = 124.0"), "x.toml")


# ----------------------------------------------------------------------------------------------- CLI


def _cli() -> typer.Typer:
    app = typer.Typer()
    app.add_typer(scenarios_app, name="scenarios")
    return app


def test_cli_lists_every_builtin() -> None:
    result = CliRunner().invoke(_cli(), ["scenarios"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    for name in builtin_names():
        (line,) = [ln for ln in lines if ln.split()[0] == name]
        assert tomllib.loads(builtin_text(name))["scenario"]["description"] in line
    assert re.search(rf"^{DEFAULT_SCENARIO} .*\(default\)$", result.output, re.MULTILINE)


def test_cli_show_prints_parseable_toml() -> None:
    result = CliRunner().invoke(_cli(), ["scenarios", "show", "paper-disturbance"])
    assert result.exit_code == 0, result.output
    assert result.stdout == builtin_text("paper-disturbance")
    s = parse_scenario(result.stdout, "shown.toml")
    assert s.outdoor_steps[0].delta_c == -10.0


def test_cli_show_unknown_exits_1() -> None:
    result = CliRunner().invoke(_cli(), ["scenarios", "show", "paper-six-ofices"])
    assert result.exit_code == 1
    assert "unknown built-in scenario 'paper-six-ofices'" in result.stderr
    assert "paper-six-offices" in result.stderr
    assert result.stdout == ""


def test_docs_example_parses() -> None:
    doc = (Path(__file__).parents[2] / "docs" / "scenario-format.md").read_text()
    example = re.search(r"## Example\n\n```toml\n(.*?)```", doc, re.DOTALL)
    assert example is not None
    s = parse_scenario(example.group(1), "doc-example.toml")
    assert s.zone_names == ("a", "b")
    assert s.zones[1].controller.kind == "pid"
    assert s.zones[0].controller.lambda_u == 40.0


# ------------------------------------------------------------------------ physical and size bounds


def _many(n_zones: int, dt_s: float = 600.0, duration_s: float = 86400.0) -> str:
    """A chain of ``n_zones`` small offices."""
    zones = "".join(
        f'[[zones]]\nname = "z{i}"\nvolume_m3 = 48.0\nairflow_m3_per_h = 100.0\n' for i in range(n_zones)
    )
    return (
        f'[scenario]\nname = "many"\ndt_s = {dt_s}\nduration_s = {duration_s}\n'
        f"[weather]\nt_out_c = 5.0\n{zones}"
    )


BOUNDS = [
    pytest.param(
        _mutate("dt_s = 500.0", "dt_s = 1e-9"),
        r"scenario\.dt_s: must be within \[1, 86400\] s \(1 s … 1 day\), got 1e-09$",
        id="dt-tiny",
    ),
    pytest.param(
        _mutate("dt_s = 500.0\nduration_s = 3600.0", "dt_s = 172800.0\nduration_s = 345600.0"),
        r"scenario\.dt_s: must be within \[1, 86400\] s",
        id="dt-two-days",
    ),
    pytest.param(
        _mutate("duration_s = 3600.0", "duration_s = 1e9"),
        r"scenario\.duration_s: must be <= 3\.1536e\+08 s \(10 years\), got 1e\+09$",
        id="duration-30-years",
    ),
    pytest.param(
        _mutate("dt_s = 500.0\nduration_s = 3600.0", "dt_s = 1.0\nduration_s = 2e6"),
        r"scenario\.duration_s: at most 1000000 steps of dt_s, got 2000000",
        id="too-many-steps",
    ),
    pytest.param(
        _many(10, dt_s=1.0, duration_s=500_000.0),
        r"scenario\.duration_s: at most 4000000 zone-steps \(steps × zones\), got 500000 steps × 10 zones$",
        id="too-many-zone-steps",
    ),
    pytest.param(_many(1001), r"zones: at most 1000 zones, got 1001$", id="too-many-zones"),
    pytest.param(
        _mutate("n_pred = 10", "n_pred = 10000"),
        r"controller\.n_pred: must be <= 200 steps, got 10000$",
        id="horizon-10000",
    ),
    pytest.param(
        _mutate("n_ctrl = 5", "n_ctrl = 5\nshift_candidates = 201"),
        r"controller\.shift_candidates: must be <= 200 steps",
        id="shift-candidates",
    ),
    pytest.param(
        _mutate("lambda_u = 10.0", "shift_delays = 500"),
        r"zones\[1\]\.controller\.shift_delays: must be <= 200 steps",
        id="shift-delays",
    ),
    pytest.param(
        _mutate("values = [22.0, 23.0]", "values = [22.0, 1e308]"),
        r"zones\[0\]\.setpoint_c\.values\[1\]: must be within ±1e\+12, got 1e\+308$",
        id="setpoint-1e308",
    ),
    pytest.param(
        _mutate("values = [22.0, 23.0]", "values = [22.0, 95.0]"),
        r"zones\[0\]\.setpoint_c: must stay within \[-60, 80\] °C \(air\), got values in \[21, 95\]$",
        id="setpoint-hot",
    ),
    pytest.param(
        _mutate("volume_m3 = 48.125", "volume_m3 = 48.125\nt_init_c = -100.0"),
        r"zones\[0\]\.t_init_c: must be within \[-60, 80\] °C \(air\), got -100$",
        id="t-init",
    ),
    pytest.param(
        _mutate("n_ctrl = 5", "n_ctrl = 5\nt_supply_max_c = 120.0"),
        r"controller\.t_supply_max_c: must be within \[-60, 80\] °C \(air\), got 120$",
        id="supply-max",
    ),
    pytest.param(
        _mutate("lambda_u = 10.0", "t_supply_min_c = -70.0"),
        r"zones\[1\]\.controller\.t_supply_min_c: must be within \[-60, 80\] °C",
        id="zone-supply-min",
    ),
    pytest.param(
        _mutate("t_c = 20.0", "t_c = 500.0"),
        r"boundaries\[0\]\.t_c: must be within \[-60, 80\] °C \(air\), got 500$",
        id="boundary-t",
    ),
    pytest.param(
        _mutate("t_out_c = 5.0", "t_out_c = 90.0"),
        r"weather\.t_out_c: must stay within \[-60, 80\] °C \(air\) with the outdoor_step events,"
        r" got values in \[80, 90\]$",
        id="outdoor-hot",
    ),
    pytest.param(
        _mutate(
            "t_out_c = 5.0", 't_out_c = { kind = "daily", hours = [4.0, 16.0], values = [-55.0, -40.0] }'
        ),
        r"weather\.t_out_c: must stay within \[-60, 80\] °C \(air\) with the outdoor_step events,"
        r" got values in \[-65, -40\]$",
        id="outdoor-cold-with-step",
    ),
    pytest.param(
        _mutate("delta_c = -10.0", "delta_c = -1000.0"),
        r"events\[0\]\.delta_c: must be within \[-140, 140\] K, got -1000$",
        id="outdoor-step",
    ),
    pytest.param(
        _mutate("area_m2 = 8.75\nu_w_per_m2k = 0.3", "area_m2 = 8.75\nu_w_per_m2k = 50.0"),
        r"walls\[0\]\.u_w_per_m2k: must be <= 10 W/\(m² K\), got 50$",
        id="wall-u",
    ),
    pytest.param(
        _mutate("area_m2 = 8.75", "area_m2 = 1e5"),
        r"walls\[0\]\.area_m2: must be <= 10000 m², got 100000$",
        id="wall-area",
    ),
    pytest.param(
        _mutate("u_w_per_m2k = 0.7594", "u_w_per_m2k = 1e308"),
        r"facades\[0\]\.u_w_per_m2k: must be within ±1e\+12, got 1e\+308$",
        id="facade-1e308",
    ),
    pytest.param(
        _mutate("area_m2 = 19.25", "area_m2 = 0.0"), r"boundaries\[0\]\.area_m2: must be > 0", id="area-zero"
    ),
    pytest.param(
        _mutate("volume_m3 = 48.125", "volume_m3 = 1e7"),
        r"zones\[0\]\.volume_m3: must be <= 1e\+06 m³, got 1e\+07$",
        id="volume",
    ),
    pytest.param(
        _mutate("length_m = 5.5", "length_m = 1e6"),
        r"zones\[1\]\.length_m: length_m × width_m × height_m must be <= 1e\+06 m³, got 8\.75e\+06$",
        id="dims-volume",
    ),
    pytest.param(
        _mutate("airflow_m3_per_h = 100.0\nsetpoint_c", "airflow_m3_per_h = 1e7\nsetpoint_c"),
        r"zones\[0\]\.airflow_m3_per_h: must be <= 1e\+06 m³/h, got 1e\+07$",
        id="airflow",
    ),
    pytest.param(
        _mutate("volume_m3 = 48.125", "volume_m3 = 48.125\ngains_w = -1e8"),
        r"zones\[0\]\.gains_w: must stay within \[-1e\+07, 1e\+07\] W, got values in \[-1e\+08, -1e\+08\]$",
        id="gains",
    ),
    pytest.param(
        _mutate("lambda_u = 10.0", "lambda_u = 1e10"),
        r"zones\[1\]\.controller\.lambda_u: must be <= 1e\+09, got 1e\+10$",
        id="weight",
    ),
    pytest.param(
        _mutate("n_ctrl = 5", "n_ctrl = 5\ntc_s = 1e9"),
        r"controller\.tc_s: must be <= 1e\+07 s",
        id="tc",
    ),
    pytest.param(
        SMALL + "\n[physics]\nrho_kg_per_m3 = 1000.0\n",
        r"physics\.rho_kg_per_m3: must be <= 5 kg/m³, got 1000$",
        id="rho",
    ),
    pytest.param(
        SMALL + '\n[[events]]\nkind = "window"\nzone = "west"\nstart_s = 0.0\nduration_s = 60.0\n'
        "ua_w_per_k = 1e7\n",
        r"events\[1\]\.ua_w_per_k: must be <= 1e\+06 W/K",
        id="window-ua",
    ),
    pytest.param(
        _mutate("times_s = [600.0, 1200.0]", f"times_s = [{', '.join(['1.0'] * 100_001)}]"),
        r"zones\[0\]\.setpoint_c\.times_s: at most 100000 entries, got 100001$",
        id="long-array",
    ),
]


@pytest.mark.parametrize(("text", "pattern"), BOUNDS)
def test_out_of_bounds_scenario_names_file_and_field(text: str, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=r"^broken\.toml: " + pattern) as info:
        parse_scenario(text, "broken.toml")
    assert "\n" not in str(info.value)


def test_bounds_admit_the_largest_allowed_sizes() -> None:
    """At the bounds, not beyond: 1000 zones, n_pred 200, 4e6 zone-steps, -60 … 80 °C, dt 1 s … 1 day."""
    assert len(parse_scenario(_many(1000), "ok.toml").zones) == 1000
    assert parse_scenario(_many(4, dt_s=1.0, duration_s=1e6), "ok.toml").n_steps == 1_000_000
    assert parse_scenario(_many(1, dt_s=86400.0, duration_s=86400.0 * 3650), "ok.toml").n_steps == 3650
    text = _mutate("n_pred = 10", "n_pred = 200\nt_supply_min_c = -60.0\nt_supply_max_c = 80.0")
    text = text.replace("t_out_c = 5.0", "t_out_c = 70.0").replace("delta_c = -10.0", "delta_c = -130.0")
    scn = parse_scenario(text, "ok.toml")
    assert scn.zones[0].controller.n_pred == 200


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            "comfort_min_c = 24.0\ncomfort_max_c = 20.0\n",
            r"comfort_min_c: inverted comfort range: comfort_min_c exceeds comfort_max_c by 4 K",
        ),
        (  # the top below the bottom only at night (a weekly top, the bottom constant)
            'comfort_min_c = 21.0\ncomfort_max_c = { kind = "weekly", start_h = 8.0, end_h = 18.0, '
            "value_in = 24.0, value_out = 20.5 }\n",
            r"comfort_min_c: inverted comfort range: comfort_min_c exceeds comfort_max_c by 0.5 K at t = 0 s",
        ),
        (
            "comfort_max_c = 20.0\n",
            r"comfort_max_c: inverted comfort range: setpoint_c exceeds comfort_max_c by 1 K",
        ),
    ],
    ids=["constant", "weekly-night", "setpoint-above-top"],
)
def test_an_inverted_comfort_range_is_refused(extra: str, message: str) -> None:
    text = builtin_text("paper-six-offices").replace("setpoint_c = 21.0\n", f"setpoint_c = 21.0\n{extra}", 1)
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(text, "x.toml")
