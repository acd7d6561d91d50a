"""A scenario's profiles and events compiled on its step grid: the per-step inputs every process sees.

Two views of the same profiles:

* :class:`Series`, the plant's and the simulation's: every input sampled on the scenario's span,
  one row per step, ``(n,)`` for building-wide signals and ``(n, n_zones)`` for per-zone signals
  (rows = time, columns in zone order);
* :class:`ZoneSchedule`, a zone controller's: its setpoint and occupancy at *any* time, so a zone
  runs for as long as States arrive (the window of each step is taken from the State's ``t_s``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from building.scenario.profiles import Profile
from building.scenario.spec import Scenario

__all__ = ["Series", "ZoneSchedule", "compile_series", "forecast_window", "horizon_extra"]

GRID_TOL_S = 1e-6
"""A time within this of a multiple of ``dt_s`` is taken as that multiple (the step grid) [s]."""

CHUNK_STEPS = 4096
"""Steps of schedule a :class:`ZoneSchedule` evaluates at once on the step grid."""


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

    ``compile_series(scn, horizon_extra(scn))`` is what the in-process simulation and the plant node
    compile (the perfect forecast reads it ahead). The zones read their schedules from a
    :class:`ZoneSchedule` instead, at any step. ``settings``: extra controller settings (overrides,
    as in ``compare``) whose horizons count too.
    """
    every = [z.controller for z in scn.zones] + list(settings)
    return int(max(c.n_pred + c.shift_candidates for c in every)) + 2


def forecast_window(series: Series, scn: Scenario, k: int, n: int) -> np.ndarray:
    """Outdoor temperature the controllers see at step k: T0(k … k+n−1), perfect or persistent, (n,).

    ``scn.forecast == "persistent"`` repeats the value held over [t_k, t_k+1); ``"perfect"`` reads the
    compiled series ahead (it must have ``k + n`` rows: compile with ``horizon_extra``).
    """
    if scn.forecast == "persistent":
        return np.full(n, series.t_out_c[k])
    return series.t_out_c[k : k + n]


class ZoneSchedule:
    """One zone's setpoint and occupancy profiles, evaluated at any time (docs/model.md, "Schedules").

    ``window(t_s, lo, hi)`` gives both at ``t_s + j·dt_s`` for ``j = lo … hi−1``: the times a step at
    ``t_s`` needs (the horizon, the shifted references, the gains feed-forward). Times before 0
    take the value at 0: the schedules begin at the scenario's Monday 00:00.

    On the step grid (``t_s`` within :data:`GRID_TOL_S` of ``n·dt_s``, n an integer: the simulator,
    and any plant that sends ``t_s = k·dt_s``) the profiles are evaluated at ``m·dt_s`` in chunks of
    :data:`CHUNK_STEPS` steps, one chunk cached at a time, so a step costs two slices; the values
    are those of ``compile_series`` at the same steps, for every k. A time off the grid (a gateway's
    wall time) is evaluated directly at ``t_s + j·dt_s`` (a few numpy calls per step).

    Parameters
    ----------
    setpoint_c, occupancy : Profile
        The zone's profiles (scenario time, docs/protocol.md "t_s").
    dt_s : float
        The step, > 0.
    chunk_steps : int
        Steps per chunk on the grid (at least the window asked for).
    """

    __slots__ = ("_b", "_e", "_occ", "_sp", "chunk_steps", "dt_s", "occupancy", "setpoint_c")

    def __init__(
        self, setpoint_c: Profile, occupancy: Profile, dt_s: float, *, chunk_steps: int = CHUNK_STEPS
    ) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        self.setpoint_c = setpoint_c
        self.occupancy = occupancy
        self.dt_s = float(dt_s)
        self.chunk_steps = max(1, int(chunk_steps))
        self._b = 0  # the chunk holds the grid steps [_b, _e)
        self._e = 0
        self._sp = np.zeros(0)
        self._occ = np.zeros(0)

    @classmethod
    def of_zone(cls, scn: Scenario, zone: str, **kw: Any) -> ZoneSchedule:
        """The schedule of ``zone`` in ``scn``."""
        z = scn.zones[scn.zone_index(zone)]
        return cls(z.setpoint_c, z.occupancy, scn.dt_s, **kw)

    def sample(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Setpoint and occupancy at the times ``t_s`` (n,) (before 0: the value at 0)."""
        t = np.maximum(np.asarray(t_s, dtype=float), 0.0)
        return self.setpoint_c.sample(t), self.occupancy.sample(t)

    def grid_step(self, t_s: float) -> int | None:
        """n if ``t_s`` is on the step grid (within GRID_TOL_S of n·dt_s), else None."""
        x = t_s / self.dt_s
        if not abs(x) < 2.0**52:
            return None
        n = round(x)
        return n if abs(t_s - n * self.dt_s) <= GRID_TOL_S else None

    def window(self, t_s: float, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        """Setpoint and occupancy at ``t_s + j·dt_s``, ``j = lo … hi−1``: two (hi − lo,) arrays.

        Read-only; on the grid, views of the cached chunk (valid as long as they are held).
        """
        n = self.grid_step(t_s)
        if n is None:
            return self.sample(t_s + np.arange(lo, hi, dtype=float) * self.dt_s)
        a, b = n + lo, n + hi
        if a < self._b or b > self._e:
            self._fill(a, a + max(self.chunk_steps, hi - lo))
        i = a - self._b
        return self._sp[i : i + hi - lo], self._occ[i : i + hi - lo]

    def at(self, t_s: float) -> tuple[float, float]:
        """Setpoint and occupancy at ``t_s``."""
        sp, occ = self.window(t_s, 0, 1)
        return float(sp[0]), float(occ[0])

    def _fill(self, b: int, e: int) -> None:
        # m·dt_s exactly as compile_series computes the step times (arange of integers, times dt_s)
        sp, occ = self.sample(np.arange(b, e, dtype=float) * self.dt_s)
        self._sp, self._occ = _frozen(np.array(sp, dtype=float)), _frozen(np.array(occ, dtype=float))
        self._b, self._e = b, e
