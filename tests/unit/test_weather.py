"""EPW weather: the reader on the shipped sample and on broken texts, the epw profile, and winter-week."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from building.errors import ScenarioError
from building.scenario import builtin_names, load_scenario, parse_scenario
from building.scenario.profiles import Profile
from building.scenario.series import compile_series
from building.scenario.weather import (
    MAX_GAP_H,
    builtin_epw_names,
    dry_bulb_profile,
    parse_epw,
    read_builtin_epw,
    read_epw,
)
from orchestrator.cli_scenarios import scenarios_app

H = 3600.0
DAY = 24 * H
SAMPLE = "sample-winter.epw"
SAMPLE_TEXT = resources.files("building.scenario.builtin").joinpath(SAMPLE).read_text(encoding="utf-8")
SAMPLE_LINES = SAMPLE_TEXT.splitlines()
HEADER, ROWS = SAMPLE_LINES[:8], SAMPLE_LINES[8:]


def _dry_bulb_by_date() -> dict[tuple[int, int, int], float]:
    """Field 7 of every data row keyed by (month, day, hour), read with plain str.split."""
    out = {}
    for row in ROWS:
        f = row.split(",")
        out[int(f[1]), int(f[2]), int(f[3])] = float(f[6])
    return out


FILE_T = _dry_bulb_by_date()
JAN9_ROW = 8 * 24 - 1  # the row "Jan 8, hour 24": its value is at Jan 9 00:00


def _file_from_jan9(hours: np.ndarray) -> np.ndarray:
    """Field 7 at Jan 9 00:00 + ``hours`` (whole hours), by line position in the file text."""
    return np.array([float(ROWS[JAN9_ROW + int(j)].split(",")[6]) for j in hours])


def _text(header: list[str], rows: list[str]) -> str:
    return "\n".join(header + rows) + "\n"


def _set_field(row: str, index: int, value: str) -> str:
    f = row.split(",")
    f[index] = value
    return ",".join(f)


# ------------------------------------------------------------------------------------------- reader


def test_sample_is_listed_and_reads() -> None:
    assert SAMPLE in builtin_epw_names()
    epw = read_builtin_epw(SAMPLE)
    assert epw.source == f"builtin:{SAMPLE}"
    assert epw.n_rows == len(ROWS) == (31 + 28) * 24
    assert (epw.city, epw.country) == ("Synthetic Central Europe", "DEU")
    assert (epw.latitude_deg, epw.longitude_deg, epw.tz_h, epw.elevation_m) == (48.14, 11.58, 1.0, 520.0)
    assert not epw.leap
    assert epw.filled_lines == ()
    # rows are the hours ending Jan 1 01:00 .. Feb 28 24:00 (= Mar 1 00:00)
    np.testing.assert_array_equal(epw.hour_of_year, np.arange(1, epw.n_rows + 1))
    assert (epw.month[0], epw.day[0], epw.hour[0]) == (1, 1, 1)
    assert (epw.month[-1], epw.day[-1], epw.hour[-1]) == (2, 28, 24)
    assert epw.span_text() == "Jan 01 01:00 .. Mar 01 00:00"
    # every dry bulb equals field 7 of its line, read independently
    np.testing.assert_array_equal(epw.dry_bulb_c, [float(r.split(",")[6]) for r in ROWS])
    np.testing.assert_array_equal(epw.ghi_wh_per_m2, [float(r.split(",")[13]) for r in ROWS])
    assert epw.dry_bulb_c[7 * 24 + 11] == FILE_T[1, 8, 12]  # Jan 8, hour ending 12:00
    assert not epw.dry_bulb_c.flags.writeable


def test_sample_is_a_plausible_winter() -> None:
    """Daily cycle with a minimum near 05:00 and a maximum near 15:00, a cold spell, milder days."""
    t = read_builtin_epw(SAMPLE).dry_bulb_c.reshape(-1, 24)  # rows = days, column h = hour ending h+1
    hour_of_min = np.bincount(t.argmin(axis=1) + 1, minlength=25).argmax()
    hour_of_max = np.bincount(t.argmax(axis=1) + 1, minlength=25).argmax()
    assert (hour_of_min, hour_of_max) == (5, 15)
    cold_week = t[9:16]  # Jan 10 .. 16
    assert cold_week.min() < -10.0
    assert t.max() > 8.0
    assert -2.0 < t.mean() < 3.0


def test_read_epw_from_a_file(tmp_path: Path) -> None:
    p = tmp_path / "w.epw"
    p.write_text(SAMPLE_TEXT.replace("Synthetic Central Europe", "München"), encoding="latin-1")
    epw = read_epw(p)
    assert epw.city == "München"  # Latin-1 fallback
    assert epw.source == str(p)
    with pytest.raises(ScenarioError, match=r"nope\.epw: cannot read weather file"):
        read_epw(tmp_path / "nope.epw")


def test_leap_day_is_accepted() -> None:
    rows = [
        f"2016,2,{d},{h},0,x,{h}.0,0.0,80,95800,0,0,0,0,0,0" + ",0" * 19
        for d in (28, 29)
        for h in range(1, 25)
    ]
    rows.append("2016,3,1,1,0,x,1.0,0.0,80,95800,0,0,0,0,0,0" + ",0" * 19)
    epw = parse_epw(_text(HEADER, rows), "leap.epw")
    assert epw.leap
    assert epw.hour_of_year[-1] == 24 * (31 + 29) + 1


def test_short_missing_gap_is_interpolated() -> None:
    rows = list(ROWS[:48])
    for i in (10, 11, 12):
        rows[i] = _set_field(rows[i], 6, "99.9")
    rows[20] = _set_field(rows[20], 7, "99.9")  # missing dew point -> NaN
    rows[21] = _set_field(rows[21], 13, "9999")  # missing radiation -> NaN
    epw = parse_epw(_text(HEADER, rows), "gap.epw")
    assert epw.filled_lines == (19, 20, 21)
    a, b = float(ROWS[9].split(",")[6]), float(ROWS[13].split(",")[6])
    np.testing.assert_allclose(epw.dry_bulb_c[9:14], np.linspace(a, b, 5))
    assert np.isnan(epw.dew_point_c[20])
    assert np.isnan(epw.ghi_wh_per_m2[21])


def _broken(header: list[str] = HEADER, rows: list[str] = ROWS[:48]) -> str:
    return _text(header, rows)


def _with_row(i: int, row: str) -> str:
    rows = list(ROWS[:48])
    rows[i] = row
    return _broken(rows=rows)


def _with_gap(start: int, n: int) -> str:
    rows = list(ROWS[:48])
    for i in range(start, start + n):
        rows[i] = _set_field(rows[i], 6, "99.9")
    return _broken(rows=rows)


BROKEN_EPW = [
    pytest.param(
        "\n".join(HEADER[:5]), r"bad\.epw: only 5 lines; an EPW file starts with 8 header", id="5-lines"
    ),
    pytest.param(
        _broken(header=HEADER[:2] + HEADER[3:]),
        r"bad\.epw: line 3: expected header line 3 of 8, 'TYPICAL/EXTREME PERIODS', got 'GROUND",
        id="header-missing",
    ),
    pytest.param(
        _broken(header=HEADER[:6] + HEADER[7:], rows=ROWS[:48]),
        r"bad\.epw: line 7: expected header line 7 of 8, 'COMMENTS 2', got 'DATA PERIODS",
        id="7-header-lines",
    ),
    pytest.param(_broken(rows=[]), r"bad\.epw: no data rows", id="no-rows"),
    pytest.param(
        _with_row(5, _set_field(ROWS[5], 6, "-3.x")),
        r"bad\.epw: line 14: field 7 \(dry bulb temperature \[°C\]\): expected a number, got '-3\.x'",
        id="dry-bulb-text",
    ),
    pytest.param(
        _with_row(30, _set_field(ROWS[30], 6, "")),
        r"bad\.epw: line 39: field 7 \(dry bulb .*expected a number, got ''",
        id="dry-bulb-empty",
    ),
    pytest.param(
        _with_row(3, ",".join(ROWS[3].split(",")[:20])),
        r"bad\.epw: line 12: a data row needs at least 35 comma-separated fields, got 20",
        id="short-row",
    ),
    pytest.param(
        _with_row(6, _set_field(ROWS[6], 3, "9")),
        r"bad\.epw: line 15: rows must be consecutive hours: month/day/hour 1/1/9 does not follow 1/1/6",
        id="not-contiguous",
    ),
    pytest.param(
        _with_row(0, _set_field(ROWS[0], 3, "0")),
        r"bad\.epw: line 9: field 4 \(hour\): must lie in 1 \.\. 24",
        id="hour-0",
    ),
    pytest.param(
        _with_row(0, _set_field(ROWS[0], 2, "32")), r"line 9: field 3 \(day\): Jan has no day 32", id="day-32"
    ),
    pytest.param(
        _with_row(2, _set_field(ROWS[2], 1, "1.5")),
        r"line 11: field 2 \(month\): expected an integer, got '1\.5'",
        id="month-float",
    ),
    pytest.param(
        _with_row(4, _set_field(ROWS[4], 6, "85.0")),
        r"line 13: field 7 .*must lie in \[-70\.0, 70\.0\]",
        id="hot",
    ),
    pytest.param(
        _with_row(4, _set_field(ROWS[4], 13, "-5")), r"line 13: field 14 \(global horizontal", id="neg-ghi"
    ),
    pytest.param(
        _with_gap(10, MAX_GAP_H + 1),
        rf"line 19: field 7 .*missing \(>= 99\.9\) for {MAX_GAP_H + 1} consecutive hour\(s\); only gaps",
        id="long-gap",
    ),
    pytest.param(_with_gap(0, 1), r"line 9: field 7 .*at the start of the file", id="gap-at-start"),
    pytest.param(_with_gap(47, 1), r"line 56: field 7 .*at the end of the file", id="gap-at-end"),
    pytest.param(
        _text([*HEADER[:-1], "DATA PERIODS,1,4,Data,Sunday, 1/ 1,12/31"], ROWS[:48]),
        r"line 8: DATA PERIODS: only hourly files are supported",
        id="sub-hourly",
    ),
    pytest.param(
        _text([HEADER[0].replace("48.14", "north"), *HEADER[1:]], ROWS[:48]),
        r"line 1: LOCATION latitude: expected a number, got 'north'",
        id="latitude",
    ),
    pytest.param(
        _text(HEADER, [*ROWS[:10], "", *ROWS[10:20]]), r"line 19: empty line among the data rows", id="blank"
    ),
]


@pytest.mark.parametrize(("text", "pattern"), BROKEN_EPW)
def test_broken_epw_names_file_line_and_field(text: str, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        parse_epw(text, "bad.epw")


def test_trailing_blank_lines_and_crlf_are_fine() -> None:
    epw = parse_epw(_text(HEADER, ROWS[:48]).replace("\n", "\r\n") + "\r\n\r\n", "crlf.epw")
    assert epw.n_rows == 48


# ------------------------------------------------------------------------------------------ profile


def test_profile_values_at_hour_marks_and_half_hours() -> None:
    epw = read_builtin_epw(SAMPLE)
    p = dry_bulb_profile(epw, (1, 9))
    # t = 0 is Jan 9 00:00 = the end of the row "Jan 8, hour 24"; t = j h is Jan 9, hour j
    hours = [FILE_T[1, 8, 24], *(FILE_T[1, 9, h] for h in range(1, 25)), FILE_T[1, 10, 1]]
    t_marks = H * np.arange(len(hours))
    np.testing.assert_array_equal(p.sample(t_marks), hours)
    halves = p.sample(t_marks[:-1] + 0.5 * H)
    np.testing.assert_allclose(halves, 0.5 * (np.array(hours[:-1]) + np.array(hours[1:])), atol=1e-12)
    quarter = p.sample(np.array([0.25 * H]))
    np.testing.assert_allclose(quarter, [0.75 * hours[0] + 0.25 * hours[1]])


def test_profile_start_forms_agree_and_stay_hashable() -> None:
    epw = read_builtin_epw(SAMPLE)
    p = dry_bulb_profile(epw, (1, 9, 6))
    assert p == dry_bulb_profile(epw, 24 * 8 + 6)
    assert p.hourly_t0_s == -(24 * 8 + 6 - 1) * H
    assert hash(p) == hash(dry_bulb_profile(epw, (1, 9, 6)))
    assert "hourly=" not in repr(p)
    assert p.value_range() == (float(epw.dry_bulb_c.min()), float(epw.dry_bulb_c.max()))
    assert dry_bulb_profile(epw, (2, 1)).sample(np.array([0.0]))[0] == FILE_T[1, 31, 24]
    # before the first row / after the last one the nearest value is held
    end = dry_bulb_profile(epw, (2, 28, 12))
    np.testing.assert_array_equal(end.sample(np.array([12 * H, 100 * H])), [FILE_T[2, 28, 24]] * 2)


@pytest.mark.parametrize(
    ("start", "duration_s", "pattern"),
    [
        ((13, 1, 0), None, r"start_month: must lie in 1 \.\. 12"),
        ((2, 29, 0), None, r"start_day: Feb has no day 29"),
        ((1, 9, 24), None, r"start_hour: must lie in 0 \.\. 23"),
        ((1, 1, 0), None, r"start_day: .*covers Jan 01 01:00 \.\. Mar 01 00:00"),
        ((2, 25, 0), 7 * DAY, r"start_day: .*but the scenario needs Feb 25 00:00 \+ 604800 s"),
    ],
)
def test_profile_start_problems(start: tuple[int, int, int], duration_s: float | None, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        dry_bulb_profile(read_builtin_epw(SAMPLE), start, duration_s)


def test_epw_profile_needs_hourly_values() -> None:
    with pytest.raises(ScenarioError, match=r"profile\.hourly: profile kind 'epw' needs the hourly values"):
        Profile("epw")
    with pytest.raises(ScenarioError, match=r"profile\.hourly: all entries must be finite"):
        Profile("epw", hourly=(1.0, float("nan")))


# ------------------------------------------------------------------------------------------ scenario

SCN = """\
[scenario]
name = "epw-test"
dt_s = 900.0
duration_s = 172800.0

[weather]
t_out_c = {weather}

[[zones]]
name = "a"
volume_m3 = 50.0
airflow_m3_per_h = 100.0
{zone_extra}
[[facades]]
zone = "a"
area_m2 = 4.0
u_w_per_m2k = 0.5
"""
BUILTIN_WEATHER = '{ kind = "epw", file = "sample-winter.epw", start_month = 1, start_day = 9 }'


def _scn(weather: str = BUILTIN_WEATHER, zone_extra: str = "") -> str:
    return SCN.format(weather=weather, zone_extra=zone_extra)


def test_epw_profile_in_a_scenario_matches_the_file() -> None:
    s = parse_scenario(_scn(), "epw-test.toml")
    assert s.t_out_c.kind == "epw"
    assert s.t_out_c.file == f"builtin:{SAMPLE}"
    series = compile_series(s, n_extra=8)
    assert series.n == 192 + 8
    per_hour = round(H / s.dt_s)
    marks = series.t_out_c[::per_hour]  # t = 0, 1 h, 2 h, ... = Jan 9 00:00, 01:00, ...
    np.testing.assert_array_equal(marks, _file_from_jan9(np.arange(len(marks))))
    assert (marks[0], marks[1], marks[24 + 13]) == (FILE_T[1, 8, 24], FILE_T[1, 9, 1], FILE_T[1, 10, 13])


def test_epw_file_relative_to_the_scenario_file(tmp_path: Path) -> None:
    (tmp_path / "weather").mkdir()
    local = SAMPLE_TEXT.replace(ROWS[191], _set_field(ROWS[191], 6, "-33.3"))  # Jan 8, hour 24
    (tmp_path / "weather" / "mine.epw").write_text(local)
    weather = '{ kind = "epw", file = "weather/mine.epw", start_month = 1, start_day = 9 }'
    (tmp_path / "s.toml").write_text(_scn(weather))
    s = load_scenario(tmp_path / "s.toml")
    assert s.t_out_c.file == str(tmp_path / "weather" / "mine.epw")
    assert s.t_out_c.sample(np.array([0.0]))[0] == -33.3
    # a local file of the built-in's name shadows the built-in
    (tmp_path / SAMPLE).write_text(local)
    (tmp_path / "b.toml").write_text(_scn())
    assert load_scenario(tmp_path / "b.toml").t_out_c.sample(np.array([0.0]))[0] == -33.3
    # not there: neither next to the scenario nor built in
    with pytest.raises(
        ScenarioError, match=r"x\.toml: weather\.t_out_c\.file: no such weather file 'weather/mine\.epw'"
    ):
        parse_scenario(_scn(weather), str(tmp_path / "elsewhere" / "x.toml"))
    # a broken local file: the scenario path, then the file, line and field
    (tmp_path / "weather" / "mine.epw").write_text(local.replace(ROWS[0], _set_field(ROWS[0], 6, "cold")))
    with pytest.raises(ScenarioError, match=r"s\.toml: weather\.t_out_c\.file: .*mine\.epw: line 9: field 7"):
        load_scenario(tmp_path / "s.toml")


@pytest.mark.parametrize(
    ("weather", "zone_extra", "pattern"),
    [
        (
            '{ kind = "epw", file = "x.epw", start_month = 1, start_day = 9 }',
            "",
            r"t\.toml: weather\.t_out_c\.file: no such weather file 'x\.epw' \(looked for .*x\.epw and the",
        ),
        (
            '{ kind = "epw", file = "sample-winter.epw", start_day = 9 }',
            "",
            r"weather\.t_out_c: missing required key 'start_month'",
        ),
        (
            '{ kind = "epw", file = "sample-winter.epw", start_month = 1, start_day = 9, start_hour = 1.5 }',
            "",
            r"weather\.t_out_c\.start_hour: expected an integer",
        ),
        (
            '{ kind = "epw", file = "sample-winter.epw", start_month = 2, start_day = 28 }',
            "",
            r"weather\.t_out_c\.start_day: builtin:sample-winter\.epw covers Jan 01 01:00 \.\. Mar 01 00:00",
        ),
        (
            '{ kind = "epw", file = "sample-winter.epw", start_month = 1, start_day = 9, year = 2017 }',
            "",
            r"weather\.t_out_c\.year: unknown key 'year'",
        ),
        (
            "5.0",
            'setpoint_c = { kind = "epw", file = "sample-winter.epw", start_month = 1, start_day = 9 }\n',
            r"zones\[0\]\.setpoint_c\.kind: profile kind 'epw' \(a weather file\) is only allowed for",
        ),
    ],
)
def test_broken_epw_profile_in_a_scenario(weather: str, zone_extra: str, pattern: str) -> None:
    with pytest.raises(ScenarioError, match=pattern):
        parse_scenario(_scn(weather, zone_extra), "t.toml")


# --------------------------------------------------------------------------------------- winter-week


def test_winter_week_covers_the_week() -> None:
    s = load_scenario("winter-week")
    assert s.source == "builtin:winter-week"
    assert s.duration_s % s.dt_s == 0
    assert s.n_steps * s.dt_s >= 7 * DAY
    series = compile_series(s)
    t = series.t_s
    assert series.n == s.n_steps
    # weather: the file from Jan 9 00:00 (Monday), through the cold spell; hour marks every 5 h (dt 500 s)
    marks = t % H == 0
    # the EPW values, plus the cold-front outdoor step(s) of the scenario's events
    front = sum((t[marks] >= e.t_s) * e.delta_c for e in s.outdoor_steps)
    assert len(s.outdoor_steps) == 1
    np.testing.assert_allclose(series.t_out_c[marks], _file_from_jan9(t[marks] / H) + front, atol=1e-12)
    assert series.t_out_c.min() < -10.0
    # weekly schedules in all six offices: occupied 8-18 h Mon-Fri, setpoint 21.5 / 17
    day, hour = t // DAY, (t % DAY) / H
    office = (day < 5) & (hour >= 8) & (hour < 18)
    for i, z in enumerate(s.zones):
        np.testing.assert_array_equal(series.occupancy[:, i], office.astype(float))
        np.testing.assert_array_equal(series.setpoint_c[:, i], np.where(office, 21.5, 17.0))
        np.testing.assert_array_equal(series.gains_w[:, i], np.where(office, 240.0, 0.0))
        assert z.controller.shift
        assert (z.controller.t_supply_min_c, z.controller.t_supply_max_c) == (15.0, 35.0)


def test_winter_week_window_opens_wednesday_10h_in_west_only() -> None:
    s = load_scenario("winter-week")
    series = compile_series(s)
    ua = series.facade_ua_w_per_k
    base = ua[0]
    raised = ua - base
    wed_10 = 2 * DAY + 10 * H
    is_open = (series.t_s >= wed_10) & (series.t_s < wed_10 + H)
    assert is_open.sum() == 7  # step starts 10:03:20 .. 10:53:20 (dt_s = 500)
    west = s.zone_index("west")
    np.testing.assert_array_equal(raised[:, west], np.where(is_open, 30.0, 0.0))
    np.testing.assert_array_equal(np.delete(raised, west, axis=1), 0.0)


def test_cli_lists_winter_week() -> None:
    assert "winter-week" in builtin_names()
    app = typer.Typer()
    app.add_typer(scenarios_app, name="scenarios")
    result = CliRunner().invoke(app, ["scenarios"])
    assert result.exit_code == 0, result.output
    (line,) = [ln for ln in result.output.splitlines() if ln.split()[0] == "winter-week"]
    assert "EPW cold spell" in line
