"""Holiday calendars: the dates of t_s, checked against Python's datetime day by day; weekly profiles
(occupancy, setpoints, gains) take their out-of-hours value on holidays, in the plant's compiled series
and in a zone's schedule at any time; broken calendars fail with one line naming the field."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest

from building.errors import ScenarioError
from building.scenario import parse_scenario
from building.scenario.profiles import Calendar, Profile
from building.scenario.series import ZoneSchedule, compile_series

DAY = 86_400.0

TEXT = """\
[scenario]
name = "holidays"
dt_s = 600.0
duration_s = 1209600.0

[calendar]
start_date = {start}
holidays = {holidays}

[weather]
t_out_c = 5.0

[[zones]]
name = "office"
volume_m3 = 50.0
airflow_m3_per_h = 100.0
occupancy = {{ kind = "weekly", start_h = 8.0, end_h = 18.0 }}
setpoint_c = {{ kind = "weekly", start_h = 7.0, end_h = 18.0, value_in = 22.0, value_out = 17.0 }}
gains_w = {{ kind = "daily", hours = [0.0, 12.0], values = [0.0, 100.0] }}
"""


def _text(start: str = '"2024-12-23"', holidays: str = '["12-25", "2024-12-26", "01-01"]') -> str:
    return TEXT.format(start=start, holidays=holidays)


def test_holidays_match_python_dates_over_years() -> None:
    cal = Calendar("2024-01-01", ("12-25", "02-29", "2025-04-18", "01-01"))
    days = np.arange(0, 4 * 366)  # 2024-01-01 .. 2028-01-04, one leap day
    t_s = days * DAY + 13 * 3600.0
    got = cal.is_holiday(t_s)
    start = dt.date(2024, 1, 1)
    want = []
    for d in days:
        date = start + dt.timedelta(days=int(d))
        want.append((date.month, date.day) in {(12, 25), (2, 29), (1, 1)} or date == dt.date(2025, 4, 18))
    assert got.tolist() == want
    assert int(got.sum()) == 4 + 5 + 1 + 1  # Christmas 2024-27, New Year 2024-28, 2024-02-29, Good Friday


def test_weekly_profile_is_out_all_day_on_a_holiday_only() -> None:
    cal = Calendar("2024-12-23", ("12-25",))  # a Monday; the 25th is its Wednesday
    plain = Profile("weekly", start_h=8.0, end_h=18.0, value_in=22.0, value_out=17.0)
    held = Profile("weekly", start_h=8.0, end_h=18.0, value_in=22.0, value_out=17.0, calendar=cal)
    t_s = np.arange(0, 14 * DAY, 900.0)
    a, b = plain.sample(t_s), held.sample(t_s)
    on_holiday = (t_s // DAY) % 365 == 2  # 2024-12-25 (and no other day in two weeks)
    assert np.all(b[on_holiday] == 17.0)
    assert np.any(a[on_holiday] == 22.0)  # it would have been a working day
    np.testing.assert_array_equal(a[~on_holiday], b[~on_holiday])


def test_scenario_calendar_reaches_plant_series_and_zone_schedule() -> None:
    scn = parse_scenario(_text(), "holidays.toml")
    assert scn.calendar == Calendar("2024-12-23", ("12-25", "2024-12-26", "01-01"))
    series = compile_series(scn)
    t = series.t_s
    noon = (t % DAY) == 12 * 3600.0
    day = (t // DAY).astype(int)
    # weekdays at noon: occupied except on 25th, 26th (days 2, 3) and New Year (day 9)
    for d in range(14):
        row = np.flatnonzero(noon & (day == d))[0]
        working = d % 7 < 5 and d not in (2, 3, 9)
        assert series.occupancy[row, 0] == (1.0 if working else 0.0), d
        assert series.setpoint_c[row, 0] == (22.0 if working else 17.0), d
    # daily profiles do not read the calendar: the gains at noon are the same every day
    assert np.all(series.gains_w[noon, 0] == 100.0)
    # a zone's schedule, on the grid and off it, long after the scenario's two weeks: Christmas 2025
    sched = ZoneSchedule.of_zone(scn, "office")
    xmas_2025 = (dt.date(2025, 12, 25) - dt.date(2024, 12, 23)).days * DAY  # a Thursday
    for t_noon in (xmas_2025 + 12 * 3600.0, xmas_2025 + 12 * 3600.0 + 123.4):
        assert sched.at(t_noon) == (17.0, 0.0)
        assert sched.at(t_noon + DAY) == (22.0, 1.0)  # Friday the 26th 2025 is a working day
    # the same schedule values as the compiled series, step by step over the span
    sp, occ = sched.window(0.0, 0, scn.n_steps)
    np.testing.assert_array_equal(sp, series.setpoint_c[: scn.n_steps, 0])
    np.testing.assert_array_equal(occ, series.occupancy[: scn.n_steps, 0])


def test_toml_date_literals_are_accepted() -> None:
    scn = parse_scenario(_text(start="2024-12-23", holidays="[2024-12-25]"), "holidays.toml")
    assert scn.calendar == Calendar("2024-12-23", ("2024-12-25",))


def test_no_calendar_means_no_holidays() -> None:
    text = _text().replace('[calendar]\nstart_date = "2024-12-23"\n', "")
    text = text.replace('holidays = ["12-25", "2024-12-26", "01-01"]\n', "")
    scn = parse_scenario(text, "plain.toml")
    assert scn.calendar is None
    assert scn.zones[0].occupancy.calendar is None


@pytest.mark.parametrize(
    ("start", "holidays", "pattern"),
    [
        ('"2024-12-24"', "[]", r"calendar\.start_date: t_s = 0 is a Monday 00:00: 2024-12-24 is a Tuesday"),
        ('"2024-13-02"', "[]", r"calendar\.start_date: not a date: '2024-13-02'"),
        ('"24-12-23"', "[]", r'calendar\.start_date: expected a date "YYYY-MM-DD"'),
        ("5", "[]", r"calendar\.start_date: expected a date string, got int"),
        ('"2024-12-23"', '["12-32"]', r"calendar\.holidays\[0\]: not a date: '12-32'"),
        ('"2024-12-23"', '["12-25", "Christmas"]', r"calendar\.holidays\[1\]: expected a date"),
        ('"2024-12-23"', '["12-25", "12-25"]', r"calendar\.holidays: '12-25' is listed twice"),
        ('"2024-12-23"', '"12-25"', r"calendar\.holidays: expected an array of dates, got string"),
    ],
)
def test_broken_calendar_fails_with_the_field(start: str, holidays: str, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=r"^holidays\.toml: " + pattern):
        parse_scenario(_text(start=start, holidays=holidays), "holidays.toml")


def test_calendar_needs_a_start_date_and_knows_its_keys() -> None:
    with pytest.raises(ScenarioError, match=r"^h\.toml: calendar: missing required key 'start_date'"):
        parse_scenario(_text().replace('start_date = "2024-12-23"\n', ""), "h.toml")
    unknown = r"^h\.toml: calendar\.holiday: unknown key 'holiday' \(did you mean"
    with pytest.raises(ScenarioError, match=unknown):
        parse_scenario(_text().replace("holidays =", "holiday ="), "h.toml")


def test_weather_file_must_start_on_the_calendar_date() -> None:
    text = _text().replace(
        "t_out_c = 5.0",
        't_out_c = { kind = "epw", file = "sample-winter.epw", start_month = 1, start_day = 9 }',
    )
    wrong = r"^h\.toml: weather\.t_out_c\.start_month: the weather starts on"
    with pytest.raises(ScenarioError, match=wrong):
        parse_scenario(text, "h.toml")
    ok = text.replace('"2024-12-23"', '"2023-01-09"')
    ok = ok.replace("duration_s = 1209600.0", "duration_s = 86400.0")
    scn = parse_scenario(ok, "h.toml")  # 2023-01-09 is a Monday, as the file's 9 January
    assert scn.calendar is not None
    assert scn.t_out_c.kind == "epw"


def test_a_zone_parses_a_scenario_without_its_weather_file() -> None:
    text = _text().replace(
        "t_out_c = 5.0",
        't_out_c = { kind = "epw", file = "only-on-the-plant.epw", start_month = 12, start_day = 23 }',
    )
    with pytest.raises(ScenarioError, match=r"no such weather file 'only-on-the-plant.epw'"):
        parse_scenario(text, "zenoh:x")
    scn = parse_scenario(text, "zenoh:x", weather=False)
    assert scn.t_out_c == Profile("unread", file="only-on-the-plant.epw")
    assert scn.calendar is not None  # everything else is read and checked as usual
    with pytest.raises(ScenarioError, match=r"weather file 'only-on-the-plant.epw' was not read"):
        scn.t_out_c.sample(np.zeros(1))
    sched = ZoneSchedule.of_zone(scn, "office")  # what a zone needs
    assert sched.at(12 * 3600.0) == (22.0, 1.0)
    with pytest.raises(ScenarioError, match=r"calendar\.holidays\[0\]"):  # still validated
        parse_scenario(text.replace('"12-25"', '"12-99"'), "zenoh:x", weather=False)


def _weather_file(tmp_path: Path, year: int) -> Path:
    """An EPW of Jan 1 .. Mar 31 of ``year`` (a Feb 29 row if it is a leap year) whose dry bulb is the
    day of the month: a date marker."""
    src = (Path(__file__).parents[2] / "building/scenario/builtin/sample-winter.epw").read_text().splitlines()
    head, row = src[:8], src[8].split(",")
    lines = list(head)
    d = dt.date(year, 1, 1)
    while d.month <= 3:
        for h in range(1, 25):
            r = list(row)
            r[:4] = [str(year), str(d.month), str(d.day), str(h)]
            r[6] = f"{d.day:.1f}"
            lines.append(",".join(r))
        d += dt.timedelta(days=1)
    lines[7] = "DATA PERIODS,1,1,Data,Sunday, 1/ 1, 3/31"
    out = tmp_path / f"marker-{year}.epw"
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.parametrize(
    ("file_year", "start", "ok"),
    [
        (2017, "2024-02-26", False),
        (2016, "2024-02-26", True),
        (2016, "2023-02-27", False),
        (2017, "2023-02-27", True),
    ],
)
def test_weather_and_calendar_agree_on_february(tmp_path: Path, file_year: int, start: str, ok: bool) -> None:
    """A week over the end of February: the file's and the calendar's Feb 29 must agree, or the
    weather would be a day off the calendar's dates after it."""
    epw = _weather_file(tmp_path, file_year)
    date = dt.date.fromisoformat(start)
    text = _text(start=f'"{start}"', holidays="[]").replace(
        "t_out_c = 5.0",
        f't_out_c = {{ kind = "epw", file = "{epw}", start_month = {date.month}, start_day = {date.day} }}',
    )
    text = text.replace("duration_s = 1209600.0", "duration_s = 604800.0")
    if not ok:
        with pytest.raises(
            ScenarioError, match=r"weather\.t_out_c\.file: the weather file has (no )?a? ?Feb 29"
        ):
            parse_scenario(text, "w.toml")
        return
    scn = parse_scenario(text, "w.toml")
    for d in range(7):  # the marker is the calendar's day of the month, every day of the week
        t_noon = d * DAY + 12 * 3600.0
        assert float(scn.t_out_c.sample(np.array([t_noon]))[0]) == (date + dt.timedelta(days=d)).day


def test_weather_must_start_at_midnight_with_a_calendar() -> None:
    text = _text(start='"2023-01-09"').replace(
        "t_out_c = 5.0",
        't_out_c = { kind = "epw", file = "sample-winter.epw", start_month = 1, start_day = 9,'
        " start_hour = 6 }",
    )
    late = r"weather\.t_out_c\.start_hour: with a \[calendar\], t_s = 0 is"
    with pytest.raises(ScenarioError, match=late):
        parse_scenario(text.replace("duration_s = 1209600.0", "duration_s = 86400.0"), "h.toml")


def test_short_and_long_lookups_agree() -> None:
    """A zone's window (a few times: looked up day by day) and a compiled series (vectorised) give the
    same answer at the same times, before t = 0 and decades on included."""
    cal = Calendar("2024-01-01", ("12-25", "02-29", "2025-04-18", "01-01"))
    rng = np.random.default_rng(3)
    t_s = np.concatenate([rng.uniform(-400 * DAY, 60 * 365 * DAY, 5000), np.arange(-3, 3) * DAY])
    whole = cal.is_holiday(t_s)
    parts = np.concatenate([cal.is_holiday(t_s[i : i + 40]) for i in range(0, t_s.size, 40)])
    np.testing.assert_array_equal(whole, parts)
    assert whole.any()
