"""Key performance indicators of one closed-loop run (after BOPTEST's, where they fit).

Pure numpy, no I/O. A run is a :class:`Trace`; :func:`compute_kpis` turns it into a plain,
JSON-serialisable dict; :func:`kpi_table` and :func:`compare_table` print it.

Shapes and time convention: rows are time steps ``k = 0..n-1``; step ``k`` covers ``[t_k, t_k + dt_s)``.
Per-zone trajectories are ``(n_steps, n_zones)``, per-zone constants ``(n_zones,)``. The room
temperature ``T(k)`` and the setpoint ``w(k)`` are samples at ``t_k``; the supply-air temperature
``Tu(k)`` is held over ``[t_k, t_k+1)``. Every integral is the rectangle rule on the samples, each
sample weighted by ``dt_s``; the error is ``e(k) = T(k) − w(k)``.

Definitions (per zone; ``occ`` is the occupancy in [0, 1], ``g = ρ c_p Q`` with ``Q`` in m³/s):

- ``discomfort_kh`` = Σ_k occ(k)·[max(0, lo(k) − b − T(k)) + max(0, T(k) − hi(k) − b)]·dt_s/3600  [K·h],
  b = comfort_band_k, [lo, hi] the zone's comfort range (``Trace.comfort_min_c``/``comfort_max_c``; by
  default lo = hi = w: occ·max(0, |e| − b)) (BOPTEST's ``tdis_tot``, its comfort range widened by the
  band; BOPTEST averages over zones in K·h/zone, the total here is the sum).
- ``start_dev_k`` = the largest max(0, lo − T, T − hi) over the first hour (``start_window_s``) after
  every occupancy start (occ(k−1) = 0 < occ(k), k ≥ 1), 0 without a start  [K]: how far from comfort
  a room is when people arrive (NaN-free; no band).
- ``iae_occupied_kh`` = Σ_k occ(k)·|e(k)|·dt_s/3600  [K·h].
- ``heating_kwh`` = Σ_k max(0, g·(Tu(k) − T(k)))·dt_s/3.6e6,
  ``cooling_kwh`` = Σ_k max(0, g·(T(k) − Tu(k)))·dt_s/3.6e6  [kWh]: the heat the supply air
  delivers to (removes from) the room, both non-negative.
- ``actuator_travel_k`` = Σ_{k≥1} |Tu(k) − Tu(k−1)|  [K].
- per event at ``t_e`` with window ``[t_e, t_end)`` (``t_end = t_e + window_s``, or by default the next
  event, or the end of the trace ``t_{n-1} + dt_s``), over the samples with ``t_e ≤ t_k < t_end``:
  ``peak_dev_k`` = max |e(k)|, and ``settling_s`` = ``t_c − t_e`` where ``t_c`` is the time |e| last
  comes down through ``settle_band_k``, located by linear interpolation between the last sample above
  the band and the next one. ``settling_s`` is 0 when no sample leaves the band and NaN (→ ``None``)
  when the last sample of the window is still outside it, or the window holds no sample.
  Per zone, ``peak_dev_k`` and ``settling_max_s`` summarise the events (max over events; NaN when a
  zone never settles after some event, or when there are no events).
- ``compute_median_s``, ``compute_p99_s`` (``np.percentile``, linear interpolation, non-finite samples
  dropped) and ``compute_ratio`` = ``compute_p99_s / dt_s``, only when ``compute_s`` is given.

Totals: sums over zones for the extensive KPIs (discomfort, IAE, energies, travel), maxima for
``peak_dev_k`` and ``settling_max_s``, and the median/p99 of all zones' compute samples pooled.
The same definitions, with worked examples, are in ``docs/kpis.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Trace", "compare_table", "compute_kpis", "kpi_table"]

_J_PER_KWH = 3.6e6
_S_PER_H = 3600.0


@dataclass(frozen=True, slots=True)
class Trace:
    """One closed-loop run, rows = time steps.

    Attributes
    ----------
    dt_s : float
        Sample time; step ``k`` covers ``[t_k, t_k + dt_s)``.
    t_s : (n,) ndarray
        Sample times, uniformly spaced by ``dt_s``.
    zones : tuple of str, (nz,)
        Zone names, the column order of every ``(n, nz)`` array.
    t_room_c : (n, nz) ndarray
        Room temperature at ``t_k``.
    setpoint_c : (n, nz) ndarray
        Setpoint ``w`` at ``t_k``.
    occupancy : (n, nz) ndarray
        Occupancy weight in [0, 1] (normally 0/1).
    t_supply_c : (n, nz) ndarray
        Supply-air temperature held over ``[t_k, t_k+1)``.
    airflow_m3_per_h : (nz,) ndarray
        Constant supply-air flow of each zone.
    rho_kg_per_m3, cp_j_per_kgk : float
        Air density and specific heat.
    compute_s : (n, nz) ndarray or None
        Controller compute time per step (NaN where unknown).
    events_s : tuple of float
        Disturbance event times (outdoor-temperature steps, window openings), in ``t_s`` time.
    comfort_min_c, comfort_max_c : (n, nz) ndarray or None
        The comfort range (the discomfort's limits); None: the setpoint.

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite value, a non-uniform time grid or an out-of-range occupancy,
        naming the offending field.
    """

    dt_s: float
    t_s: np.ndarray
    zones: tuple[str, ...]
    t_room_c: np.ndarray
    setpoint_c: np.ndarray
    occupancy: np.ndarray
    t_supply_c: np.ndarray
    airflow_m3_per_h: np.ndarray
    rho_kg_per_m3: float = 1.2
    cp_j_per_kgk: float = 1005.0
    compute_s: np.ndarray | None = None
    events_s: tuple[float, ...] = ()
    comfort_min_c: np.ndarray | None = None
    comfort_max_c: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt_s) and self.dt_s > 0):
            raise ValueError(f"dt_s must be finite and > 0, got {self.dt_s!r}")
        zones = tuple(self.zones)
        if not zones or len(set(zones)) != len(zones):
            raise ValueError(f"zones must be non-empty and unique, got {zones!r}")
        object.__setattr__(self, "zones", zones)
        t_s = _as_float(self.t_s, "t_s", ndim=1)
        n, nz = t_s.shape[0], len(zones)
        if n < 1:
            raise ValueError("t_s must hold at least one sample")
        if n > 1 and not np.allclose(np.diff(t_s), self.dt_s, rtol=1e-6, atol=1e-9 * self.dt_s):
            raise ValueError(f"t_s must be uniformly spaced by dt_s={self.dt_s}")
        object.__setattr__(self, "t_s", t_s)
        for name in ("t_room_c", "setpoint_c", "occupancy", "t_supply_c", "comfort_min_c", "comfort_max_c"):
            if getattr(self, name) is None:
                continue
            arr = _as_float(getattr(self, name), name, ndim=2)
            _check_shape(arr, (n, nz), name)
            object.__setattr__(self, name, arr)
        if np.any((self.occupancy < 0) | (self.occupancy > 1)):
            raise ValueError("occupancy must lie in [0, 1]")
        airflow = _as_float(self.airflow_m3_per_h, "airflow_m3_per_h", ndim=1)
        _check_shape(airflow, (nz,), "airflow_m3_per_h")
        if np.any(airflow < 0):
            raise ValueError(f"airflow_m3_per_h must be >= 0, got {airflow!r}")
        object.__setattr__(self, "airflow_m3_per_h", airflow)
        for name in ("rho_kg_per_m3", "cp_j_per_kgk"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if self.compute_s is not None:
            comp = np.asarray(self.compute_s, dtype=float)
            if comp.ndim != 2:
                raise ValueError(f"compute_s must be 2-D (n_steps, n_zones), got shape {comp.shape}")
            _check_shape(comp, (n, nz), "compute_s")
            object.__setattr__(self, "compute_s", comp)
        events = tuple(float(t) for t in self.events_s)
        if not all(math.isfinite(t) for t in events):
            raise ValueError(f"events_s must be finite, got {events!r}")
        object.__setattr__(self, "events_s", tuple(sorted(events)))


def _as_float(x: Any, name: str, *, ndim: int) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite everywhere")
    return arr


def _check_shape(arr: np.ndarray, shape: tuple[int, ...], name: str) -> None:
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")


def _settling_s(t_s: np.ndarray, abs_err: np.ndarray, t_event_s: float, band_k: float) -> float:
    """Time from ``t_event_s`` until ``abs_err`` stays within ``band_k`` (see module docstring).

    Parameters
    ----------
    t_s : (m,) ndarray       sample times inside the window
    abs_err : (m,) ndarray   |T − w| at those samples
    """
    if abs_err.size == 0:
        return math.nan
    outside = np.flatnonzero(abs_err > band_k)
    if outside.size == 0:
        return 0.0
    j = int(outside[-1])
    if j == abs_err.size - 1:
        return math.nan
    e_hi, e_lo = abs_err[j], abs_err[j + 1]  # e_hi > band >= e_lo
    frac = (e_hi - band_k) / (e_hi - e_lo)
    t_cross = t_s[j] + frac * (t_s[j + 1] - t_s[j])
    return max(0.0, float(t_cross - t_event_s))


def _quantiles(samples: np.ndarray, dt_s: float) -> dict[str, float]:
    x = samples[np.isfinite(samples)]
    if x.size == 0:
        return {"compute_median_s": math.nan, "compute_p99_s": math.nan, "compute_ratio": math.nan}
    p99 = float(np.percentile(x, 99.0))
    return {"compute_median_s": float(np.median(x)), "compute_p99_s": p99, "compute_ratio": p99 / dt_s}


def _nan_max(values: Sequence[float]) -> float:
    """Max that propagates NaN (a never-settled event makes the summary NaN); NaN when empty."""
    return max(values, default=math.nan) if not any(math.isnan(v) for v in values) else math.nan


def _clean(obj: Any) -> Any:
    """Plain-Python copy of ``obj`` with numpy scalars turned into floats and NaN/inf into ``None``."""
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, bool | str) or obj is None:
        return obj
    if isinstance(obj, int | np.integer):
        return int(obj)
    value = float(obj)
    return value if math.isfinite(value) else None


def compute_kpis(
    tr: Trace,
    *,
    comfort_band_k: float = 0.5,
    settle_band_k: float = 0.1,
    window_s: float | None = None,
    start_window_s: float = 3600.0,
) -> dict[str, Any]:
    """Compute the KPIs of one run (definitions in the module docstring and ``docs/kpis.md``).

    Parameters
    ----------
    tr : Trace
        The run.
    comfort_band_k : float
        Half-width of the comfort band around the setpoint for ``discomfort_kh`` (>= 0).
    settle_band_k : float
        Half-width of the band for ``settling_s`` (> 0).
    window_s : float or None
        Length of the window after each event; ``None``: until the next event or the end of the trace.
    start_window_s : float
        Length of the window after each occupancy start for ``start_dev_k`` (> 0).

    Returns
    -------
    dict
        ``{"zones": {name: {kpi: float}}, "total": {kpi: float},
        "events": [{"t_s": float, "zones": {name: {"peak_dev_k": float, "settling_s": float}}}],
        "settings": {...}}`` with plain floats; NaN is reported as ``None`` so ``json.dumps`` works
        (also with ``allow_nan=False``).

    Raises
    ------
    ValueError
        If a band or the window is negative or not finite.
    """
    if not (math.isfinite(comfort_band_k) and comfort_band_k >= 0):
        raise ValueError(f"comfort_band_k must be finite and >= 0, got {comfort_band_k!r}")
    if not (math.isfinite(settle_band_k) and settle_band_k > 0):
        raise ValueError(f"settle_band_k must be finite and > 0, got {settle_band_k!r}")
    if window_s is not None and not (math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window_s must be None or finite and > 0, got {window_s!r}")
    if not (math.isfinite(start_window_s) and start_window_s > 0):
        raise ValueError(f"start_window_s must be finite and > 0, got {start_window_s!r}")

    dt_h = tr.dt_s / _S_PER_H
    err = tr.t_room_c - tr.setpoint_c  # (n, nz)
    abs_err = np.abs(err)
    occ = tr.occupancy
    lo = tr.setpoint_c if tr.comfort_min_c is None else tr.comfort_min_c
    hi = tr.setpoint_c if tr.comfort_max_c is None else tr.comfort_max_c
    below, above = lo - tr.t_room_c, tr.t_room_c - hi  # (n, nz) outside the range when > 0
    outside = np.maximum(0.0, below - comfort_band_k) + np.maximum(0.0, above - comfort_band_k)
    discomfort = np.sum(occ * outside, axis=0) * dt_h
    start_dev = _start_dev(occ, np.maximum(below, above), tr.dt_s, start_window_s)
    iae = np.sum(occ * abs_err, axis=0) * dt_h
    g_w_per_k = tr.rho_kg_per_m3 * tr.cp_j_per_kgk * tr.airflow_m3_per_h / _S_PER_H  # (nz,)
    q_w = g_w_per_k * (tr.t_supply_c - tr.t_room_c)  # (n, nz) heat delivered by the supply air
    heating = np.sum(np.maximum(q_w, 0.0), axis=0) * tr.dt_s / _J_PER_KWH
    cooling = np.sum(np.maximum(-q_w, 0.0), axis=0) * tr.dt_s / _J_PER_KWH
    travel = np.sum(np.abs(np.diff(tr.t_supply_c, axis=0)), axis=0)

    t_end_trace = float(tr.t_s[-1]) + tr.dt_s
    events: list[dict[str, Any]] = []
    peaks: list[list[float]] = [[] for _ in tr.zones]
    settles: list[list[float]] = [[] for _ in tr.zones]
    for i, t_e in enumerate(tr.events_s):
        if window_s is not None:
            t_end = t_e + window_s
        else:
            t_end = tr.events_s[i + 1] if i + 1 < len(tr.events_s) else t_end_trace
        mask = (tr.t_s >= t_e) & (tr.t_s < t_end)
        per_zone: dict[str, dict[str, float]] = {}
        for j, zone in enumerate(tr.zones):
            e_win = abs_err[mask, j]
            peak = float(np.max(e_win)) if e_win.size else math.nan
            settle = _settling_s(tr.t_s[mask], e_win, t_e, settle_band_k)
            peaks[j].append(peak)
            settles[j].append(settle)
            per_zone[zone] = {"peak_dev_k": peak, "settling_s": settle}
        events.append({"t_s": t_e, "zones": per_zone})

    zones_out: dict[str, dict[str, float]] = {}
    for j, zone in enumerate(tr.zones):
        z: dict[str, float] = {
            "discomfort_kh": float(discomfort[j]),
            "iae_occupied_kh": float(iae[j]),
            "heating_kwh": float(heating[j]),
            "cooling_kwh": float(cooling[j]),
            "actuator_travel_k": float(travel[j]),
            "peak_dev_k": _nan_max(peaks[j]),
            "settling_max_s": _nan_max(settles[j]),
            "start_dev_k": float(start_dev[j]),
        }
        if tr.compute_s is not None:
            z.update(_quantiles(tr.compute_s[:, j], tr.dt_s))
        zones_out[zone] = z

    total: dict[str, float] = {
        "discomfort_kh": float(np.sum(discomfort)),
        "iae_occupied_kh": float(np.sum(iae)),
        "heating_kwh": float(np.sum(heating)),
        "cooling_kwh": float(np.sum(cooling)),
        "actuator_travel_k": float(np.sum(travel)),
        "peak_dev_k": _nan_max([z["peak_dev_k"] for z in zones_out.values()]),
        "settling_max_s": _nan_max([z["settling_max_s"] for z in zones_out.values()]),
        "start_dev_k": float(np.max(start_dev)),
    }
    if tr.compute_s is not None:
        total.update(_quantiles(tr.compute_s.ravel(), tr.dt_s))

    settings = {
        "comfort_band_k": comfort_band_k,
        "settle_band_k": settle_band_k,
        "window_s": window_s,
        "start_window_s": start_window_s,
        "comfort_range": tr.comfort_min_c is not None or tr.comfort_max_c is not None,
        "dt_s": tr.dt_s,
        "n_steps": int(tr.t_s.shape[0]),
        "rho_kg_per_m3": tr.rho_kg_per_m3,
        "cp_j_per_kgk": tr.cp_j_per_kgk,
    }
    out: dict[str, Any] = _clean({"zones": zones_out, "total": total, "events": events, "settings": settings})
    return out


def _start_dev(occ: np.ndarray, dev: np.ndarray, dt_s: float, window_s: float) -> np.ndarray:
    """Per zone (nz,): max(0, dev) over the ``window_s`` after every occupancy start (occ (n, nz) rises
    from 0), 0 when the zone has none. dev (n, nz): the signed distance outside the comfort range."""
    n_win = max(1, math.ceil(window_s / dt_s - 1e-9))
    out = np.zeros(occ.shape[1])
    for j in range(occ.shape[1]):
        starts = np.flatnonzero((occ[:-1, j] <= 0.0) & (occ[1:, j] > 0.0)) + 1
        for k in starts:
            out[j] = max(out[j], float(np.max(dev[k : k + n_win, j])))
    return out


# (key, header, format) of the table columns
_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("discomfort_kh", "discomf K·h", "{:.3f}"),
    ("iae_occupied_kh", "IAE K·h", "{:.3f}"),
    ("heating_kwh", "heat kWh", "{:.3f}"),
    ("cooling_kwh", "cool kWh", "{:.3f}"),
    ("actuator_travel_k", "travel K", "{:.2f}"),
    ("peak_dev_k", "peak dev K", "{:.3f}"),
)
_COMPARE_EXTRA: tuple[tuple[str, str, str], ...] = (
    ("start_dev_k", "start dev K", "{:.3f}"),
    ("settling_max_s", "settle max s", "{:.0f}"),
    ("compute_ratio", "p99/Ts", "{:.2e}"),
)


def _fmt(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return fmt.format(value)


def _table(
    rows: Sequence[tuple[str, Mapping[str, Any]]], first: str, columns: Sequence[tuple[str, str, str]]
) -> str:
    cells = [[name] + [_fmt(r.get(key), fmt) for key, _, fmt in columns] for name, r in rows]
    headers = [first] + [h for _, h, _ in columns]
    widths = [max(len(c[i]) for c in [headers, *cells]) for i in range(len(headers))]
    lines = [
        "  ".join(h.ljust(widths[0]) if i == 0 else h.rjust(widths[i]) for i, h in enumerate(headers)),
        "  ".join("-" * w for w in widths),
    ]
    for row in cells:
        lines.append(
            "  ".join(c.ljust(widths[0]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(row))
        )
    return "\n".join(lines)


def kpi_table(kpis: Mapping[str, Any]) -> str:
    """Fixed-width text table of one run: one row per zone, then ``total``.

    Parameters
    ----------
    kpis : dict
        Output of :func:`compute_kpis`.

    Returns
    -------
    str
        Columns: discomfort K·h, IAE K·h, heat kWh, cool kWh, travel K, peak dev K ("-" for None).
    """
    rows = [*kpis["zones"].items(), ("total", kpis["total"])]
    return _table(rows, "zone", _COLUMNS)


def compare_table(results: Mapping[str, Mapping[str, Any]]) -> str:
    """Fixed-width text table comparing runs: one row per controller, its totals as columns.

    Parameters
    ----------
    results : dict of str to dict
        Controller name → output of :func:`compute_kpis`.

    Returns
    -------
    str
        Columns: those of :func:`kpi_table`, then the worst settling time and the compute ratio p99/Ts
        ("-" where not available).
    """
    rows = [(name, k["total"]) for name, k in results.items()]
    return _table(rows, "controller", (*_COLUMNS, *_COMPARE_EXTRA))
