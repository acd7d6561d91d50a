"""EnergyPlus weather (EPW) files: a small validating reader and the outdoor-temperature profile.

An EPW file is text: 8 header lines (``LOCATION``, ``DESIGN CONDITIONS``, ``TYPICAL/EXTREME PERIODS``,
``GROUND TEMPERATURES``, ``HOLIDAYS/DAYLIGHT SAVINGS``, ``COMMENTS 1``, ``COMMENTS 2``, ``DATA PERIODS``),
then one comma-separated row of (at least) 35 fields per hour. We read the location, and of each row the
date (fields 1-5), the dry-bulb temperature (field 7), the dew point (field 8) and the global horizontal
radiation (field 14); field numbers are 1-based as in the EnergyPlus documentation. Only the fields we
read are checked; the others may hold anything.

Rows must be consecutive hours (``hour`` 1 .. 24 within a day, days in calendar order, Feb 29 allowed),
but need not span a whole year: a file with January and February only (1416 rows) is fine. Sub-hourly
files (``DATA PERIODS`` with more than one record per hour) are rejected.

Time convention
---------------
A row ``(month, day, hour)``, ``hour`` in 1 .. 24, describes the hour *ending* at ``hour:00``. Its dry-bulb
temperature is taken as the value *at* that instant, ``hour_of_year = 24 * (day_of_year - 1) + hour``
hours after Jan 1 00:00 (so hour 24 is the next day's 00:00), and the temperature in between is the
linear interpolation of the two neighbouring rows; EnergyPlus interpolates the same way.

Missing values
--------------
A dry bulb of 99.9 or more is missing (the EPW marker). A gap of up to :data:`MAX_GAP_H` consecutive
missing hours between two valid hours is filled by linear interpolation (their lines are listed in
:attr:`EpwData.filled_lines`); a longer gap, or one at the start or end of the file, is an error. A
missing dew point (99.9) or global horizontal radiation (9999) becomes NaN. Every error is a
:class:`~building.errors.ScenarioError` naming the file, the line and the field.

Shapes: every per-row array is ``(n_rows,)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from building.errors import ScenarioError
from building.scenario.profiles import Profile

__all__ = [
    "MAX_GAP_H",
    "EpwData",
    "builtin_epw_names",
    "dry_bulb_profile",
    "hour_of_year",
    "parse_epw",
    "read_builtin_epw",
    "read_epw",
    "start_problem",
]

MAX_GAP_H = 6  # longest run of missing dry-bulb hours that is interpolated [h]

N_HEADER = 8
N_FIELDS = 35
HEADERS = (
    "LOCATION",
    "DESIGN CONDITIONS",
    "TYPICAL/EXTREME PERIODS",
    "GROUND TEMPERATURES",
    "HOLIDAYS/DAYLIGHT SAVINGS",
    "COMMENTS 1",
    "COMMENTS 2",
    "DATA PERIODS",
)
# 0-based indices of the data-row fields we read, and their names (the EPW field number is index + 1)
_YEAR, _MONTH, _DAY, _HOUR, _MINUTE = 0, 1, 2, 3, 4
_DRY_BULB, _DEW_POINT, _GHI = 6, 7, 13
_NAMES = {
    _YEAR: "year",
    _MONTH: "month",
    _DAY: "day",
    _HOUR: "hour",
    _MINUTE: "minute",
    _DRY_BULB: "dry bulb temperature [°C]",
    _DEW_POINT: "dew point temperature [°C]",
    _GHI: "global horizontal radiation [Wh/m²]",
}
_MISSING_TEMP_C = 99.9  # this or more: missing (dry bulb, dew point)
_MISSING_RAD = 9999.0  # this or more: missing (radiation)
_T_RANGE_C = (-70.0, 70.0)  # EnergyPlus' valid range for dry bulb and dew point

_MONTH_DAYS = (31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31)
_MONTH_ABBR = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


def _month_days(leap: bool) -> tuple[int, ...]:
    return (31, 29 if leap else 28, *_MONTH_DAYS[2:])


def hour_of_year(month: int, day: int, hour: int, *, leap: bool = False) -> int:
    """Hours from Jan 1 00:00 to ``hour:00`` of ``month``/``day`` (no validation; ``hour`` may be 24)."""
    return 24 * (sum(_month_days(leap)[: month - 1]) + day - 1) + hour


def _date_text(hoy: int, leap: bool) -> str:
    """``"Jan 09 00:00"`` for an hour of year (hour 24 shown as the next day's 00:00)."""
    day_index, hour = divmod(hoy, 24)
    for month, n_days in enumerate(_month_days(leap)):
        if day_index < n_days:
            return f"{_MONTH_ABBR[month]} {day_index + 1:02d} {hour:02d}:00"
        day_index -= n_days
    past = 24 * day_index + hour  # at or after the end of the year
    return "Dec 31 24:00" if past == 0 else f"Dec 31 24:00 + {past} h"


@dataclass(frozen=True, slots=True)
class EpwData:
    """The contents of an EPW file that we use. Arrays are read-only, ``(n_rows,)``.

    Attributes
    ----------
    source : str
        the file (path or ``builtin:NAME``), named in every error.
    city, state, country : str
        from the LOCATION line.
    latitude_deg, longitude_deg : float
        north / east positive [°].
    tz_h : float
        time zone, hours from UTC (the file's times are local standard time).
    elevation_m : float
        [m].
    leap : bool
        the calendar has a Feb 29 (a Feb 29 row occurs).
    month, day, hour : (n_rows,) int ndarray
        the date of each row, ``hour`` in 1 .. 24 (the hour ending at ``hour:00``).
    hour_of_year : (n_rows,) int ndarray
        the instant each row's values refer to, hours since Jan 1 00:00 (consecutive integers).
    dry_bulb_c : (n_rows,) float ndarray
        dry-bulb temperature [°C], short gaps interpolated.
    dew_point_c : (n_rows,) float ndarray
        dew-point temperature [°C], NaN where missing.
    ghi_wh_per_m2 : (n_rows,) float ndarray
        global horizontal radiation over the hour [Wh/m²], NaN where missing.
    filled_lines : tuple of int
        1-based line numbers whose missing dry bulb was interpolated.
    """

    source: str
    city: str
    state: str
    country: str
    latitude_deg: float
    longitude_deg: float
    tz_h: float
    elevation_m: float
    leap: bool
    month: np.ndarray
    day: np.ndarray
    hour: np.ndarray
    hour_of_year: np.ndarray
    dry_bulb_c: np.ndarray
    dew_point_c: np.ndarray
    ghi_wh_per_m2: np.ndarray
    filled_lines: tuple[int, ...] = ()

    @property
    def n_rows(self) -> int:
        """Number of hourly rows."""
        return int(self.dry_bulb_c.shape[0])

    def span_text(self) -> str:
        """The instants covered, e.g. ``"Jan 01 01:00 .. Mar 01 00:00"``."""
        first, last = int(self.hour_of_year[0]), int(self.hour_of_year[-1])
        return f"{_date_text(first, self.leap)} .. {_date_text(last, self.leap)}"


# --------------------------------------------------------------------------------------------- reader


class _Lines:
    """Error helper: every message names the file and a 1-based line."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, line_no: int, problem: str, index: int | None = None) -> ScenarioError:
        where = f"line {line_no}"
        if index is not None:
            where += f": field {index + 1} ({_NAMES[index]})"
        return ScenarioError(f"{self.source}: {where}: {problem}")


def _short(text: str, n: int = 40) -> str:
    return repr(text if len(text) <= n else text[:n] + "...")


def _to_float(err: _Lines, line_no: int, fields: list[str], index: int) -> float:
    text = fields[index].strip()
    try:
        x = float(text)
    except ValueError:
        raise err.fail(line_no, f"expected a number, got {_short(text)}", index) from None
    if not math.isfinite(x):
        raise err.fail(line_no, f"must be finite, got {_short(text)}", index)
    return x


def _to_int(err: _Lines, line_no: int, fields: list[str], index: int) -> int:
    x = _to_float(err, line_no, fields, index)
    if not x.is_integer():
        raise err.fail(line_no, f"expected an integer, got {_short(fields[index].strip())}", index)
    return int(x)


def _check_header(err: _Lines, lines: list[str]) -> tuple[str, str, str, float, float, float, float]:
    """Check the 8 header lines; return the LOCATION fields (city, state, country, lat, lon, tz, elev)."""
    if len(lines) < N_HEADER:
        raise ScenarioError(
            f"{err.source}: only {len(lines)} lines; an EPW file starts with {N_HEADER} header lines"
            f" ({', '.join(HEADERS)})"
        )
    for i, keyword in enumerate(HEADERS):
        got = lines[i].split(",", 1)[0].strip()
        if got.upper() != keyword:
            raise err.fail(
                i + 1,
                f"expected header line {i + 1} of {N_HEADER}, {keyword!r}, got {_short(lines[i])}"
                f" (an EPW file starts with {N_HEADER} header lines: {', '.join(HEADERS)})",
            )
    loc = [f.strip() for f in lines[0].split(",")]
    if len(loc) < 10:
        raise err.fail(
            1,
            "LOCATION needs 10 fields (LOCATION, city, state, country, source, WMO, latitude, longitude,"
            f" time zone, elevation), got {len(loc)}",
        )
    numbers = []
    for name, text, lo, hi in (
        ("latitude", loc[6], -90.0, 90.0),
        ("longitude", loc[7], -180.0, 180.0),
        ("time zone", loc[8], -12.0, 14.0),
        ("elevation", loc[9], -1000.0, 9999.9),
    ):
        try:
            x = float(text)
        except ValueError:
            raise err.fail(1, f"LOCATION {name}: expected a number, got {_short(text)}") from None
        if not lo <= x <= hi:
            raise err.fail(1, f"LOCATION {name}: must lie in [{lo}, {hi}], got {text}")
        numbers.append(x)
    periods = [f.strip() for f in lines[7].split(",")]
    if len(periods) > 2 and periods[2] not in ("1", "1.0"):
        raise err.fail(
            8, f"DATA PERIODS: only hourly files are supported (1 record per hour), got {periods[2]!r}"
        )
    return loc[1], loc[2], loc[3], numbers[0], numbers[1], numbers[2], numbers[3]


def _next_dates(month: int, day: int, hour: int) -> tuple[tuple[int, int, int], ...]:
    """The dates that may follow ``(month, day, hour)`` (two after Feb 28 24:00: Feb 29 or Mar 1)."""
    if hour < 24:
        return ((month, day, hour + 1),)
    if month == 2 and day == 28:
        return ((2, 29, 1), (3, 1, 1))
    if day < _month_days(True)[month - 1]:
        return ((month, day + 1, 1),)
    return ((month + 1, 1, 1),) if month < 12 else ()


def _fill_dry_bulb(err: _Lines, dry: np.ndarray, line_nos: list[int]) -> tuple[int, ...]:
    """Interpolate short runs of NaN in ``dry`` in place; return the filled line numbers."""
    missing = np.isnan(dry)
    if not missing.any():
        return ()
    n = dry.shape[0]
    i = 0
    while i < n:
        if not missing[i]:
            i += 1
            continue
        j = i
        while j < n and missing[j]:
            j += 1
        run = j - i
        if i == 0 or j == n or run > MAX_GAP_H:
            where = "at the start of the file" if i == 0 else "at the end of the file" if j == n else ""
            raise err.fail(
                line_nos[i],
                f"missing (>= {_MISSING_TEMP_C}) for {run} consecutive hour(s) {where}".rstrip()
                + f"; only gaps of up to {MAX_GAP_H} h between two valid hours are interpolated",
                _DRY_BULB,
            )
        i = j
    idx = np.arange(n)
    dry[missing] = np.interp(idx[missing], idx[~missing], dry[~missing])
    return tuple(line_nos[k] for k in np.flatnonzero(missing))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def parse_epw(text: str, source: str) -> EpwData:
    """Parse and validate the text of an EPW file (no I/O).

    Parameters
    ----------
    text : str
        the whole file.
    source : str
        where it came from; named in every error.

    Returns
    -------
    EpwData

    Raises
    ------
    ScenarioError
        naming ``source``, the 1-based line and the field of the first problem.
    """
    err = _Lines(source)
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    city, state, country, lat, lon, tz, elev = _check_header(err, lines)
    if len(lines) == N_HEADER:
        raise ScenarioError(f"{source}: no data rows after the {N_HEADER} header lines")

    dates: list[tuple[int, int, int]] = []
    line_nos: list[int] = []
    dry: list[float] = []
    dew: list[float] = []
    ghi: list[float] = []
    for line_no, line in enumerate(lines[N_HEADER:], start=N_HEADER + 1):
        if not line.strip():
            raise err.fail(line_no, "empty line among the data rows")
        fields = line.split(",")
        if len(fields) < N_FIELDS:
            raise err.fail(
                line_no, f"a data row needs at least {N_FIELDS} comma-separated fields, got {len(fields)}"
            )
        _to_int(err, line_no, fields, _YEAR)
        month = _to_int(err, line_no, fields, _MONTH)
        day = _to_int(err, line_no, fields, _DAY)
        hour = _to_int(err, line_no, fields, _HOUR)
        _to_int(err, line_no, fields, _MINUTE)
        if not 1 <= month <= 12:
            raise err.fail(line_no, f"must lie in 1 .. 12, got {month}", _MONTH)
        if not 1 <= day <= _month_days(True)[month - 1]:
            raise err.fail(line_no, f"{_MONTH_ABBR[month - 1]} has no day {day}", _DAY)
        if not 1 <= hour <= 24:
            raise err.fail(line_no, f"must lie in 1 .. 24 (the hour ending at hour:00), got {hour}", _HOUR)
        if dates and (month, day, hour) not in _next_dates(*dates[-1]):
            pm, pd, ph = dates[-1]
            raise err.fail(
                line_no,
                f"rows must be consecutive hours: month/day/hour {month}/{day}/{hour}"
                f" does not follow {pm}/{pd}/{ph} (line {line_no - 1})",
            )

        t = _to_float(err, line_no, fields, _DRY_BULB)
        if t >= _MISSING_TEMP_C:
            t = math.nan
        elif not _T_RANGE_C[0] <= t <= _T_RANGE_C[1]:
            raise err.fail(
                line_no, f"must lie in {list(_T_RANGE_C)} (or be 99.9: missing), got {t}", _DRY_BULB
            )
        td = _to_float(err, line_no, fields, _DEW_POINT)
        if td >= _MISSING_TEMP_C:
            td = math.nan
        elif not _T_RANGE_C[0] <= td <= _T_RANGE_C[1]:
            raise err.fail(
                line_no, f"must lie in {list(_T_RANGE_C)} (or be 99.9: missing), got {td}", _DEW_POINT
            )
        g = _to_float(err, line_no, fields, _GHI)
        if g >= _MISSING_RAD:
            g = math.nan
        elif g < 0:
            raise err.fail(line_no, f"must be >= 0 (or 9999: missing), got {g}", _GHI)

        dates.append((month, day, hour))
        line_nos.append(line_no)
        dry.append(t)
        dew.append(td)
        ghi.append(g)

    dry_c = np.array(dry)
    filled = _fill_dry_bulb(err, dry_c, line_nos)
    leap = any(m == 2 and d == 29 for m, d, _ in dates)
    mdh = np.array(dates, dtype=int).reshape(-1, 3)
    hoy = np.array([hour_of_year(m, d, h, leap=leap) for m, d, h in dates], dtype=int)
    return EpwData(
        source=source,
        city=city,
        state=state,
        country=country,
        latitude_deg=lat,
        longitude_deg=lon,
        tz_h=tz,
        elevation_m=elev,
        leap=leap,
        month=_frozen(mdh[:, 0].copy()),
        day=_frozen(mdh[:, 1].copy()),
        hour=_frozen(mdh[:, 2].copy()),
        hour_of_year=_frozen(hoy),
        dry_bulb_c=_frozen(dry_c),
        dew_point_c=_frozen(np.array(dew)),
        ghi_wh_per_m2=_frozen(np.array(ghi)),
        filled_lines=filled,
    )


def _decode(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")  # older EPW files spell place names in Latin-1


def read_epw(path: str | Path) -> EpwData:
    """Read and validate an EPW file (UTF-8, or Latin-1 as a fallback); see :func:`parse_epw`.

    Raises
    ------
    ScenarioError
        if the file cannot be read, or is invalid.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read weather file: {exc}") from exc
    return parse_epw(_decode(data), str(p))


def builtin_epw_names() -> list[str]:
    """File names of the built-in weather files (``building/scenario/builtin/*.epw``), sorted."""
    root = resources.files("building.scenario.builtin")
    return sorted(p.name for p in root.iterdir() if p.name.endswith(".epw"))


def read_builtin_epw(name: str) -> EpwData:
    """Read built-in weather file ``name`` (e.g. ``"sample-winter.epw"``); source ``builtin:NAME``."""
    names = builtin_epw_names()
    if name not in names:
        raise ScenarioError(f"unknown built-in weather file {name!r} (built-ins: {', '.join(names)})")
    data = resources.files("building.scenario.builtin").joinpath(name).read_bytes()
    return parse_epw(_decode(data), f"builtin:{name}")


# -------------------------------------------------------------------------------------------- profile


def start_problem(
    epw: EpwData, start: tuple[int, int, int], duration_s: float | None = None
) -> tuple[str, str] | None:
    """Check a start date and the coverage of ``[0, duration_s]``; return ``(key, problem)`` or None.

    Parameters
    ----------
    epw : EpwData
    start : (month, day, hour)
        the date and hour of day (0 .. 23) that scenario time ``t_s = 0`` corresponds to.
    duration_s : float, optional
        the file must cover ``[0, duration_s]`` (every instant needs two rows around it).

    Returns
    -------
    ``(key, problem)`` with ``key`` one of ``"start_month"``, ``"start_day"``, ``"start_hour"`` (the
    scenario key at fault; coverage problems name ``"start_day"``), or None.
    """
    month, day, hour = start
    if not 1 <= month <= 12:
        return "start_month", f"must lie in 1 .. 12, got {month}"
    if not 1 <= day <= _month_days(epw.leap)[month - 1]:
        return "start_day", f"{_MONTH_ABBR[month - 1]} has no day {day} in {epw.source}"
    if not 0 <= hour <= 23:
        return "start_hour", f"must lie in 0 .. 23 (hour of day), got {hour}"
    hoy0 = hour_of_year(month, day, hour, leap=epw.leap)
    hoy_end = hoy0 + (duration_s or 0.0) / 3600.0
    first, last = int(epw.hour_of_year[0]), int(epw.hour_of_year[-1])
    if hoy0 < first or hoy_end > last:
        need = f"{_date_text(hoy0, epw.leap)} + {duration_s or 0.0:g} s"
        return (
            "start_day",
            f"{epw.source} covers {epw.span_text()} (each row's value is at the end of its hour),"
            f" but the scenario needs {need}",
        )
    return None


def dry_bulb_profile(
    epw: EpwData, start: tuple[int, int] | tuple[int, int, int] | int, duration_s: float | None = None
) -> Profile:
    """The outdoor temperature of ``epw`` as a profile of scenario time.

    Parameters
    ----------
    epw : EpwData
    start : (month, day), (month, day, hour) or int
        what scenario time ``t_s = 0`` is: a date at ``hour:00`` (``hour`` 0 .. 23, default 0), or an
        hour of year (hours since Jan 1 00:00). The weekday of that date is ignored (``t_s = 0`` is
        always a Monday for the scenario).
    duration_s : float, optional
        if given, the file must cover ``[0, duration_s]``.

    Returns
    -------
    Profile
        kind ``"epw"``: the file's hourly dry bulb, linear in between (see the module's time convention);
        before the first row and after the last one the nearest value is held.

    Raises
    ------
    ScenarioError
        for an impossible date or a file that does not cover the scenario.
    """
    if isinstance(start, int):
        hoy0 = start
        if not 0 <= hoy0 < 24 * sum(_month_days(epw.leap)):
            raise ScenarioError(f"{epw.source}: start hour of year must lie in [0, 8760/8784), got {start}")
        day_index, hour = divmod(hoy0, 24)
        month = 1
        for n_days in _month_days(epw.leap):
            if day_index < n_days:
                break
            day_index -= n_days
            month += 1
        start = (month, day_index + 1, hour)
    elif len(start) == 2:
        start = (start[0], start[1], 0)
    month, day, hour = start
    problem = start_problem(epw, (month, day, hour), duration_s)
    if problem is not None:
        raise ScenarioError(f"{epw.source}: {problem[0]}: {problem[1]}")
    hoy0 = hour_of_year(month, day, hour, leap=epw.leap)
    return Profile(
        "epw",
        hourly=tuple(float(x) for x in epw.dry_bulb_c),
        hourly_t0_s=3600.0 * float(epw.hour_of_year[0] - hoy0),
        file=epw.source,
    )
