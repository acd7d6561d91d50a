"""A scenario's profiles and events compiled on its step grid: the per-step inputs every process sees.

Shapes: a :class:`Series` has one row per step, ``(n,)`` for building-wide signals and ``(n, n_zones)``
for per-zone signals (rows = time, columns in zone order).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from building.scenario.spec import Scenario

__all__ = ["Series", "compile_series", "forecast_window", "horizon_extra"]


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
    return int(max(c.n_pred + c.shift_candidates for c in every)) + 2


def forecast_window(series: Series, scn: Scenario, k: int, n: int) -> np.ndarray:
    """Outdoor temperature the controllers see at step k: T0(k … k+n−1), perfect or persistent, (n,).

    ``scn.forecast == "persistent"`` repeats the value held over [t_k, t_k+1); ``"perfect"`` reads the
    compiled series ahead (it must have ``k + n`` rows: compile with ``horizon_extra``).
    """
    if scn.forecast == "persistent":
        return np.full(n, series.t_out_c[k])
    return series.t_out_c[k : k + n]
