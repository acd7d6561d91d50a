"""``zonempc identify``: an excitation experiment (or logged data), the ARX fits, the models file.

1. :func:`experiment_scenario`: the scenario with ``duration_s`` set to the experiment's days and an
   ``[excitation]`` table appended (any ``[models]``/``[excitation]`` it had removed), so any runtime
   runs it: ``simulate``'s in-process lockstep or ``run``'s processes over Zenoh.
2. :class:`Trend`: what the fit needs of a run or of a building's trend export (time, room and
   supply-air temperatures per zone, outdoor temperature, optionally gains), on the scenario's step grid
   (:func:`trend_from_csv` checks a CSV and reports bad data in one line naming the column or rows).
3. :func:`identify`: per zone, :func:`orchestrator.arx.select_order` on the training days (all but the
   last ``validate_days``), the chosen order's model, and the figures of the fit.
4. :func:`models_file_text`: the scenario text with the ``[models]`` tables appended (the original
   ``duration_s`` kept), what ``--out`` writes.

Shapes: per-zone signals are ``(n, n_zones)`` in scenario order, building-wide ones ``(n,)``.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from building.errors import ScenarioError
from building.scenario import Scenario, parse_scenario
from building.scenario.experiment import Excitation, excitation_toml
from building.scenario.zone_model import ZoneModel, models_toml, parse_models
from orchestrator.arx import FitError, Selection, ZoneData, select_order

__all__ = [
    "DataError",
    "FitError",
    "IdentResult",
    "Trend",
    "apply_models",
    "experiment_scenario",
    "identify",
    "identify_in_process",
    "model_summary",
    "models_file_text",
    "physical_zone_model",
    "step_response",
    "strip_tables",
    "trend_from_csv",
    "trend_from_recorder",
    "with_models",
    "with_order",
    "with_scheduled_gains",
]

GRID_TOL = 1e-3  # a sample time within this fraction of dt_s of the grid is on it
MIN_VALIDATE_S = 3600.0


class DataError(ValueError):
    """Bad identification data; the message is one line naming the file, the column, the rows."""


_TABLE_RE = re.compile(r"^\s*\[\s*(models|excitation)\s*(\.|\])")
_HEADER_RE = re.compile(r"^\s*\[")


def strip_tables(text: str) -> str:
    """``text`` without its ``[models…]`` and ``[excitation]`` tables (a scenario to append them to)."""
    out: list[str] = []
    skipping = False
    for line in text.splitlines(keepends=True):
        if _HEADER_RE.match(line):
            skipping = bool(_TABLE_RE.match(line))
        if not skipping:
            out.append(line)
    return "".join(out).rstrip("\n") + "\n"


def _set_duration(text: str, duration_s: float, source: str) -> str:
    """``text`` with ``[scenario] duration_s`` set to ``duration_s``."""
    lines = text.splitlines(keepends=True)
    in_scn = False
    for i, line in enumerate(lines):
        if _HEADER_RE.match(line):
            in_scn = re.match(r"^\s*\[\s*scenario\s*\]", line) is not None
        elif in_scn and re.match(r"^\s*duration_s\s*=", line):
            lines[i] = f"duration_s = {float(duration_s)!r}\n"
            return "".join(lines)
    raise ScenarioError(f"{source}: scenario.duration_s: not found as a line 'duration_s = …' of [scenario]")


def experiment_scenario(scn: Scenario, days: float, excitation: Excitation) -> Scenario:
    """``scn`` running the experiment for ``days`` days (module docstring, step 1)."""
    if not days > 0:
        raise ScenarioError(f"{scn.source}: --days must be > 0, got {days}")
    text = _set_duration(strip_tables(scn.text), days * 86400.0, scn.source)
    text += "\n# the identification experiment (zonempc identify)\n" + excitation_toml(excitation)
    return parse_scenario(text, _derived_source(scn.source, "identify-experiment"))


def models_file_text(scn: Scenario, models: Sequence[ZoneModel], comments: Mapping[str, str]) -> str:
    """The scenario (without experiment) plus its identified ``[models]`` (module docstring, step 4)."""
    head = strip_tables(scn.text)
    return (
        head
        + "\n# identified zone models (zonempc identify); docs/scenario-format.md\n"
        + models_toml(models, comments)
    )


def apply_models(scn: Scenario, models_path: Path) -> Scenario:
    """``scn`` with the ``[models]`` of ``models_path`` (a file ``identify`` wrote, or one with only a
    ``[models]`` table); the result's text carries them, so every process of a run sees them."""
    import tomllib

    try:
        data = tomllib.loads(models_path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(f"{models_path}: cannot read: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{models_path}: invalid TOML: {exc}") from exc
    if "models" not in data:
        raise ScenarioError(f"{models_path}: no [models] table (write one with `zonempc identify`)")
    nbs = {z: scn.neighbours(z) for z in scn.zone_names}
    models = parse_models(str(models_path), data["models"], scn.zone_names, scn.dt_s, nbs)
    text = (
        strip_tables(scn.text) + f"\n# identified zone models from {models_path.name}\n" + models_toml(models)
    )
    return parse_scenario(text, _derived_source(scn.source, "with-models"))


def _derived_source(source: str, what: str) -> str:
    """The source of a scenario derived from ``source``: never ``builtin:NAME``, which a run would load
    by name (orchestrator/launch.py) instead of the derived text; a file path is kept (weather files
    resolve relative to it, and a run, seeing a text other than the file's, uses the text)."""
    return source.replace("builtin:", f"{what}:", 1) if source.startswith("builtin:") else source


# ------------------------------------------------------------------------------------------------ data


@dataclass(frozen=True)
class Trend:
    """Measured signals on the step grid; NaN marks a missing sample (a gap).

    Attributes
    ----------
    zones : tuple of str
    dt_s : float
    t_s : (n,)              sample times (k · dt_s from the first)
    t_out_c : (n,)
    t_room_c : (n, nz)
    t_supply_c : (n, nz)
    gains_w : (n, nz) or None   scheduled gains, if known
    """

    zones: tuple[str, ...]
    dt_s: float
    t_s: np.ndarray
    t_out_c: np.ndarray
    t_room_c: np.ndarray
    t_supply_c: np.ndarray
    gains_w: np.ndarray | None = None

    @property
    def n(self) -> int:
        return int(self.t_s.size)


def with_scheduled_gains(trend: Trend, scn: Scenario) -> Trend:
    """``trend`` with ``gains_w`` from the scenario's schedules at its sample times (``gains_w`` profile
    + ``occupant_gain_w`` × ``occupancy``, t_s = 0 being the scenario's Monday 00:00), unless it has them."""
    if trend.gains_w is not None:
        return trend
    cols = [
        z.gains_w.sample(trend.t_s) + z.occupant_gain_w * z.occupancy.sample(trend.t_s) for z in scn.zones
    ]
    return dataclasses.replace(trend, gains_w=np.stack(cols, axis=1))


def trend_from_recorder(
    zones: Sequence[str],
    dt_s: float,
    t_out_c: np.ndarray,
    t_room_c: np.ndarray,
    t_supply_c: np.ndarray,
    gains_w: np.ndarray | None,
) -> Trend:
    """A Trend from a run's recorded arrays (rows = steps)."""
    n = t_room_c.shape[0]
    return Trend(tuple(zones), dt_s, np.arange(n) * dt_s, t_out_c, t_room_c, t_supply_c, gains_w)


def _rows(idx: np.ndarray) -> str:
    """'rows 12, 13, 40–52' of 0-based data rows (1 = the first line after the header → file line 2)."""
    lines = idx + 2
    parts: list[str] = []
    start = prev = int(lines[0])
    for x in [*map(int, lines[1:]), None]:
        if x is not None and x == prev + 1:
            prev = x
            continue
        parts.append(f"{start}" if start == prev else f"{start}-{prev}")
        if len(parts) >= 4 and x is not None:
            parts.append("…")
            break
        if x is not None:
            start = prev = x
    return ("line " if len(idx) == 1 else "lines ") + ", ".join(parts)


def trend_from_csv(path: Path, scn: Scenario) -> Trend:
    """Read a building's trend export (or a run's timeseries.csv) for the zones of ``scn``.

    Columns: ``t_s`` (seconds), ``t_out_c``, and per zone ``<zone>.t_room_c``, ``<zone>.t_supply_c``;
    optional ``<zone>.gains_w``; others are ignored. Rows are sorted by time; a time step that is a
    multiple of the scenario's ``dt_s`` leaves a gap (missing samples, never fitted across), any other
    step is refused. Raises DataError (one line) for a missing column, a non-number, an empty or NaN
    cell (naming the column and the lines), irregular times, or too few rows.
    """
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = list(reader)
    except OSError as exc:
        raise DataError(f"{path}: cannot read: {exc}") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: not a CSV text file: {exc}") from exc
    if not header:
        raise DataError(f"{path}: empty file (need a header line)")
    header = [h.strip() for h in header]
    col = {h: i for i, h in enumerate(header)}
    need = ["t_s", "t_out_c"] + [f"{z}.{f}" for z in scn.zone_names for f in ("t_room_c", "t_supply_c")]
    for name in need:
        if name not in col:
            raise DataError(
                f"{path}: missing column {name!r} (need t_s, t_out_c and <zone>.t_room_c, <zone>.t_supply_c"
                f" for every zone of {scn.name}: {', '.join(scn.zone_names)})"
            )
    gains_cols = [f"{z}.gains_w" for z in scn.zone_names]
    has_gains = all(g in col for g in gains_cols)
    use = need + (gains_cols if has_gains else [])
    rows = [r for r in rows if any(c.strip() for c in r)]
    if len(rows) < 2:
        raise DataError(f"{path}: too few samples: {len(rows)} data rows")
    vals = np.full((len(rows), len(use)), np.nan)
    for j, name in enumerate(use):
        c = col[name]
        bad: list[int] = []
        for i, r in enumerate(rows):
            cell = r[c].strip() if c < len(r) else ""
            try:
                vals[i, j] = float(cell)
            except ValueError:
                if cell:
                    raise DataError(
                        f"{path}: line {i + 2}: column {name!r}: not a number: {cell!r}"
                    ) from None
            if not math.isfinite(vals[i, j]):
                bad.append(i)
        if bad:
            raise DataError(
                f"{path}: column {name!r}: {len(bad)} empty or NaN cells ({_rows(np.array(bad))});"
                " leave such rows out (the gap is then handled) or fill them"
            )
    t = vals[:, 0]
    order = np.argsort(t, kind="stable")
    vals, t = vals[order], t[order]
    dt = scn.dt_s
    rel = (t - t[0]) / dt
    grid = np.rint(rel)
    off = np.abs(rel - grid) > GRID_TOL
    if np.any(off):
        raise DataError(
            f"{path}: column 't_s': {int(off.sum())} sample times off the {dt:g} s grid of {scn.name}"
            f" ({_rows(order[np.flatnonzero(off)])}): irregular samples;"
            " resample the data to the scenario's step"
        )
    k = grid.astype(int)
    if np.any(np.diff(k) == 0):
        dup = np.flatnonzero(np.diff(k) == 0)
        raise DataError(f"{path}: column 't_s': duplicate sample times ({_rows(order[dup + 1])})")
    n = int(k[-1]) + 1
    nz = len(scn.zone_names)

    def place(j0: int, width: int) -> np.ndarray:
        out = np.full((n, width), np.nan)
        out[k] = vals[:, j0 : j0 + width]
        return out

    per_zone = place(2, 2 * nz).reshape(n, nz, 2)
    return Trend(
        zones=scn.zone_names,
        dt_s=dt,
        t_s=t[0] + np.arange(n) * dt,
        t_out_c=place(1, 1)[:, 0],
        t_room_c=per_zone[:, :, 0].copy(),
        t_supply_c=per_zone[:, :, 1].copy(),
        gains_w=place(2 + 2 * nz, nz) if has_gains else None,
    )


# ------------------------------------------------------------------------------------------------- fit


@dataclass(frozen=True)
class IdentResult:
    """The fits of every zone (scenario order) and the data they came from."""

    trend: Trend
    train: np.ndarray  # (n,) bool
    validate: np.ndarray  # (n,) bool
    selections: tuple[Selection, ...]
    data: tuple[ZoneData, ...]
    notes: tuple[str, ...]  # what was left out and why (constant disturbances)

    @property
    def models(self) -> tuple[ZoneModel, ...]:
        return tuple(s.chosen.model for s in self.selections)


def _varies(x: np.ndarray) -> bool:
    v = x[np.isfinite(x)]
    return v.size > 0 and float(np.ptp(v)) > 1e-9 * (1.0 + float(np.max(np.abs(v))))


def identify(
    scn: Scenario,
    trend: Trend,
    *,
    validate_days: float | None = None,
    orders: Sequence[int] = (1, 2, 3),
    use_gains: bool = True,
) -> IdentResult:
    """Fit every zone of ``scn`` on ``trend`` (module docstring, step 3).

    The last ``validate_days`` (default: a quarter of the span, at least an hour) are held out for the
    order selection; the rest is fitted. A disturbance constant over the data (outdoor temperature, or
    gains) is left out (no term: its effect is in the offset), and said so in ``notes``. Raises FitError
    (one line) when a zone cannot be identified, DataError when the split leaves nothing to fit.
    """
    span_s = trend.n * trend.dt_s
    val_s = span_s / 4 if validate_days is None else validate_days * 86400.0
    val_s = max(val_s, MIN_VALIDATE_S)
    if val_s >= span_s:
        raise DataError(
            f"too few samples: {trend.n} steps ({span_s / 86400:.3g} days) cannot hold out"
            f" {val_s / 86400:.3g} days for validation and still fit"
        )
    validate = trend.t_s - trend.t_s[0] >= span_s - val_s
    train = ~validate
    notes: list[str] = []
    w_out = _varies(trend.t_out_c)
    if not w_out:
        notes.append(
            "t_out_c is constant over the data: no outdoor term identified (its effect is in the offset)"
        )
    sels: list[Selection] = []
    datas: list[ZoneData] = []
    for i, z in enumerate(scn.zone_names):
        w: dict[str, np.ndarray] = {}
        if w_out:
            w["t_out_c"] = trend.t_out_c
        if use_gains and trend.gains_w is not None:
            if _varies(trend.gains_w[:, i]):
                w["gains_w"] = trend.gains_w[:, i]
            elif np.any(trend.gains_w[:, i] != 0):
                notes.append(f"{z}: gains_w constant over the data: no gains term (in the offset)")
        nb = {n: trend.t_room_c[:, scn.zone_index(n)] for n in scn.neighbours(z)}
        d = ZoneData(z, scn.dt_s, trend.t_room_c[:, i], trend.t_supply_c[:, i], w, nb)
        n_pred = scn.zones[i].controller.n_pred
        sels.append(select_order(d, train, validate, n_pred=n_pred, orders=orders))
        datas.append(d)
    return IdentResult(trend, train, validate, tuple(sels), tuple(datas), tuple(notes))


def step_response(m: ZoneModel, n_steps: int) -> np.ndarray:
    """y(1 … n_steps) (n_steps,) of ``m`` after a unit step of the supply air at k = 0, from rest."""
    y = np.zeros(n_steps + m.na + 1)
    u = np.ones(n_steps + 1)
    off = m.na
    for k in range(1, n_steps + 1):
        acc = -sum(m.a[i] * y[off + k - i] for i in range(1, m.na + 1))
        acc += sum(b * u[k - 1 - m.nk - i] for i, b in enumerate(m.b) if k - 1 - m.nk - i >= 0)
        y[off + k] = acc
    return y[off + 1 :]


def model_summary(m: ZoneModel) -> dict[str, float | list[float]]:
    """Gain and time constants of ``m`` (real poles p: τ = −dt/ln p) for the report."""
    taus = []
    for p in m.poles():
        if abs(p.imag) < 1e-9 and 0 < p.real < 1:
            taus.append(-m.dt_s / math.log(p.real))
    return {"dc_gain": m.dc_gain(), "time_constants_s": sorted(taus)}


# ------------------------------------------------------------------------- the true model, same form


def _zoh_foh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Φ, Γ0 = ∫ e^{A(dt−s)} b ds and Γ1 = ∫ e^{A(dt−s)} b s/dt ds (b (ns, m)) from one matrix exponential."""
    from scipy.linalg import expm

    ns, m = b.shape
    big = np.zeros((ns + 2 * m, ns + 2 * m))
    big[:ns, :ns] = a
    big[:ns, ns : ns + m] = b
    big[ns : ns + m, ns + m :] = np.eye(m) / dt_s
    e = expm(big * dt_s)
    return e[:ns, :ns], e[:ns, ns : ns + m], e[:ns, ns + m :]


def physical_zone_model(scn: Scenario, zone: str) -> ZoneModel:
    """The zone's own physics (air, and its mass node if it has one) in the form of an identified model:
    the reference "true model" of the same order (1 without mass, 2 with).

    Method: exact ZOH of the zone's 1- or 2-state model with the supply air, the outdoor temperature,
    the gains and the fixed-temperature spaces held over the step, and the neighbours' temperatures
    taken linear inside the step (first-order hold, as the physical decoupler assumes); then the
    transfer-function (ARX) form, A = det(I − Φ q⁻¹) and each input's numerator
    c adj(qI − Φ) g = det(qI − Φ + g c) − det(qI − Φ). Exact for a single zone; for a building it
    differs from the plant only by the neighbours' trajectory inside a step (FOH).
    """
    from building.scenario.thermal import network_from_scenario

    net = network_from_scenario(scn)
    i = scn.zone_index(zone)
    nbs = scn.neighbours(zone)
    c_a = float(net.c_j_per_k[i])
    g_am = float(net.g_air_mass_w_per_k[i])
    has_mass = net.c_mass_j_per_k[i] > 0
    ns = 2 if has_mass else 1
    g_nb = np.array([net.g_wall_w_per_k[i, scn.zone_index(n)] for n in nbs])
    loss = net.g_flow_w_per_k[i] + net.g_facade_w_per_k[i] + net.g_boundary_w_per_k[i] + g_nb.sum() + g_am
    a = np.zeros((ns, ns))
    a[0, 0] = -loss / c_a
    inputs = np.zeros((ns, 4 + len(nbs)))  # Tu, T0, gains [W], constant 1, neighbours …
    inputs[0, 0] = net.g_flow_w_per_k[i] / c_a
    inputs[0, 1] = net.g_facade_w_per_k[i] / c_a
    inputs[0, 2] = 1.0 / c_a
    inputs[0, 3] = net.q_boundary_w[i] / c_a
    inputs[0, 4:] = g_nb / c_a
    if has_mass:
        c_m, g_mo = float(net.c_mass_j_per_k[i]), float(net.g_mass_out_w_per_k[i])
        a[0, 1] = g_am / c_a
        a[1, 0] = g_am / c_m
        a[1, 1] = -(g_am + g_mo) / c_m
        inputs[1, 1] = g_mo / c_m
    phi, g0, g1 = _zoh_foh(a, inputs, scn.dt_s)
    c = np.zeros((1, ns))
    c[0, 0] = 1.0
    a_poly = np.poly(phi)

    def num(g: np.ndarray) -> np.ndarray:  # [n1 … n_ns] of the numerator in q⁻¹
        out: np.ndarray = (np.poly(phi - g[:, None] @ c) - a_poly)[1:]
        return out

    coupling = {}
    for j, n in enumerate(nbs):  # (Γ0 − Γ1) y_j(k) + Γ1 y_j(k+1) in x(k+1)
        held, ramp = num(g0[:, 4 + j] - g1[:, 4 + j]), num(g1[:, 4 + j])
        cj = np.zeros(ns + 1)
        cj[:ns] += ramp
        cj[1:] += held
        coupling[n] = cj
    d = {"t_out_c": num(g0[:, 1]), "gains_w": num(g0[:, 2])}
    from building.scenario.zone_model import model_from_arrays

    return model_from_arrays(
        zone, scn.dt_s, a_poly, num(g0[:, 0]), d=d, coupling=coupling, offset_c=float(num(g0[:, 3]).sum())
    )


def identify_in_process(
    scn: Scenario, days: float, excitation: Excitation, *, validate_days: float | None = None
) -> IdentResult:
    """The experiment in process (``simulate``'s lockstep) and the fit: ``identify --in-process``
    without the files (benchmarks and tests)."""
    from building.scenario.series import compile_series
    from orchestrator.simulate import simulate

    exp = experiment_scenario(scn, days, excitation)
    rec = simulate(exp).recorder
    gains = np.array(compile_series(exp).gains_w[: exp.n_steps])
    trend = trend_from_recorder(
        exp.zone_names, exp.dt_s, rec.t_out_c, rec.num["t_room_c"], rec.num["t_supply_c"], gains
    )
    return identify(scn, trend, validate_days=validate_days)


def with_order(res: IdentResult, order: int) -> IdentResult:
    """``res`` with every zone's fit of ``order`` as the chosen one (``identify --order``)."""
    sels = []
    for s in res.selections:
        fit = next((f for f in s.fits if f.order == order), None)
        if fit is None:
            raise DataError(f"--order {order}: zone {s.zone} has no fit of that order")
        sels.append(dataclasses.replace(s, chosen=fit))
    return dataclasses.replace(res, selections=tuple(sels))


def with_models(scn: Scenario, models: Sequence[ZoneModel]) -> Scenario:
    """``scn`` with ``models`` as its ``[models]`` (text and all)."""
    return parse_scenario(
        strip_tables(scn.text) + "\n" + models_toml(models), _derived_source(scn.source, "with-models")
    )
