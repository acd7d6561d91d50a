"""Profiles sampled against hand-computed values; compile_series applies events and gains on the step
grid; a ZoneSchedule gives a zone's schedules at any time (on the grid: the compiled values)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from building.errors import ScenarioError
from building.scenario import Scenario, load_scenario, parse_scenario
from building.scenario.profiles import Profile
from building.scenario.series import GRID_TOL_S, ZoneSchedule, compile_series

H = 3600.0
DAY = 24 * H


def test_constant() -> None:
    np.testing.assert_array_equal(Profile("constant", value=5.0).sample(np.array([0.0, 1e6])), [5.0, 5.0])


def test_steps_switch_at_and_after_each_time() -> None:
    p = Profile("steps", initial=21.0, times_s=(100.0, 200.0), values=(24.0, 19.0))
    t = np.array([0.0, 99.9, 100.0, 150.0, 199.9, 200.0, 1e9])
    np.testing.assert_array_equal(p.sample(t), [21.0, 21.0, 24.0, 24.0, 24.0, 19.0, 19.0])


def test_steps_without_times_is_initial() -> None:
    np.testing.assert_array_equal(Profile("steps", initial=3.0).sample(np.array([0.0, 5.0])), [3.0, 3.0])


def test_daily_interpolates_and_wraps_midnight() -> None:
    # 0 degC at 06:00, 10 degC at 18:00: the night interpolates back from 10 to 0 over 12 h
    p = Profile("daily", hours=(6.0, 18.0), values=(0.0, 10.0))
    t = np.array([6 * H, 12 * H, 18 * H, 21 * H, 0.0, 3 * H, DAY + 12 * H, 3 * DAY + 0.0])
    np.testing.assert_allclose(p.sample(t), [0.0, 5.0, 10.0, 7.5, 5.0, 2.5, 5.0, 5.0])


def test_daily_with_both_ends_given() -> None:
    p = Profile("daily", hours=(0.0, 12.0, 24.0), values=(0.0, 12.0, 0.0))
    np.testing.assert_allclose(p.sample(np.array([0.0, 6 * H, 18 * H, DAY, DAY + 3 * H])), [0, 6, 6, 0, 3])


def test_weekly_office_hours() -> None:
    p = Profile("weekly", days=(0, 1, 2, 3, 4), start_h=8.0, end_h=18.0, value_in=22.0, value_out=19.0)
    t = np.array(
        [
            0.0,  # Monday 00:00
            8 * H,  # Monday 08:00 -> in (start included)
            18 * H - 1,  # Monday 17:59:59 -> in
            18 * H,  # Monday 18:00 -> out (end excluded)
            4 * DAY + 10 * H,  # Friday 10:00 -> in
            5 * DAY + 10 * H,  # Saturday 10:00 -> out
            6 * DAY + 10 * H,  # Sunday 10:00 -> out
            7 * DAY + 10 * H,  # next Monday 10:00 -> in
        ]
    )
    np.testing.assert_array_equal(p.sample(t), [19.0, 22.0, 22.0, 19.0, 22.0, 19.0, 19.0, 22.0])


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"kind": "steps", "times_s": (2.0, 1.0), "values": (0.0, 1.0)}, r"times_s: .*strictly increasing"),
        ({"kind": "steps", "times_s": (1.0,), "values": ()}, "one value per time"),
        ({"kind": "daily", "hours": (-1.0, 3.0), "values": (0.0, 1.0)}, r"\[0, 24\]"),
        ({"kind": "daily"}, "at least one point"),
        ({"kind": "weekly", "days": (7,)}, "weekdays"),
        ({"kind": "weekly", "start_h": 18.0, "end_h": 8.0}, "start_h < end_h"),
        ({"kind": "hourly"}, "unknown profile kind"),
        ({"kind": "epw"}, "needs the hourly values"),
    ],
)
def test_invalid_profile(kwargs: dict[str, object], pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        Profile(**kwargs)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------------- compile_series

TEXT = """\
[scenario]
name = "series"
dt_s = 600.0
duration_s = 7200.0

[weather]
t_out_c = { kind = "daily", hours = [0.0, 24.0], values = [0.0, 24.0] }

[[zones]]
name = "a"
volume_m3 = 50.0
airflow_m3_per_h = 100.0
gains_w = 100.0
occupant_gain_w = 80.0
occupancy = { kind = "steps", initial = 0.0, times_s = [1800.0, 3600.0], values = [1.0, 0.0] }

[[zones]]
name = "b"
volume_m3 = 50.0
airflow_m3_per_h = 100.0
setpoint_c = { kind = "steps", initial = 21.0, times_s = [1200.0], values = [23.0] }

[[facades]]
zone = "a"
area_m2 = 4.0
u_w_per_m2k = 0.5

[[facades]]
zone = "a"
area_m2 = 2.0
u_w_per_m2k = 1.0

[[facades]]
zone = "b"
area_m2 = 3.0
u_w_per_m2k = 1.0

[[events]]
kind = "outdoor_step"
t_s = 3000.0
delta_c = -10.0

[[events]]
kind = "window"
zone = "b"
start_s = 1200.0
duration_s = 1800.0
ua_w_per_k = 50.0
"""


def test_series_shapes_and_grid() -> None:
    s = compile_series(parse_scenario(TEXT, "series.toml"), n_extra=3)
    n = 12 + 3
    assert s.n == n
    np.testing.assert_array_equal(s.t_s, np.arange(n) * 600.0)
    assert s.t_out_c.shape == (n,)
    for arr in (s.setpoint_c, s.occupancy, s.gains_w, s.facade_ua_w_per_k):
        assert arr.shape == (n, 2)
    assert not s.gains_w.flags.writeable


def test_series_values() -> None:
    s = compile_series(parse_scenario(TEXT, "series.toml"))
    hours = s.t_s / H
    # daily 0 -> 24 over the day = the hour of day, minus 10 K from t = 3000 s (first sample at 3000 s)
    np.testing.assert_allclose(s.t_out_c, hours - np.where(s.t_s >= 3000.0, 10.0, 0.0))
    assert s.t_out_c[4] == pytest.approx(2400 / H)  # t = 2400 s: before the step
    assert s.t_out_c[5] == pytest.approx(3000 / H - 10.0)
    # occupancy of a: [1800, 3600) -> samples k = 3, 4, 5
    occupied = (s.t_s >= 1800.0) & (s.t_s < 3600.0)
    np.testing.assert_array_equal(s.occupancy[:, 0], occupied.astype(float))
    np.testing.assert_array_equal(s.gains_w[:, 0], np.where(occupied, 180.0, 100.0))
    np.testing.assert_array_equal(s.gains_w[:, 1], 0.0)
    # facades of a: 4 * 0.5 + 2 * 1 = 4 W/K always; b: 3 W/K + 50 while the window is open [1200, 3000)
    np.testing.assert_array_equal(s.facade_ua_w_per_k[:, 0], 4.0)
    window = (s.t_s >= 1200.0) & (s.t_s < 3000.0)
    assert window.sum() == 3
    np.testing.assert_array_equal(s.facade_ua_w_per_k[:, 1], np.where(window, 53.0, 3.0))
    np.testing.assert_array_equal(s.setpoint_c[:, 0], 21.0)
    np.testing.assert_array_equal(s.setpoint_c[:, 1], np.where(s.t_s >= 1200.0, 23.0, 21.0))


def test_builtin_occupancy_series() -> None:
    scn = load_scenario("paper-occupancy")
    s = compile_series(scn, n_extra=20)
    west = scn.zone_index("west")
    central = scn.zone_index("central")
    k_10h = round(10 * H / scn.dt_s)
    assert s.occupancy[k_10h, west] == 1.0
    assert s.occupancy[k_10h, central] == 0.0
    assert s.setpoint_c[k_10h, central] == 22.0
    assert s.setpoint_c[0, west] == 19.0


def test_year_compiles_fast() -> None:
    text = TEXT.replace("duration_s = 7200.0", "duration_s = 31536000.0").replace(
        "dt_s = 600.0", "dt_s = 500.0"
    )
    scn = parse_scenario(text, "year.toml")
    assert scn.n_steps == 63_072
    start = time.perf_counter()
    s = compile_series(scn, n_extra=20)
    elapsed = time.perf_counter() - start
    assert s.n == 63_092
    assert elapsed < 5.0  # not per step in Python (0.02 s measured; loaded machines are slow)


def test_negative_extra_rejected() -> None:
    with pytest.raises(ValueError, match="n_extra"):
        compile_series(parse_scenario(TEXT, "series.toml"), n_extra=-1)


# ---- ZoneSchedule: a zone's schedules at any time (the window of each step from its t_s) ----


def _builtin_schedules() -> list[tuple[str, object, ZoneSchedule, int]]:
    out = []
    for name in ("paper-six-offices", "paper-occupancy", "paper-compare", "winter-week"):
        scn = load_scenario(name)
        for i, z in enumerate(scn.zone_names):
            out.append((f"{name}/{z}", scn, ZoneSchedule.of_zone(scn, z, chunk_steps=97), i))
    return out


def test_schedule_window_equals_the_compiled_series_far_beyond_the_span() -> None:
    """On the step grid every window is the compiled series' rows, bit for bit, also where the
    scenario has ended (compiled longer) and across chunk boundaries (chunks of 97 steps)."""
    for label, scn, sched, i in _builtin_schedules():
        assert isinstance(scn, Scenario)
        s = compile_series(scn, n_extra=3 * scn.n_steps)
        for k in (0, 1, 50, 96, 97, scn.n_steps - 1, scn.n_steps + 17, 2 * scn.n_steps, 3 * scn.n_steps):
            sp, occ = sched.window(k * scn.dt_s, 0, 35)
            np.testing.assert_array_equal(sp, s.setpoint_c[k : k + 35, i], err_msg=f"{label} k={k}")
            np.testing.assert_array_equal(occ, s.occupancy[k : k + 35, i], err_msg=f"{label} k={k}")
            assert not sp.flags.writeable


def test_schedule_before_zero_holds_the_value_at_zero_and_far_steps_work() -> None:
    scn = load_scenario("paper-occupancy")  # weekly 8-18 h: Sunday night = Monday 00:00 = unoccupied
    z = scn.zones[scn.zone_index("west")]
    sched = ZoneSchedule.of_zone(scn, "west")
    sp, occ = sched.window(0.0, -5, 3)
    np.testing.assert_array_equal(sp, np.full(8, z.setpoint_c.sample(np.zeros(1))[0]))
    k = 10**6
    t = k * scn.dt_s
    sp, occ = sched.window(t, -2, 30)
    times = t + np.arange(-2, 30) * scn.dt_s
    np.testing.assert_array_equal(sp, z.setpoint_c.sample(times))
    np.testing.assert_array_equal(occ, z.occupancy.sample(times))
    # a week later (any k), the same weekly pattern
    week = 7 * DAY
    np.testing.assert_array_equal(sched.window(10 * H, 0, 50)[1], sched.window(10 * H + 52 * week, 0, 50)[1])


def test_schedule_off_the_grid_is_evaluated_at_t_plus_j_dt() -> None:
    """A gateway's wall time (not a multiple of dt_s): the profiles at t_s + j·dt_s directly."""
    scn = load_scenario("paper-occupancy")
    z = scn.zones[scn.zone_index("west")]
    sched = ZoneSchedule.of_zone(scn, "west")
    for t in (7 * H + 123.4, 3 * 7 * DAY + 17 * H + 0.5, 1e12 + 0.25, 1e300, -1e300):
        assert sched.grid_step(t) is None
        sp, occ = sched.window(t, -3, 20)
        times = np.maximum(t + np.arange(-3, 20) * scn.dt_s, 0.0)
        np.testing.assert_array_equal(sp, z.setpoint_c.sample(times))
        np.testing.assert_array_equal(occ, z.occupancy.sample(times))
    # within GRID_TOL_S of the grid: the grid's values
    k = 1234
    assert sched.grid_step(k * scn.dt_s + 0.5 * GRID_TOL_S) == k
    np.testing.assert_array_equal(
        sched.window(k * scn.dt_s + 0.5 * GRID_TOL_S, 0, 30)[1], sched.window(k * scn.dt_s, 0, 30)[1]
    )
    assert sched.at(9 * H) == (22.0, 1.0)
