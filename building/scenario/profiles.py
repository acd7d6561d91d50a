"""Time profiles: setpoints, occupancy, gains and weather as scalar functions of time.

Time convention: ``t_s`` is seconds since the scenario start, and ``t_s = 0`` is Monday 00:00, in the
building's local time (docs/protocol.md, "Time": what a State's ``t_s`` is). Profiles are defined for
every ``t_s``: zones read them at the time of each step, however long a run goes on
(:class:`building.scenario.series.ZoneSchedule`).
Weather files (kind ``"epw"``) are read by :mod:`building.scenario.weather`; the profile holds their
hourly values.
Shapes: a profile maps ``(n,)`` times to ``(n,)`` values. A scenario's profiles sampled on its step
grid are a :class:`building.scenario.series.Series`.
"""

from __future__ import annotations

import datetime as _dt
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from building.errors import ScenarioError

__all__ = ["PROFILE_KINDS", "Calendar", "Profile", "calendar_problem", "profile_problem"]

PROFILE_KINDS: tuple[str, ...] = ("constant", "steps", "daily", "weekly", "epw", "unread")
"""Profile kinds; ``"unread"`` (code only, not in a scenario file) is a weather file left unread."""

_DAY_S = 86_400.0
_HOUR_S = 3_600.0
_EPOCH = _dt.date(1970, 1, 1)


@dataclass(frozen=True, slots=True)
class Calendar:
    """The dates of a scenario's days: which date ``t_s = 0`` is, and which dates are holidays.

    A holiday is a day outside every ``weekly`` window (the building runs its weekend schedule:
    occupancy and setpoints take ``value_out`` all day); ``daily``, ``steps`` and weather profiles do
    not look at the calendar.

    Parameters
    ----------
    start_date : str
        ISO date ``"YYYY-MM-DD"`` of ``t_s = 0``; a Monday (``t_s = 0`` is Monday 00:00).
    holidays : tuple of str
        ``"MM-DD"``: that day every year; ``"YYYY-MM-DD"``: that date once.

    Raises
    ------
    ScenarioError
        if a date is malformed, ``start_date`` is not a Monday, or a holiday is listed twice
        (see :func:`calendar_problem`).
    """

    start_date: str
    holidays: tuple[str, ...] = ()
    _start_day: int = field(init=False, repr=False, compare=False)  # days since 1970-01-01
    _yearly: np.ndarray = field(init=False, repr=False, compare=False)  # (m,) month*32 + day
    _once: np.ndarray = field(init=False, repr=False, compare=False)  # (o,) days since 1970-01-01
    _yearly_set: frozenset[int] = field(init=False, repr=False, compare=False)
    _once_set: frozenset[int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        problem = calendar_problem(self.start_date, self.holidays)
        if problem is not None:
            raise ScenarioError(f"calendar.{problem[0]}: {problem[1]}")
        yearly = [int(h[:2]) * 32 + int(h[3:]) for h in self.holidays if len(h) == 5]
        once = [_day_number(h) for h in self.holidays if len(h) == 10]
        object.__setattr__(self, "_start_day", _day_number(self.start_date))
        object.__setattr__(self, "_yearly", np.array(sorted(yearly), dtype=np.int64))
        object.__setattr__(self, "_once", np.array(sorted(once), dtype=np.int64))
        object.__setattr__(self, "_yearly_set", frozenset(yearly))
        object.__setattr__(self, "_once_set", frozenset(once))

    def is_holiday(self, t_s: np.ndarray) -> np.ndarray:
        """Whether each time falls on a holiday: (n,) times [s] since ``t_s = 0`` -> (n,) bool."""
        t = np.asarray(t_s, dtype=float)
        if not self.holidays:
            return np.zeros(t.shape, dtype=bool)
        day = np.floor_divide(t, _DAY_S)
        if day.size and np.isfinite(lo := float(day.min())) and float(day.max()) - lo < 8:
            # a zone's window spans a day or two: look those days up one by one
            flags = np.array([self._day_is_holiday(lo + i) for i in range(int(float(day.max()) - lo) + 1)])
            picked: np.ndarray = flags[(day - lo).astype(np.intp)]
            return picked
        days = (self._start_day + day).astype(np.int64)
        hit = np.isin(days, self._once)
        if self._yearly.size:
            dates = days.astype("datetime64[D]")
            month = dates.astype("datetime64[M]")
            month_no = month.astype(np.int64) % 12 + 1
            day_of_month = (dates - month.astype("datetime64[D]")).astype(np.int64) + 1
            hit |= np.isin(month_no * 32 + day_of_month, self._yearly)
        return hit

    def _day_is_holiday(self, day: float) -> bool:
        """Day ``day`` (days since ``t_s = 0``; NaN: never) is a holiday."""
        if not math.isfinite(day):
            return False
        n = self._start_day + int(day)
        if n in self._once_set:
            return True
        try:
            date = _EPOCH + _dt.timedelta(days=n)
        except OverflowError:  # beyond year 9999: no calendar date
            return False
        return date.month * 32 + date.day in self._yearly_set


def _day_number(iso: str) -> int:
    """Days since 1970-01-01 of an ISO date ``YYYY-MM-DD`` (checked by :func:`calendar_problem`)."""
    return int(np.datetime64(iso, "D").astype(np.int64))


def _date_problem(text: object, *, yearly: bool) -> str | None:
    """Why ``text`` is not an ISO date ``YYYY-MM-DD`` (or, with ``yearly``, ``MM-DD``); None if it is."""
    if isinstance(text, _dt.datetime):
        return f"expected a date, not a date-time: got {text.isoformat()}"
    if not isinstance(text, str):
        return f"expected a date string, got {type(text).__name__}"
    form = '"YYYY-MM-DD" or "MM-DD" (every year)' if yearly else '"YYYY-MM-DD"'
    full = len(text) == 10 and text[4] == "-" and text[7] == "-"
    short = yearly and len(text) == 5 and text[2] == "-"
    if not (full or short) or not text.replace("-", "").isdigit():
        return f"expected a date {form}, got {text!r}"
    try:
        # the year 2000 is a leap year: "02-29" is a valid yearly holiday (on leap years only)
        _dt.date.fromisoformat(text if full else f"2000-{text}")
    except ValueError as exc:
        return f"not a date: {text!r} ({exc})"
    return None


def calendar_problem(start_date: object, holidays: tuple[object, ...]) -> tuple[str, str] | None:
    """Check a calendar; return ``(field, problem)`` for the first problem, or None."""
    problem = _date_problem(start_date, yearly=False)
    if problem is not None:
        return "start_date", problem
    assert isinstance(start_date, str)
    weekday = _dt.date.fromisoformat(start_date).weekday()
    if weekday != 0:
        name = _dt.date.fromisoformat(start_date).strftime("%A")
        return "start_date", f"t_s = 0 is a Monday 00:00: {start_date} is a {name}"
    for i, h in enumerate(holidays):
        problem = _date_problem(h, yearly=True)
        if problem is not None:
            return f"holidays[{i}]", problem
    if len(set(holidays)) != len(holidays):
        dup = next(h for h in holidays if holidays.count(h) > 1)
        return "holidays", f"{dup!r} is listed twice"
    return None


@dataclass(frozen=True, slots=True)
class Profile:
    """A scalar function of time.

    Parameters
    ----------
    kind : str
        ``"constant"``, ``"steps"``, ``"daily"``, ``"weekly"``, ``"epw"``, or ``"unread"``: an ``epw``
        profile whose file was not read (a zone's scenario: zones take the outdoor temperature from
        the State's forecast, docs/protocol.md); it has no values, and sampling it raises.
    value : float
        constant: the value.
    initial : float
        steps: the value before ``times_s[0]``.
    times_s : tuple of float
        steps: strictly increasing switching times [s]; the value is ``values[i]`` for ``t >= times_s[i]``.
    values : tuple of float
        steps: one value per switching time; daily: one value per entry of ``hours``.
    hours : tuple of float
        daily: strictly increasing hours of day in [0, 24]; linear interpolation, periodic over 24 h.
    days : tuple of int
        weekly: weekdays (0 = Monday) on which ``[start_h, end_h)`` is "in".
    start_h, end_h : float
        weekly: hours of day, ``0 <= start_h < end_h <= 24``.
    value_in, value_out : float
        weekly: the value inside / outside the weekly window.
    hourly : tuple of float
        epw: values one hour apart, ``hourly[i]`` at ``t_s = hourly_t0_s + 3600 * i``; linear in between,
        the first / last value held before / after them. Build it with
        :func:`building.scenario.weather.dry_bulb_profile`. Not in the repr.
    hourly_t0_s : float
        epw: the scenario time of ``hourly[0]`` [s] (may be negative).
    file : str
        epw, unread: the weather file (a label; not used for sampling).
    calendar : Calendar or None
        weekly: the scenario's calendar; on its holidays the value is ``value_out`` all day.

    Raises
    ------
    ScenarioError
        if the fields are inconsistent for ``kind`` (see :func:`profile_problem`).
    """

    kind: str
    value: float = 0.0
    initial: float = 0.0
    times_s: tuple[float, ...] = ()
    values: tuple[float, ...] = ()
    hours: tuple[float, ...] = ()
    days: tuple[int, ...] = (0, 1, 2, 3, 4)
    start_h: float = 8.0
    end_h: float = 18.0
    value_in: float = 1.0
    value_out: float = 0.0
    hourly: tuple[float, ...] = field(default=(), repr=False)
    hourly_t0_s: float = 0.0
    file: str = ""
    calendar: Calendar | None = None

    def __post_init__(self) -> None:
        problem = profile_problem({f.name: getattr(self, f.name) for f in fields(self)})
        if problem is not None:
            raise ScenarioError(f"profile.{problem[0]}: {problem[1]}")

    def sample(self, t_s: np.ndarray) -> np.ndarray:
        """Evaluate the profile.

        Parameters
        ----------
        t_s : (n,) array_like
            times since the scenario start [s] (0 = Monday 00:00).

        Returns
        -------
        (n,) float ndarray
        """
        t = np.asarray(t_s, dtype=float)
        if self.kind == "constant":
            return np.full(t.shape, self.value)
        if self.kind == "steps":
            levels = np.array((self.initial, *self.values))
            return levels[np.searchsorted(np.array(self.times_s, dtype=float), t, side="right")]
        if self.kind == "daily":
            xp = list(self.hours)
            fp = list(self.values)
            if xp[0] > 0.0:  # wrap the last point of the previous day in front
                xp.insert(0, self.hours[-1] - 24.0)
                fp.insert(0, self.values[-1])
            if xp[-1] < 24.0:  # and the first point of the next day behind
                xp.append(self.hours[0] + 24.0)
                fp.append(self.values[0])
            hour = np.mod(t, _DAY_S) / _HOUR_S
            daily: np.ndarray = np.interp(hour, xp, fp)
            return daily
        if self.kind == "weekly":
            day = np.mod(np.floor_divide(t, _DAY_S), 7).astype(int)
            hour = np.mod(t, _DAY_S) / _HOUR_S
            inside = np.isin(day, self.days) & (hour >= self.start_h) & (hour < self.end_h)
            if self.calendar is not None:
                inside &= ~self.calendar.is_holiday(t)
            return np.where(inside, self.value_in, self.value_out)
        if self.kind == "epw":
            t_hours = self.hourly_t0_s + 3600.0 * np.arange(len(self.hourly))
            hourly: np.ndarray = np.interp(t, t_hours, np.array(self.hourly))
            return hourly
        raise self._no_values()

    def _no_values(self) -> ScenarioError:
        if self.kind == "unread":
            return ScenarioError(
                f"weather file {self.file!r} was not read (the scenario was parsed with weather=False,"
                " as zones do: their outdoor temperature is the State's forecast)"
            )
        return ScenarioError(f"profile kind {self.kind!r} cannot be sampled")

    def value_range(self) -> tuple[float, float]:
        """Return ``(min, max)`` over all times (exact: every kind is piecewise constant or linear)."""
        if self.kind == "unread":
            raise self._no_values()
        if self.kind == "constant":
            return self.value, self.value
        if self.kind == "steps":
            levels = (self.initial, *self.values)
        elif self.kind == "daily":
            levels = self.values
        elif self.kind == "epw":
            levels = self.hourly
        else:
            levels = (self.value_in, self.value_out)
        return min(levels), max(levels)


def _finite(xs: tuple[float, ...]) -> bool:
    return all(math.isfinite(x) for x in xs)


def _increasing(xs: tuple[float, ...]) -> bool:
    return all(b > a for a, b in itertools.pairwise(xs))


def profile_problem(p: Mapping[str, Any]) -> tuple[str, str] | None:
    """Check the fields of a profile; return ``(field, problem)`` for the first problem, or None.

    Parameters
    ----------
    p : mapping
        every :class:`Profile` field name to its value (defaults filled in).
    """
    kind = p["kind"]
    if kind not in PROFILE_KINDS:
        return "kind", f"unknown profile kind {kind!r} (kinds: {', '.join(PROFILE_KINDS)})"
    for name in ("value", "initial", "start_h", "end_h", "value_in", "value_out", "hourly_t0_s"):
        if not math.isfinite(p[name]):
            return name, f"must be finite, got {p[name]!r}"
    for name in ("times_s", "values", "hours", "hourly"):
        if not _finite(p[name]):
            return name, "all entries must be finite"
    if kind == "steps":
        if len(p["values"]) != len(p["times_s"]):
            return (
                "values",
                f"need one value per time: {len(p['times_s'])} times_s, {len(p['values'])} values",
            )
        if not _increasing(p["times_s"]):
            return "times_s", f"times must be strictly increasing, got {list(p['times_s'])}"
    elif kind == "daily":
        if not p["hours"]:
            return "hours", "need at least one point"
        if len(p["values"]) != len(p["hours"]):
            return "values", f"need one value per hour: {len(p['hours'])} hours, {len(p['values'])} values"
        if any(not 0.0 <= h <= 24.0 for h in p["hours"]):
            return "hours", f"hours of day must lie in [0, 24], got {list(p['hours'])}"
        if not _increasing(p["hours"]):
            return "hours", f"hours must be strictly increasing, got {list(p['hours'])}"
    elif kind == "weekly":
        if any(d not in range(7) for d in p["days"]):
            return "days", f"weekdays are 0 (Monday) .. 6 (Sunday), got {list(p['days'])}"
        if len(set(p["days"])) != len(p["days"]):
            return "days", f"duplicate weekday in {list(p['days'])}"
        if not 0.0 <= p["start_h"] < p["end_h"] <= 24.0:
            return "end_h", f"need 0 <= start_h < end_h <= 24, got start_h={p['start_h']}, end_h={p['end_h']}"
    elif kind == "unread" and not p["file"]:
        return "file", "profile kind 'unread' names the weather file it stands for"
    elif kind == "epw" and not p["hourly"]:
        return (
            "hourly",
            "profile kind 'epw' needs the hourly values (build it with "
            "building.scenario.weather.dry_bulb_profile,"
            ' or in a scenario with { kind = "epw", file = ..., start_month = ..., start_day = ... })',
        )
    return None
