"""The report's figures (PNG), drawn from a :class:`~orchestrator.report.load.RunData`.

One function per figure; each writes its PNG and returns the caption (``None``: nothing to draw, no
file written)::

    plot_temperatures  temperatures.png  room temperature, setpoint, occupancy per zone; outdoor on top
    plot_supply_air    supply_air.png    supply-air temperature with its limits and the steps at a limit
    plot_v_limits      v_limits.png      the virtual input v in its band [v_min, v_max] (paper Fig. 7)
    plot_modes         modes.png         controller mode, active constraints and occupancy shift per zone
    plot_predictions   predictions.png   predicted trajectories (paper Fig. 5), only with plans.npz
    plot_kpi_bars      kpi_bars.png      total KPIs per controller of a comparison
    plot_cmp_zone      cmp_<zone>.png    one zone under every controller of a comparison

Headless without touching the process: only ``matplotlib.figure.Figure`` objects, each on its own Agg
canvas (``FigureCanvasAgg``), no pyplot state and no ``matplotlib.use``, so importing or running the
report never changes the backend of the process. Long runs are decimated for drawing to at most
``_MAX_POINTS`` points per line: step signals keep their change points exactly, other signals keep the
minimum and maximum of each bucket, so peaks survive.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from orchestrator.report.load import RunData, supply_limits

__all__ = [
    "plot_cmp_zone",
    "plot_kpi_bars",
    "plot_modes",
    "plot_predictions",
    "plot_supply_air",
    "plot_temperatures",
    "plot_v_limits",
]

_DPI = 110
_MAX_POINTS = 5000  # per drawn line
_MAX_COLUMNS = 2000  # per raster row (modes.png)
_MAX_MARKERS = 1500  # per marker series
_MAX_PLANS_PER_ZONE = 6  # predictions.png

_C_ROOM = "#1f77b4"
_C_SET = "#222222"
_C_OUT = "#d62728"
_C_OCC = "#2ca02c"
_C_SUPPLY = "#9467bd"
_C_LIMIT = "#d62728"
_C_BAND = "#aec7e8"
_C_EVENT = "#7f7f7f"
_C_AT_MIN = "#1f77b4"

# Modes in order of severity (a decimated raster column shows the most severe mode of its bucket).
_MODE_COLOURS: dict[str, str] = {
    "": "#f0f0f0",
    "gpc": "#4c72b0",
    "gpc-dist": "#55a868",
    "gpc-nodec": "#8172b2",
    "gpc-dist-nodec": "#64b5cd",
    "pid": "#ccb974",
    "pid-os": "#e5ae38",
    "central": "#937860",
    "central-dist": "#a6761d",
    "failsafe": "#c44e52",
}
_OTHER_MODE_COLOURS = ("#da8bc3", "#8c8c8c", "#17becf", "#bcbd22", "#ff9896")

# Active-constraint categories (bitmask of the ``active`` column), in order of severity.
_ACTIVE_CATS: tuple[tuple[str, str], ...] = (
    ("none", "#f7f7f7"),
    ("limit later in horizon (16)", "#d9d9d9"),
    ("Δy soft limit (8)", "#fdd0a2"),
    ("|ΔTu| rate limit (4)", "#fd8d3c"),
    ("Tu at min (1)", "#6baed6"),
    ("Tu at max (2)", "#cb181d"),
)

# (kpi key, panel title) of kpi_bars.png
_BAR_KPIS: tuple[tuple[str, str], ...] = (
    ("discomfort_kh", "discomfort [K·h]"),
    ("iae_occupied_kh", "IAE occupied [K·h]"),
    ("heating_kwh", "heating [kWh]"),
    ("cooling_kwh", "cooling [kWh]"),
    ("actuator_travel_k", "actuator travel [K]"),
    ("peak_dev_k", "peak deviation [K]"),
)


# ---------------------------------------------------------------------------------------- decimation


def _minmax_idx(y: np.ndarray, max_points: int) -> np.ndarray:
    """Indices of the min and max of each of ``max_points // 2`` buckets, plus both ends, sorted."""
    n = y.shape[0]
    n_buckets = max(1, max_points // 2)
    size = math.ceil(n / n_buckets)
    n_full = n // size
    lo = np.where(np.isnan(y), np.inf, y)
    hi = np.where(np.isnan(y), -np.inf, y)
    starts = np.arange(n_full) * size
    parts = [
        starts + np.argmin(lo[: n_full * size].reshape(n_full, size), axis=1),
        starts + np.argmax(hi[: n_full * size].reshape(n_full, size), axis=1),
        np.array([0, n - 1]),
    ]
    if n_full * size < n:
        rest = np.arange(n_full * size, n)
        parts += [rest[[np.argmin(lo[rest]), np.argmax(hi[rest])]]]
    return np.unique(np.concatenate(parts))


def _decimate_idx(y: np.ndarray, max_points: int = _MAX_POINTS) -> np.ndarray:
    """Indices to draw of (n,) ``y``: all when short; the change points when few (exact for a step
    signal drawn ``steps-post``); else each bucket's min and max."""
    n = y.shape[0]
    if n <= max_points:
        return np.arange(n)
    same = (y[1:] == y[:-1]) | (np.isnan(y[1:]) & np.isnan(y[:-1]))
    change = np.flatnonzero(~same) + 1  # first index of a new value
    if 2 * change.size + 2 <= max_points:
        return np.unique(np.concatenate([[0, n - 1], change, change - 1]))
    return _minmax_idx(y, max_points)


def _xy(t_h: np.ndarray, y: np.ndarray, *, t_end_h: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Decimated (x, y); with ``t_end_h`` the last value is held to the end (for ``steps-post``)."""
    idx = _decimate_idx(y)
    x, v = t_h[idx], y[idx]
    if t_end_h is not None:
        x, v = np.append(x, t_end_h), np.append(v, v[-1])
    return x, v


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs [i, j) where (n,) bool ``mask`` is True."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def _thin(idx: np.ndarray, max_n: int = _MAX_MARKERS) -> np.ndarray:
    return idx if idx.size <= max_n else idx[:: math.ceil(idx.size / max_n)]


def _finite_range(*arrays: np.ndarray) -> tuple[float, float] | None:
    vals = np.concatenate([a[np.isfinite(a)] for a in arrays])
    return (float(vals.min()), float(vals.max())) if vals.size else None


# -------------------------------------------------------------------------------------------- drawing


def _new_figure(width_in: float, height_in: float) -> Figure:
    """A figure on its own Agg canvas (never the process's pyplot backend)."""
    fig = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)  # sets fig.canvas
    return fig


def _save(fig: Figure, path: Path) -> None:
    """Write ``fig`` as PNG through its Agg canvas."""
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    fig.savefig(path, dpi=_DPI, facecolor="white")


def _shade_occupancy(ax: Any, run: RunData, zi: int) -> bool:
    """Occupied periods (occupancy > 0) as background spans; returns whether there were any."""
    occ = run.col("occupancy", zi)
    runs = _runs(np.nan_to_num(occ) > 0)
    if not runs:
        return False
    t_edges = np.append(run.t_h, run.t_end_h)
    ax.broken_barh(
        [(t_edges[i], t_edges[j] - t_edges[i]) for i, j in runs],
        (0, 1),
        transform=ax.get_xaxis_transform(),
        facecolors=_C_OCC,
        alpha=0.12,
        edgecolor="none",
        zorder=0,
    )
    return True


def _event_times_h(run: RunData) -> list[float]:
    out = []
    for ev in run.kpis.get("events", []) or []:
        t = ev.get("t_s") if isinstance(ev, dict) else None
        if isinstance(t, int | float) and math.isfinite(t):
            out.append(t / 3600.0)
    return out


def _mark_events(ax: Any, events_h: Sequence[float]) -> None:
    for t in events_h:
        ax.axvline(t, color=_C_EVENT, lw=0.8, ls=":", zorder=1)


def _zone_label(ax: Any, name: str) -> None:
    ax.text(
        0.005,
        0.96,
        name,
        transform=ax.transAxes,
        ha="left",
        va="top",
        fontsize=9,
        fontweight="bold",
        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8},
        zorder=5,
    )


def _y_span(ax: Any, *arrays: np.ndarray, min_span: float) -> None:
    """Y limits around the finite data, at least ``min_span`` wide (no blown-up mK noise), no offset."""
    rng = _finite_range(*arrays)
    if rng is not None:
        lo, hi = rng
        mid, half = 0.5 * (lo + hi), 0.5 * max(hi - lo, min_span)
        pad = 0.08 * 2 * half
        ax.set_ylim(mid - half - pad, mid + half + pad)
    ax.ticklabel_format(axis="y", useOffset=False, style="plain")


def _top_legend(fig: Figure, handles: Sequence[Any], title: str) -> None:
    """Figure title on top and one legend row below all axes (never over the data)."""
    fig.suptitle(title, fontsize=11, x=0.01, ha="left")
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8, frameon=False)


def _decimation_note(run: RunData) -> str:
    if run.n <= _MAX_POINTS:
        return ""
    size = math.ceil(run.n / max(1, _MAX_POINTS // 2))
    return (
        f" Long run ({run.n} steps): continuous lines show the minimum and maximum of every {size}-step "
        "bucket (an envelope); step signals keep their exact change points."
    )


def _finish_time_axis(ax: Any, run: RunData) -> None:
    ax.set_xlim(0.0, run.t_end_h)
    ax.set_xlabel("time [h]")


def plot_temperatures(run: RunData, path: Path) -> str:
    nz = len(run.zones)
    fig = _new_figure(10.0, 1.4 + 1.55 * nz)
    axes = fig.subplots(nz + 1, 1, sharex=True, height_ratios=[0.7] + [1.0] * nz)
    events_h = _event_times_h(run)
    ax0 = axes[0]
    x, y = _xy(run.t_h, run.t_out_c, t_end_h=run.t_end_h)
    ax0.plot(x, y, color=_C_OUT, lw=1.2, drawstyle="steps-post")
    _y_span(ax0, run.t_out_c, min_span=2.0)
    ax0.set_ylabel("T out\n[°C]")
    _mark_events(ax0, events_h)
    ax0.grid(alpha=0.3)
    any_occ = False
    for zi, (ax, zone) in enumerate(zip(axes[1:], run.zones, strict=True)):
        any_occ |= _shade_occupancy(ax, run, zi)
        x, y = _xy(run.t_h, run.col("setpoint_c", zi), t_end_h=run.t_end_h)
        ax.plot(x, y, color=_C_SET, lw=1.0, ls="--", drawstyle="steps-post")
        x, y = _xy(run.t_h, run.col("t_room_c", zi))
        ax.plot(x, y, color=_C_ROOM, lw=1.3)
        _mark_events(ax, events_h)
        _y_span(ax, run.col("setpoint_c", zi), run.col("t_room_c", zi), min_span=1.0)
        ax.set_ylabel("[°C]")
        ax.grid(alpha=0.3)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
        _zone_label(ax, zone)
    handles: list[Any] = [
        Line2D([], [], color=_C_ROOM, lw=1.3, label="room temperature"),
        Line2D([], [], color=_C_SET, lw=1.0, ls="--", label="setpoint"),
    ]
    if any_occ:
        handles.append(Patch(color=_C_OCC, alpha=0.25, label="occupied"))
    if events_h:
        handles.append(Line2D([], [], color=_C_EVENT, lw=0.8, ls=":", label="disturbance event"))
    handles.insert(0, Line2D([], [], color=_C_OUT, lw=1.2, label="outdoor (top panel)"))
    _top_legend(fig, handles, "Room temperatures")
    _finish_time_axis(axes[-1], run)
    _save(fig, path)
    return (
        "Room temperature (solid) against its setpoint (dashed) per zone; green spans are occupied "
        "periods, dotted lines disturbance events (outdoor steps, window openings). Look for "
        "overshoot after setpoint steps and for coupling: a step in one zone should barely move "
        "its neighbours when decoupling is on." + _decimation_note(run)
    )


def _active_fraction(run: RunData, zi: int, bits: int) -> float:
    a = run.col("active", zi)
    ok = np.isfinite(a)
    if not ok.any():
        return math.nan
    return float(np.mean((a[ok].astype(np.int64) & bits) != 0))


def plot_supply_air(run: RunData, path: Path) -> str | None:
    nz = len(run.zones)
    tu = run.num["t_supply_c"]
    if not np.isfinite(tu).any():
        return None
    limits = supply_limits(run)
    fig = _new_figure(10.0, 0.9 + 1.45 * nz)
    axes = np.atleast_1d(fig.subplots(nz, 1, sharex=True, squeeze=False)[:, 0])
    shown_min = shown_max = shown_rate = False
    for zi, (ax, zone) in enumerate(zip(axes, run.zones, strict=True)):
        x, y = _xy(run.t_h, tu[:, zi], t_end_h=run.t_end_h)
        ax.plot(x, y, color=_C_SUPPLY, lw=1.2, drawstyle="steps-post")
        if zone in limits:
            for lim in limits[zone]:
                ax.axhline(lim, color=_C_LIMIT, lw=0.9, ls="--", alpha=0.8)
        a = run.col("active", zi)
        a_int = np.where(np.isfinite(a), a, 0).astype(np.int64)
        t_edges = np.append(run.t_h, run.t_end_h)
        for bit, marker, colour in ((1, "v", _C_AT_MIN), (2, "^", _C_LIMIT)):
            runs = _runs((a_int & bit) != 0)
            if not runs:
                continue
            ax.broken_barh(
                [(t_edges[i], t_edges[j] - t_edges[i]) for i, j in runs],
                (0, 1),
                transform=ax.get_xaxis_transform(),
                facecolors=colour,
                alpha=0.13,
                edgecolor="none",
                zorder=0,
            )
            idx = _thin(np.array([i for i, _ in runs]))
            ax.plot(run.t_h[idx], tu[idx, zi], ls="none", marker=marker, ms=6, color=colour, zorder=4)
            shown_min |= bit == 1
            shown_max |= bit == 2
        idx = _thin(np.flatnonzero(a_int & 4))
        if idx.size:
            ax.plot(run.t_h[idx], tu[idx, zi], ls="none", marker=".", ms=3, color="#ff7f0e", zorder=4)
            shown_rate = True
        ax.set_ylabel("Tu [°C]")
        ax.grid(alpha=0.3)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
        _zone_label(ax, zone)
    handles = [Line2D([], [], color=_C_SUPPLY, lw=1.2, label="supply air Tu")]
    if limits:
        handles.append(Line2D([], [], color=_C_LIMIT, lw=0.9, ls="--", label="Tu limits"))
    if shown_min:
        handles.append(
            Line2D([], [], ls="none", marker="v", color=_C_AT_MIN, label="at min (▼ entry, shaded)")
        )
    if shown_max:
        handles.append(
            Line2D([], [], ls="none", marker="^", color=_C_LIMIT, label="at max (▲ entry, shaded)")
        )
    if shown_rate:
        handles.append(Line2D([], [], ls="none", marker=".", color="#ff7f0e", label="|ΔTu| rate limit"))
    _top_legend(fig, handles, "Supply-air temperature")
    _finish_time_axis(axes[-1], run)
    _save(fig, path)
    fracs = [(z, _active_fraction(run, zi, 3)) for zi, z in enumerate(run.zones)]
    hit = [f"{z} {100 * f:.0f} %" for z, f in fracs if math.isfinite(f) and f > 0]
    summary = (
        "A supply-air limit was active in " + ", ".join(hit) + " of the steps."
        if hit
        else "No zone reached a supply-air limit."
    )
    lim_txt = "" if limits else " (limits not drawn: no usable scenario.toml)"
    return (
        "Supply-air temperature Tu per zone (held over each step), with its limits (dashed)"
        f"{lim_txt}; shaded spans are steps where Tu sat at its min (blue) or max (red), triangles "
        f"mark where it got there. {summary}" + _decimation_note(run)
    )


def plot_v_limits(run: RunData, path: Path) -> str | None:
    v_min, v_max = run.num["v_min"], run.num["v_max"]
    zis = [
        zi
        for zi in range(len(run.zones))
        if np.isfinite(v_min[:, zi]).any() or np.isfinite(v_max[:, zi]).any()
    ]
    if not zis:
        return None
    fig = _new_figure(10.0, 0.9 + 1.45 * len(zis))
    axes = fig.subplots(len(zis), 1, sharex=True, squeeze=False)[:, 0]
    for ax, zi in zip(axes, zis, strict=True):
        lo, hi, v = v_min[:, zi], v_max[:, zi], run.col("v", zi)
        idx = np.unique(np.concatenate([_decimate_idx(lo), _decimate_idx(hi)]))
        x = np.append(run.t_h[idx], run.t_end_h)
        ax.fill_between(
            x,
            np.append(lo[idx], lo[idx][-1]),
            np.append(hi[idx], hi[idx][-1]),
            step="post",
            color=_C_BAND,
            alpha=0.6,
            lw=0,
        )
        for arr in (lo, hi):
            xa, ya = _xy(run.t_h, arr, t_end_h=run.t_end_h)
            ax.plot(xa, ya, color="#4a7fb5", lw=0.8, drawstyle="steps-post")
        xv, yv = _xy(run.t_h, v, t_end_h=run.t_end_h)
        ax.plot(xv, yv, color="#111111", lw=1.3, drawstyle="steps-post")
        ax.set_ylabel("v [°C]")
        ax.grid(alpha=0.3)
        ax.yaxis.set_major_locator(MaxNLocator(nbins=4))
        _zone_label(ax, run.zones[zi])
    handles = [
        Line2D([], [], color="#111111", lw=1.3, label="virtual input v"),
        Patch(color=_C_BAND, alpha=0.6, label="admissible band [v_min, v_max]"),
    ]
    _top_legend(fig, handles, "Virtual input v and its moving limits (paper Fig. 7)")
    _finish_time_axis(axes[-1], run)
    _save(fig, path)
    skipped = [z for zi, z in enumerate(run.zones) if zi not in zis]
    extra = f" Zones without v-limits (not shown): {', '.join(skipped)}." if skipped else ""
    return (
        "The decoupled controller's virtual input v (black) inside the band that the supply-air limits "
        "impose on it once the neighbours' predicted temperatures are compensated (eq. 4). The band "
        "moves with the neighbours; where v touches an edge the real supply air is at its limit."
        + extra
        + _decimation_note(run)
    )


def _bucket_max(codes: np.ndarray, max_cols: int) -> tuple[np.ndarray, int]:
    """(n, nz) int codes → (n_cols, nz) bucket maxima, and the bucket size in steps."""
    n = codes.shape[0]
    size = max(1, math.ceil(n / max_cols))
    n_cols = math.ceil(n / size)
    pad = n_cols * size - n
    padded = np.concatenate([codes, np.repeat(codes[-1:], pad, axis=0)]) if pad else codes
    return padded.reshape(n_cols, size, codes.shape[1]).max(axis=1), size


def _raster(ax: Any, run: RunData, codes: np.ndarray, colours: Sequence[str]) -> None:
    """Categorical (n, nz) codes as one row per zone (zone 0 on top)."""
    cols, size = _bucket_max(codes, _MAX_COLUMNS)
    n_cat = len(colours)
    cmap = ListedColormap(list(colours))
    norm = BoundaryNorm(np.arange(-0.5, n_cat + 0.5), n_cat)
    t1 = cols.shape[0] * size * run.dt_s / 3600.0
    ax.imshow(
        cols.T,
        aspect="auto",
        interpolation="nearest",
        cmap=cmap,
        norm=norm,
        extent=(0.0, t1, len(run.zones) - 0.5, -0.5),
    )
    for i in range(1, len(run.zones)):
        ax.axhline(i - 0.5, color="white", lw=1.5)
    ax.set_yticks(range(len(run.zones)), run.zones, fontsize=8)
    ax.set_ylim(len(run.zones) - 0.5, -0.5)


def _mode_codes(run: RunData) -> tuple[np.ndarray, list[str], list[str]]:
    modes = run.text["mode"]
    present = set(np.unique(modes).tolist())
    known = [m for m in _MODE_COLOURS if m in present and m != "failsafe"]
    other = sorted(present - set(_MODE_COLOURS))
    order = known + other + (["failsafe"] if "failsafe" in present else [])
    colours = [
        _MODE_COLOURS.get(m, _OTHER_MODE_COLOURS[i % len(_OTHER_MODE_COLOURS)]) for i, m in enumerate(order)
    ]
    lookup = {m: i for i, m in enumerate(order)}
    codes = np.vectorize(lookup.__getitem__, otypes=[np.int64])(modes)
    return codes, order, colours


def _active_codes(run: RunData) -> np.ndarray:
    a = run.num["active"]
    a_int = np.where(np.isfinite(a), a, 0).astype(np.int64)
    codes = np.zeros(a_int.shape, dtype=np.int64)
    for code, bits in ((1, 16), (2, 8), (3, 4), (4, 1), (5, 2)):
        codes = np.where((a_int & bits) != 0, code, codes)
    return codes


def plot_modes(run: RunData, path: Path) -> str:
    nz = len(run.zones)
    row_h = 0.28 * nz + 0.5
    fig = _new_figure(10.0, 2 * row_h + 2.4)
    axes = fig.subplots(3, 1, sharex=True, height_ratios=[row_h, row_h, 2.0])
    ax_mode, ax_act, ax_shift = axes

    codes, order, colours = _mode_codes(run)
    _raster(ax_mode, run, codes, colours)
    ax_mode.set_title("Controller mode per zone", fontsize=10, loc="left")
    handles: list[Any] = [Patch(color=c, label=m or "(none)") for m, c in zip(order, colours, strict=True)]
    for field_name, marker, colour, label in (
        ("stale", "|", "#111111", "stale neighbour plan"),
        ("failsafe", "x", "#c44e52", "failsafe"),
    ):
        arr = run.num[field_name]
        shown = False
        for zi in range(nz):
            idx = _thin(np.flatnonzero(np.nan_to_num(arr[:, zi]) > 0))
            if idx.size:
                ax_mode.plot(
                    run.t_h[idx] + 0.5 * run.dt_s / 3600.0,
                    np.full(idx.size, zi),
                    ls="none",
                    marker=marker,
                    ms=6,
                    mew=1.2,
                    color=colour,
                )
                shown = True
        if shown:
            handles.append(Line2D([], [], ls="none", marker=marker, color=colour, label=label))
    ax_mode.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)

    act = _active_codes(run)
    _raster(ax_act, run, act, [c for _, c in _ACTIVE_CATS])
    ax_act.set_title("Active constraints", fontsize=10, loc="left")
    present = set(np.unique(act).tolist())
    ax_act.legend(
        handles=[Patch(color=c, label=lab) for i, (lab, c) in enumerate(_ACTIVE_CATS) if i in present],
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=8,
        frameon=False,
    )

    shift = run.num["shift"]
    for zi, zone in enumerate(run.zones):
        x, y = _xy(run.t_h, shift[:, zi], t_end_h=run.t_end_h)
        ax_shift.plot(x, y, lw=1.1, drawstyle="steps-post", label=zone, color=f"C{zi % 10}")
    ax_shift.set_ylabel("shift [steps]")
    ax_shift.yaxis.set_major_locator(MaxNLocator(integer=True, nbins=5))
    ax_shift.grid(alpha=0.3)
    ax_shift.set_title("Occupancy reference shift (eq. 15)", fontsize=10, loc="left")
    ax_shift.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    s_max = _finite_range(shift)
    ax_shift.set_ylim(-0.5, max(1.0, s_max[1] if s_max else 1.0) + 0.5)
    if s_max is None or s_max[1] <= 0:
        ax_shift.text(
            0.5,
            0.7,
            "no reference shift used",
            transform=ax_shift.transAxes,
            ha="center",
            va="center",
            color="#555555",
            bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "#cccccc"},
        )
    _finish_time_axis(ax_shift, run)
    _save(fig, path)

    frac = {m: float(np.mean(codes == i)) for i, m in enumerate(order)}
    mix = ", ".join(f"{m or '(none)'} {100 * f:.1f} %" for m, f in frac.items())
    n_stale = int(np.sum(np.nan_to_num(run.num["stale"]) > 0))
    n_fail = int(np.sum(np.nan_to_num(run.num["failsafe"]) > 0))
    decim = ""
    if run.n > _MAX_COLUMNS:
        decim = " The rasters show the most severe mode/constraint of each bucket of steps."
    return (
        f"Controller mode per zone and step (share of zone-steps: {mix}); gpc-dist marks Λu = 0 "
        "(eq. 11) while a disturbance increment is predicted. Below: which constraint was active, and "
        f"the chosen occupancy shift. Zone-steps with a stale neighbour plan: {n_stale}, in "
        f"failsafe: {n_fail}.{decim}"
    )


def plot_predictions(run: RunData, path: Path) -> str | None:
    plans = run.plans
    if plans is None or plans["k"].shape[0] == 0:
        return None
    k_all = plans["k"].astype(np.int64)
    zone_all = plans["zone"].astype(str)
    pred = plans["t_pred_c"]
    cand = plans.get("t_pred_cand_c")
    shift = plans.get("shift")
    n_pred = pred.shape[1]
    zones = [z for z in run.zones if z in set(zone_all.tolist())]
    fig = _new_figure(10.0, 1.0 + 2.2 * len(zones))
    axes = fig.subplots(len(zones), 1, squeeze=False)[:, 0]
    dt_h = run.dt_s / 3600.0
    for ax, zone in zip(axes, zones, strict=True):
        zi = run.zones.index(zone)
        rows = np.flatnonzero(zone_all == zone)
        if rows.size > _MAX_PLANS_PER_ZONE:
            rows = rows[np.linspace(0, rows.size - 1, _MAX_PLANS_PER_ZONE).round().astype(int)]
        k_lo = max(0, int(k_all[rows].min()) - n_pred // 2)
        k_hi = min(run.n, int(k_all[rows].max()) + n_pred + 2)
        sl = slice(k_lo, k_hi)
        _shade_occupancy_window(ax, run, zi, k_lo, k_hi)
        ax.plot(run.t_h[sl], run.col("setpoint_c", zi)[sl], color=_C_OCC, lw=1.4, drawstyle="steps-post")
        ax.plot(run.t_h[sl], run.col("t_room_c", zi)[sl], color=_C_SET, lw=1.4)
        for j, r in enumerate(rows):
            colour = f"C{(j * 3) % 10}" if j else "C0"
            t_pred = (k_all[r] + 1 + np.arange(n_pred)) * dt_h
            if cand is not None:
                ax.plot(t_pred, cand[r], color=colour, lw=0.6, alpha=0.3)
            ax.plot(t_pred, pred[r], color=colour, lw=1.8, marker="o", ms=2.5)
            ax.axvline(k_all[r] * dt_h, color=colour, lw=0.8, ls=":")
            if shift is not None:
                ax.annotate(
                    f"k={k_all[r]}, shift {int(shift[r])}",
                    (k_all[r] * dt_h, 1.0),
                    xycoords=("data", "axes fraction"),
                    xytext=(2, -2),
                    textcoords="offset points",
                    fontsize=7,
                    color=colour,
                    va="top",
                )
        ax.set_xlim(k_lo * dt_h, k_hi * dt_h)
        ax.set_ylabel("[°C]")
        ax.set_xlabel("time [h]")
        ax.grid(alpha=0.3)
        _zone_label(ax, zone)
    handles = [
        Line2D([], [], color=_C_SET, lw=1.4, label="room temperature (actual)"),
        Line2D([], [], color=_C_OCC, lw=1.4, label="setpoint"),
        Line2D([], [], color="C0", lw=1.8, marker="o", ms=2.5, label="chosen prediction at k"),
    ]
    if cand is not None:
        handles.append(Line2D([], [], color="C0", lw=0.6, alpha=0.5, label="candidates (shifted references)"))
    _top_legend(fig, handles, "Predicted room temperature at selected steps (paper Fig. 5)")
    _save(fig, path)
    return (
        "Predicted room temperature over the horizon at selected steps k (dotted lines mark k): the "
        "bold line is the applied plan, thin lines the candidate predictions for the shifted "
        "references of the occupancy search (eq. 15). The chosen plan should reach the setpoint just "
        "as occupancy (green span) starts."
    )


def _shade_occupancy_window(ax: Any, run: RunData, zi: int, k_lo: int, k_hi: int) -> None:
    occ = np.nan_to_num(run.col("occupancy", zi)[k_lo:k_hi]) > 0
    t_edges = np.append(run.t_h, run.t_end_h)[k_lo : k_hi + 1]
    spans = [(t_edges[i], t_edges[min(j, t_edges.size - 1)] - t_edges[i]) for i, j in _runs(occ)]
    if spans:
        ax.broken_barh(
            spans, (0, 1), transform=ax.get_xaxis_transform(), facecolors=_C_OCC, alpha=0.12, zorder=0
        )


# ------------------------------------------------------------------------------------------ comparison


def plot_kpi_bars(results: Mapping[str, Mapping[str, Any]], path: Path) -> None:
    names = list(results)
    fig = _new_figure(11.0, 6.2)
    axes = fig.subplots(2, 3).ravel()
    colours = [f"C{i % 10}" for i in range(len(names))]
    x = np.arange(len(names))
    for ax, (key, label) in zip(axes, _BAR_KPIS, strict=True):
        vals = []
        for n in names:
            v = (results[n].get("total", {}) or {}).get(key)
            vals.append(float(v) if isinstance(v, int | float) and math.isfinite(v) else math.nan)
        arr = np.array(vals)
        bars = ax.bar(x, np.nan_to_num(arr), color=colours, width=0.7)
        top = float(np.nanmax(np.abs(arr))) if np.isfinite(arr).any() else 1.0
        for b, v in zip(bars, vals, strict=True):
            text = "n/a" if math.isnan(v) else f"{v:.3g}"
            ax.annotate(
                text,
                (b.get_x() + b.get_width() / 2, max(v, 0.0) if not math.isnan(v) else 0.0),
                xytext=(0, 2),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=8,
            )
        ax.set_ylim(0, 1.18 * top if top > 0 else 1.0)
        ax.set_title(label, fontsize=10)
        ax.set_xticks(
            x, names, rotation=20 if len(names) > 3 else 0, ha="right" if len(names) > 3 else "center"
        )
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
    fig.suptitle("Totals over all zones per controller", fontsize=11)
    _save(fig, path)


def plot_cmp_zone(runs: Mapping[str, RunData], zone: str, path: Path) -> None:
    fig = _new_figure(10.0, 5.2)
    ax_t, ax_u = fig.subplots(2, 1, sharex=True, height_ratios=[1.4, 1.0])
    ref = next(r for r in runs.values() if zone in r.zones)
    zi_ref = ref.zones.index(zone)
    _shade_occupancy(ax_t, ref, zi_ref)
    x, y = _xy(ref.t_h, ref.col("setpoint_c", zi_ref), t_end_h=ref.t_end_h)
    ax_t.plot(x, y, color=_C_SET, lw=1.0, ls="--", drawstyle="steps-post", label="setpoint")
    events_h = _event_times_h(ref)
    for i, (name, run) in enumerate(runs.items()):
        if zone not in run.zones:
            continue
        zi = run.zones.index(zone)
        colour = f"C{i % 10}"
        x, y = _xy(run.t_h, run.col("t_room_c", zi))
        ax_t.plot(x, y, color=colour, lw=1.3, label=name)
        x, y = _xy(run.t_h, run.col("t_supply_c", zi), t_end_h=run.t_end_h)
        ax_u.plot(x, y, color=colour, lw=1.1, drawstyle="steps-post", label=name)
    for ax in (ax_t, ax_u):
        _mark_events(ax, events_h)
        ax.grid(alpha=0.3)
    zone_runs = [(r, r.zones.index(zone)) for r in runs.values() if zone in r.zones]
    _y_span(
        ax_t, *[r.col("t_room_c", zi) for r, zi in zone_runs], ref.col("setpoint_c", zi_ref), min_span=0.2
    )
    tu_all = [r.col("t_supply_c", zi) for r, zi in zone_runs]
    _y_span(ax_u, *tu_all, min_span=1.0)
    lim = supply_limits(ref).get(zone)
    tu_rng = _finite_range(*tu_all)
    if lim is not None and tu_rng is not None:
        for v in lim:  # only the limits the supply air came near (within 1 K), else they squash the plot
            if tu_rng[0] - 1.0 <= v <= tu_rng[1] + 1.0:
                ax_u.axhline(v, color=_C_LIMIT, lw=0.9, ls="--", alpha=0.8, label="Tu limit")
    ax_t.set_ylabel("room temperature [°C]")
    ax_u.set_ylabel("supply air [°C]")
    ax_t.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    ax_t.set_title(f"Zone {zone}: controllers compared", fontsize=10, loc="left")
    _finish_time_axis(ax_u, ref)
    _save(fig, path)
