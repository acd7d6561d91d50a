"""Identified (discrete) zone models carried by a scenario: the ``[models.<zone>]`` tables.

A zone may carry a discrete model for its controller instead of the one its physical parameters imply
(``zonempc identify`` writes them; docs/scenario-format.md, "Identified models"; docs/model.md,
"Identified models"). The plant always stays the physical one. Convention (the ZOH one of
``zone_controller/carima.py``, with the neighbours' temperatures as coupling inputs):

    A(q⁻¹) y(k) = B(q⁻¹) u(k−1−nk) + Σ_m D_m(q⁻¹) w_m(k−1) + Σ_j C_j(q⁻¹) y_j(k) + offset_c

``a = [1, a1, …, a_na]``, ``b = [b0, …]`` (on u(k−1−nk), u(k−2−nk), …), ``d[m] = [d0, …]`` (on
w_m(k−1), w_m(k−2), …), ``coupling[j] = [c0, c1, …]`` on y_j(k), y_j(k−1), … (lag 0: the neighbour's
temperature at the same instant; a controller takes it from the neighbour's published prediction).
The measured disturbances ``w_m`` are named: ``t_out_c`` (outdoor temperature [°C]) and ``gains_w``
(the scheduled gains ``occupant_gain_w · occupancy`` [W]).

The tables are parsed against the scenario they belong to (:func:`parse_models`): zone names, the
step, neighbours and stability are checked with one-line errors naming the file and the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from building.errors import ScenarioError

__all__ = [
    "DISTURBANCES",
    "MODEL_KEYS",
    "ORDER_MAX",
    "ZoneModel",
    "decoupling_problem",
    "model_from_arrays",
    "model_problem",
    "models_toml",
    "parse_models",
]

DISTURBANCES = ("t_out_c", "gains_w")  # the measured disturbances a model may name
ORDER_MAX = 10  # entries of a, b, any d or coupling polynomial (identify fits orders 1-3)
NK_MAX = 50  # input delay [steps]
COEF_MAX = 1e6  # magnitude of any coefficient
MODEL_KEYS = ("dt_s", "a", "b", "nk", "d", "coupling", "offset_c")


@dataclass(frozen=True, slots=True)
class ZoneModel:
    """One zone's discrete model (module docstring). Polynomials are tuples of floats."""

    zone: str
    dt_s: float
    a: tuple[float, ...]  # monic: a[0] = 1
    b: tuple[float, ...]
    nk: int = 0
    d: tuple[tuple[str, tuple[float, ...]], ...] = ()  # (disturbance name, coefficients), DISTURBANCES order
    coupling: tuple[tuple[str, tuple[float, ...]], ...] = ()  # (neighbour, coefficients), zone order
    offset_c: float = 0.0

    @property
    def na(self) -> int:
        return len(self.a) - 1

    def d_of(self, name: str) -> np.ndarray:
        """D of disturbance ``name`` (zeros(1) if the model has none)."""
        for n, c in self.d:
            if n == name:
                return np.array(c, dtype=float)
        return np.zeros(1)

    @property
    def neighbours(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.coupling)

    def coupling_of(self, zone: str) -> np.ndarray:
        for n, c in self.coupling:
            if n == zone:
                return np.array(c, dtype=float)
        return np.zeros(0)

    def dc_gain(self) -> float:
        """Steady-state gain from the supply air, B(1)/A(1) [K/K]."""
        return float(sum(self.b) / sum(self.a))

    def poles(self) -> np.ndarray:
        """Roots of z^na A(z⁻¹) (na,)."""
        return np.roots(self.a) if self.na else np.zeros(0)


def model_problem(m: ZoneModel) -> tuple[str, str] | None:
    """``(field, problem)`` for the first thing wrong with ``m`` on its own, or None."""
    polys: list[tuple[str, tuple[float, ...]]] = [("a", m.a), ("b", m.b)]
    polys += [(f"d.{n}", c) for n, c in m.d] + [(f"coupling.{n}", c) for n, c in m.coupling]
    for name, c in polys:
        if not 1 <= len(c) <= ORDER_MAX:
            return name, f"need 1 to {ORDER_MAX} coefficients, got {len(c)}"
        for x in c:
            if not math.isfinite(x) or abs(x) > COEF_MAX:
                return name, f"coefficients must be finite and within ±{COEF_MAX:g}, got {x!r}"
    if m.a[0] != 1.0:
        return "a", f"must be monic (a[0] = 1), got a[0] = {m.a[0]!r}"
    if not 0 <= m.nk <= NK_MAX:
        return "nk", f"need 0 <= nk <= {NK_MAX}, got {m.nk}"
    if not math.isfinite(m.offset_c) or abs(m.offset_c) > COEF_MAX:
        return "offset_c", f"must be finite and within ±{COEF_MAX:g}, got {m.offset_c!r}"
    rad = float(np.max(np.abs(m.poles()), initial=0.0))
    if rad >= 1.0:
        return "a", f"the model is not stable: a pole of modulus {rad:.4g} >= 1"
    if sum(m.a) <= 0.0 or abs(sum(m.b)) < 1e-9 * sum(m.a):
        return "b", f"no steady-state gain from the supply air: B(1)/A(1) = {sum(m.b) / sum(m.a):.3g}"
    return None


def decoupling_problem(m: ZoneModel) -> tuple[str, str] | None:
    """``(field, problem)`` if the generalised decoupling (docs/model.md) cannot use ``m``, else None:
    it solves B(q⁻¹) δ = −Σ_j C_j y_j for δ one step at a time, so it needs b0 ≠ 0, nk = 0 and the zeros
    of B inside the unit circle (else δ grows without bound)."""
    if m.nk != 0:
        return "nk", f"the decoupling needs nk = 0, got {m.nk} (set decoupling = false for this zone)"
    b = np.array(m.b)
    if abs(b[0]) <= 1e-9 * float(np.max(np.abs(b))):
        return "b", "the decoupling needs b[0] != 0 (set decoupling = false for this zone)"
    rad = float(np.max(np.abs(np.roots(b)), initial=0.0)) if b.size > 1 else 0.0
    if rad >= 1.0:
        return (
            "b",
            f"B has a zero of modulus {rad:.4g} >= 1: the decoupling would be unstable"
            " (set decoupling = false for this zone)",
        )
    return None


def _poly(source: str, where: str, v: object) -> tuple[float, ...]:
    if not isinstance(v, list) or not v:
        raise ScenarioError(f"{source}: {where}: expected a non-empty array of numbers")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise ScenarioError(f"{source}: {where}[{i}]: expected a number, got {x!r}")
        out.append(float(x))
    return tuple(out)


def _number(source: str, where: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise ScenarioError(f"{source}: {where}: expected a number, got {v!r}")
    return float(v)


def parse_models(
    source: str,
    data: object,
    zone_names: Sequence[str],
    dt_s: float,
    neighbours: Mapping[str, Sequence[str]],
    *,
    path: str = "models",
) -> tuple[ZoneModel, ...]:
    """Validate a ``[models]`` table (zone name → model table) against a scenario.

    ``neighbours`` maps each zone to the zones it shares a wall with: a coupling term must name one.
    Raises ScenarioError (one line: source, field, problem) on the first problem.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: {path}: expected a table of zone models, got {type(data).__name__}")
    out: list[ZoneModel] = []
    for zone, t in data.items():
        where = f"{path}.{zone}"
        if zone not in zone_names:
            raise ScenarioError(f"{source}: {where}: unknown zone {zone!r} (zones: {', '.join(zone_names)})")
        if not isinstance(t, dict):
            raise ScenarioError(f"{source}: {where}: expected a table, got {type(t).__name__}")
        for key in t:
            if key not in MODEL_KEYS:
                raise ScenarioError(
                    f"{source}: {where}.{key}: unknown key {key!r} (allowed: {', '.join(MODEL_KEYS)})"
                )
        for key in ("dt_s", "a", "b"):
            if key not in t:
                raise ScenarioError(f"{source}: {where}: missing required key {key!r}")
        m_dt = _number(source, f"{where}.dt_s", t["dt_s"])
        if abs(m_dt - dt_s) > 1e-9 * dt_s:
            raise ScenarioError(
                f"{source}: {where}.dt_s: the model's step {m_dt:g} s is not the scenario's dt_s {dt_s:g} s"
            )
        nk = t.get("nk", 0)
        if isinstance(nk, bool) or not isinstance(nk, int):
            raise ScenarioError(f"{source}: {where}.nk: expected an integer, got {nk!r}")
        d_t = t.get("d", {})
        c_t = t.get("coupling", {})
        for key, sub in (("d", d_t), ("coupling", c_t)):
            if not isinstance(sub, dict):
                raise ScenarioError(f"{source}: {where}.{key}: expected a table, got {type(sub).__name__}")
        d = []
        for name in d_t:
            if name not in DISTURBANCES:
                raise ScenarioError(
                    f"{source}: {where}.d.{name}: unknown disturbance {name!r}"
                    f" (measured disturbances: {', '.join(DISTURBANCES)})"
                )
        for name in DISTURBANCES:
            if name in d_t:
                d.append((name, _poly(source, f"{where}.d.{name}", d_t[name])))
        nbs = tuple(neighbours.get(zone, ()))
        for name in c_t:
            if name not in nbs:
                raise ScenarioError(
                    f"{source}: {where}.coupling.{name}: {name!r} is not a neighbour of {zone!r}"
                    f" (neighbours: {', '.join(nbs) or 'none'})"
                )
        coupling = tuple(
            (name, _poly(source, f"{where}.coupling.{name}", c_t[name])) for name in nbs if name in c_t
        )
        m = ZoneModel(
            zone=zone,
            dt_s=m_dt,
            a=_poly(source, f"{where}.a", t["a"]),
            b=_poly(source, f"{where}.b", t["b"]),
            nk=nk,
            d=tuple(d),
            coupling=coupling,
            offset_c=_number(source, f"{where}.offset_c", t.get("offset_c", 0.0)),
        )
        problem = model_problem(m)
        if problem is not None:
            raise ScenarioError(f"{source}: {where}.{problem[0]}: {problem[1]}")
        out.append(m)
    return tuple(out)


def _fmt(c: Sequence[float]) -> str:
    return "[" + ", ".join(repr(float(x)) for x in c) + "]"


def models_toml(models: Sequence[ZoneModel], comments: Mapping[str, str] | None = None) -> str:
    """The ``[models.<zone>]`` tables of ``models`` as TOML text (floats written exactly, repr)."""
    lines: list[str] = []
    for m in models:
        if comments and m.zone in comments:
            lines += [f"# {line}" for line in comments[m.zone].splitlines()]
        lines.append(f"[models.{m.zone}]")
        lines.append(f"dt_s = {float(m.dt_s)!r}")
        lines.append(f"a = {_fmt(m.a)}")
        lines.append(f"b = {_fmt(m.b)}")
        lines.append(f"nk = {int(m.nk)}")
        lines.append(f"offset_c = {float(m.offset_c)!r}")
        if m.d:
            lines.append("d = { " + ", ".join(f"{n} = {_fmt(c)}" for n, c in m.d) + " }")
        if m.coupling:
            lines.append("coupling = { " + ", ".join(f"{n} = {_fmt(c)}" for n, c in m.coupling) + " }")
        lines.append("")
    return "\n".join(lines)


def model_from_arrays(
    zone: str,
    dt_s: float,
    a: Any,
    b: Any,
    *,
    nk: int = 0,
    d: Mapping[str, Any] | None = None,
    coupling: Mapping[str, Any] | None = None,
    offset_c: float = 0.0,
) -> ZoneModel:
    """A ZoneModel from numpy arrays (the fit's output); the order of ``d`` follows DISTURBANCES."""
    d = d or {}
    return ZoneModel(
        zone=zone,
        dt_s=float(dt_s),
        a=tuple(float(x) for x in np.asarray(a, dtype=float)),
        b=tuple(float(x) for x in np.asarray(b, dtype=float)),
        nk=int(nk),
        d=tuple((n, tuple(float(x) for x in np.asarray(d[n], dtype=float))) for n in DISTURBANCES if n in d),
        coupling=tuple(
            (n, tuple(float(x) for x in np.asarray(c, dtype=float))) for n, c in (coupling or {}).items()
        ),
        offset_c=float(offset_c),
    )
