"""Time profiles (setpoints, occupancy, gains, weather) and the compiled per-step series of a scenario.

Time convention: ``t_s`` is seconds since the scenario start, and ``t_s = 0`` is Monday 00:00.
Weather files (kind ``"epw"``) are read by :mod:`building.weather`; the profile holds their hourly values.
Shapes: a profile maps ``(n,)`` times to ``(n,)`` values; a :class:`Series` has one row per step,
``(n, )`` for building-wide signals and ``(n, n_zones)`` for per-zone signals (rows = time, columns in
zone order).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from building.errors import ScenarioError

if TYPE_CHECKING:
    from building.scenario import Scenario

__all__ = [
    "PROFILE_KINDS",
    "Profile",
    "Series",
    "compile_series",
    "forecast_window",
    "horizon_extra",
    "profile_problem",
]

PROFILE_KINDS: tuple[str, ...] = ("constant", "steps", "daily", "weekly", "epw")

_DAY_S = 86_400.0
_HOUR_S = 3_600.0


@dataclass(frozen=True, slots=True)
class Profile:
    """A scalar function of time.

    Parameters
    ----------
    kind : str
        ``"constant"``, ``"steps"``, ``"daily"``, ``"weekly"``, ``"epw"``.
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
        :func:`building.weather.dry_bulb_profile`. Not in the repr.
    hourly_t0_s : float
        epw: the scenario time of ``hourly[0]`` [s] (may be negative).
    file : str
        epw: where the values came from (a label; not used for sampling).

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
            return np.interp(hour, xp, fp)
        if self.kind == "weekly":
            day = np.mod(np.floor_divide(t, _DAY_S), 7).astype(int)
            hour = np.mod(t, _DAY_S) / _HOUR_S
            inside = np.isin(day, self.days) & (hour >= self.start_h) & (hour < self.end_h)
            return np.where(inside, self.value_in, self.value_out)
        if self.kind == "epw":
            xp = self.hourly_t0_s + 3600.0 * np.arange(len(self.hourly))
            return np.interp(t, xp, np.array(self.hourly))
        raise ScenarioError(f"profile kind {self.kind!r} cannot be sampled")

    def value_range(self) -> tuple[float, float]:
        """Return ``(min, max)`` over all times (exact: every kind is piecewise constant or linear)."""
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
    elif kind == "epw" and not p["hourly"]:
        return (
            "hourly",
            "profile kind 'epw' needs the hourly values (build it with building.weather.dry_bulb_profile,"
            ' or in a scenario with { kind = "epw", file = ..., start_month = ..., start_day = ... })',
        )
    return None


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True)
class Series:
    """A scenario's inputs sampled at ``t_k = k * dt_s``, held over ``[t_k, t_k+1)``.

    Rows are time (``k = 0 .. n_steps + n_extra - 1``), columns are zones in scenario order.
    Arrays are read-only.

    Attributes
    ----------
    t_s : (n,) ndarray
        step start times [s].
    t_out_c : (n,) ndarray
        outdoor temperature: weather profile plus every outdoor step already started [°C].
    setpoint_c : (n, n_zones) ndarray
        room temperature setpoints [°C].
    occupancy : (n, n_zones) ndarray
        occupancy in [0, 1] (1 = occupied).
    gains_w : (n, n_zones) ndarray
        internal gains: gains profile + ``occupant_gain_w * occupancy`` [W].
    facade_ua_w_per_k : (n, n_zones) ndarray
        sum of the zone's facade U·A plus the ``ua_w_per_k`` of its open windows [W/K].
    """

    t_s: np.ndarray
    t_out_c: np.ndarray
    setpoint_c: np.ndarray
    occupancy: np.ndarray
    gains_w: np.ndarray
    facade_ua_w_per_k: np.ndarray

    @property
    def n(self) -> int:
        """Number of samples (rows)."""
        return int(self.t_s.shape[0])


def compile_series(scn: Scenario, n_extra: int = 0) -> Series:
    """Sample every profile and event of a scenario on its step grid.

    Parameters
    ----------
    scn : Scenario
        a validated scenario.
    n_extra : int
        extra steps after the end (controllers look ``n_pred`` steps ahead), ``>= 0``.

    Returns
    -------
    Series
        with ``n = scn.n_steps + n_extra`` rows.
    """
    if n_extra < 0:
        raise ValueError(f"n_extra must be >= 0, got {n_extra}")
    n = scn.n_steps + n_extra
    t_s = np.arange(n, dtype=float) * scn.dt_s

    t_out_c = scn.t_out_c.sample(t_s)
    for step in scn.outdoor_steps:
        t_out_c = t_out_c + np.where(t_s >= step.t_s, step.delta_c, 0.0)

    def per_zone(attr: str) -> np.ndarray:
        cols = [getattr(z, attr).sample(t_s) for z in scn.zones]
        return np.stack(cols, axis=1) if cols else np.zeros((n, 0))

    setpoint_c = per_zone("setpoint_c")
    occupancy = per_zone("occupancy")
    occupant_gain_w = np.array([z.occupant_gain_w for z in scn.zones])
    gains_w = per_zone("gains_w") + occupancy * occupant_gain_w

    base_ua = np.zeros(len(scn.zones))
    for f in scn.facades:
        base_ua[scn.zone_index(f.zone)] += f.u_w_per_m2k * f.area_m2
    facade_ua = np.tile(base_ua, (n, 1))
    for w in scn.windows:
        is_open = (t_s >= w.start_s) & (t_s < w.start_s + w.duration_s)
        facade_ua[:, scn.zone_index(w.zone)] += np.where(is_open, w.ua_w_per_k, 0.0)

    return Series(
        t_s=_frozen(t_s),
        t_out_c=_frozen(np.asarray(t_out_c, dtype=float)),
        setpoint_c=_frozen(setpoint_c),
        occupancy=_frozen(occupancy),
        gains_w=_frozen(gains_w),
        facade_ua_w_per_k=_frozen(facade_ua),
    )


def horizon_extra(scn: Scenario, settings: Iterable[Any] = ()) -> int:
    """Steps of schedule needed beyond the run: the longest horizon plus shift candidates (+2).

    ``compile_series(scn, horizon_extra(scn))`` is what the in-process simulation, the plant node
    and the zone node all compile, so every process sees the same schedules. ``settings``: extra
    controller settings (overrides, as in ``compare``) whose horizons count too.
    """
    every = [z.controller for z in scn.zones] + list(settings)
    return max(c.n_pred + c.shift_candidates for c in every) + 2


def forecast_window(series: Series, scn: Scenario, k: int, n: int) -> np.ndarray:
    """Outdoor temperature the controllers see at step k: T0(k … k+n−1), perfect or persistent, (n,).

    ``scn.forecast == "persistent"`` repeats the value held over [t_k, t_k+1); ``"perfect"`` reads the
    compiled series ahead (it must have ``k + n`` rows: compile with ``horizon_extra``).
    """
    if scn.forecast == "persistent":
        return np.full(n, series.t_out_c[k])
    return series.t_out_c[k : k + n]
