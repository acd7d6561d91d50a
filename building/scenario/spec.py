"""Scenario schema: dataclasses, the TOML parser with validation, and the built-in scenarios.

A scenario is one TOML file (format: ``docs/scenario-format.md``). :func:`parse_scenario` validates it
completely at this boundary; everything downstream may trust a :class:`Scenario`. Every problem raises
:class:`~building.errors.ScenarioError` naming the source, the field path (``zones[1].airflow_m3_per_h``,
0-based indices) and what is wrong.

A weather profile ``{ kind = "epw", file = ... }`` is read while parsing
(:mod:`building.scenario.weather`): ``file`` is looked up relative to the directory of ``source``
(unless ``source`` is ``builtin:NAME``), then among the built-in weather files of
``building/scenario/builtin/``; the profile keeps the file's hourly values.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import difflib
import importlib.util
import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from building.errors import ScenarioError
from building.scenario.experiment import Excitation, parse_excitation
from building.scenario.profiles import Calendar, Profile, calendar_problem, profile_problem
from building.scenario.weather import (
    EpwData,
    builtin_epw_names,
    dry_bulb_profile,
    read_builtin_epw,
    read_epw,
    start_problem,
)
from building.scenario.zone_model import ZoneModel, decoupling_problem, parse_models

__all__ = [
    "DEFAULT_SCENARIO",
    "Boundary",
    "ControllerSettings",
    "Facade",
    "Mass",
    "OutdoorStep",
    "Physics",
    "Profile",
    "Scenario",
    "Wall",
    "Window",
    "Zone",
    "builtin_names",
    "builtin_text",
    "controller_problem",
    "load_scenario",
    "parse_scenario",
]

DEFAULT_SCENARIO = "office-day"

NAME_RE = re.compile(r"[A-Za-z0-9_-]+")  # zone and scenario names become Zenoh key chunks
FORECASTS = ("perfect", "persistent")
ENGINES = ("model", "energyplus")  # [plant] engine: what integrates the building (plant_sim.engine)
ENERGYPLUS_MISSING = (
    "engine 'energyplus' needs EnergyPlus, which is not installed: pip install 'zonempc[energyplus]'"
)
CONTROLLER_KINDS = ("gpc", "pid")
HVAC_MODES = ("both", "heating", "cooling")

# Physical and size bounds (docs/scenario-format.md, "Bounds"): a scenario outside them is refused
# when it is loaded, with a one-line ScenarioError naming the field.
NUMBER_MAX = 1e12  # no number in a scenario exceeds this magnitude (1e308 is refused everywhere)
T_AIR_MIN_C, T_AIR_MAX_C = -60.0, 80.0  # any air temperature: outdoor, room, setpoint, supply, spaces
DT_MIN_S, DT_MAX_S = 1.0, 86400.0  # the step: 1 s … 1 day
DURATION_MAX_S = 10 * 365 * 86400.0  # 10 years
STEPS_MAX = 1_000_000  # steps of a run (19 years of 10-min steps, 11.5 days of 1-s steps)
ZONE_STEPS_MAX = 4_000_000  # steps × zones: the recorder keeps ~140 B per zone and step (~560 MB)
ZONES_MAX = 1000  # measured: a zone process of a 1000-zone building ~70 MB, of 10,000 zones ~900 MB
HORIZON_MAX = 200  # n_pred, n_ctrl, shift_candidates, shift_delays [steps]
ARRAY_MAX = 100_000  # entries of any array (profile points, tables of walls, events, ...)
U_MAX_W_PER_M2K = 10.0  # a surface's U (single glazing ~5.8 W/(m² K), film resistances included)
AREA_MAX_M2 = 10_000.0  # one surface
VOLUME_MAX_M3 = 1e6  # one zone's air (a 100 m cube)
AIRFLOW_MAX_M3_PER_H = 1e6  # one zone's supply air
POWER_MAX_W = 1e7  # internal and occupant gains of one zone (|value|)
UA_MAX_W_PER_K = 1e6  # an open window's U·A
WEIGHT_MAX = 1e9  # λy, λu, δy, δu, δy_unocc
TC_MAX_S = 1e7  # decoupled time constant (116 days)
KC_MAX = 1e3  # decoupled gain
DT_TEMP_MAX_K = T_AIR_MAX_C - T_AIR_MIN_C  # any temperature difference (limits per step, thresholds, steps)
C_MASS_MAX_J_PER_K = 1e10  # a zone's thermal mass node (a 1000 m³ concrete block is ~2e9 J/K)


# --------------------------------------------------------------------------------------------- model


@dataclass(frozen=True, slots=True)
class Physics:
    """Air properties."""

    rho_kg_per_m3: float = 1.2  # air density
    cp_j_per_kgk: float = 1005.0  # specific heat capacity of air


def controller_problem(c: Mapping[str, Any]) -> tuple[tuple[str, ...], str] | None:
    """Check controller settings; return ``(fields at fault, problem)`` for the first problem, or None.

    Parameters
    ----------
    c : mapping
        every :class:`ControllerSettings` field name to its value (defaults filled in).
    """
    if c["kind"] not in CONTROLLER_KINDS:
        return ("kind",), f"unknown controller kind {c['kind']!r} (kinds: {', '.join(CONTROLLER_KINDS)})"
    if c["hvac_mode"] not in HVAC_MODES:
        return ("hvac_mode",), f"unknown hvac_mode {c['hvac_mode']!r} (one of: {', '.join(HVAC_MODES)})"
    for name, value in c.items():
        if isinstance(value, float) and not math.isfinite(value):
            return (name,), f"must be finite, got {value!r}"
    if c["n_pred"] < 1:
        return ("n_pred",), f"need n_pred >= 1, got {c['n_pred']}"
    for name in ("n_pred", "shift_candidates", "shift_delays"):
        if c[name] > HORIZON_MAX:
            return (name,), f"must be <= {HORIZON_MAX} steps, got {c[name]}"
    for names, hi, unit in (
        (("lambda_y", "lambda_u", "delta_y", "delta_u", "delta_y_unocc"), WEIGHT_MAX, ""),
        (("tc_s",), TC_MAX_S, " s"),
        (("kc",), KC_MAX, ""),
        (
            ("dt_supply_max_c", "dt_room_max_c", "dist_threshold_c", "dt_supply_room_max_c"),
            DT_TEMP_MAX_K,
            " K",
        ),
    ):
        for name in names:
            if c[name] is not None and c[name] > hi:
                return (name,), f"must be <= {hi:g}{unit}, got {c[name]:g}"
    if not 1 <= c["n_ctrl"] <= c["n_pred"]:
        return (
            "n_ctrl",
            "n_pred",
        ), f"need 1 <= n_ctrl <= n_pred, got n_ctrl={c['n_ctrl']}, n_pred={c['n_pred']}"
    if c["lambda_y"] <= 0:
        return ("lambda_y",), f"must be > 0 (the tracking weight), got {c['lambda_y']}"
    for name in ("lambda_u", "delta_y", "delta_u", "delta_y_unocc"):
        if c[name] < 0:
            return (name,), f"must be >= 0, got {c[name]}"
    for name in (
        "kc",
        "tc_s",
        "dt_supply_max_c",
        "dt_room_max_c",
        "dist_threshold_c",
        "dt_supply_room_max_c",
    ):
        if c[name] is not None and c[name] <= 0:
            return (name,), f"must be > 0, got {c[name]}"
    for name in ("t_room_min_c", "t_room_max_c"):
        if c[name] is not None and not T_AIR_MIN_C <= c[name] <= T_AIR_MAX_C:
            return (name,), f"must lie in [{T_AIR_MIN_C:g}, {T_AIR_MAX_C:g}] °C, got {c[name]:g}"
    if (
        c["t_room_min_c"] is not None
        and c["t_room_max_c"] is not None
        and c["t_room_min_c"] >= c["t_room_max_c"]
    ):
        return (
            ("t_room_min_c", "t_room_max_c"),
            f"need t_room_min_c < t_room_max_c, got {c['t_room_min_c']} >= {c['t_room_max_c']}",
        )
    if c["shift_candidates"] < 1:
        return ("shift_candidates",), f"need shift_candidates >= 1, got {c['shift_candidates']}"
    if c["shift_delays"] < 0:
        return ("shift_delays",), f"need shift_delays >= 0, got {c['shift_delays']}"
    if c["t_supply_min_c"] >= c["t_supply_max_c"]:
        return (
            ("t_supply_min_c", "t_supply_max_c"),
            f"need t_supply_min_c < t_supply_max_c, got {c['t_supply_min_c']} >= {c['t_supply_max_c']}",
        )
    return None


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """Per-zone controller settings.

    The file's ``[controller]`` table gives defaults for all zones; ``[zones.controller]`` overrides them
    key by key.

    Raises
    ------
    ScenarioError
        if the settings are inconsistent (see :func:`controller_problem`).
    """

    kind: str = "gpc"  # "gpc" | "pid"
    n_pred: int = 20  # prediction horizon N2 [steps] (paper)
    n_ctrl: int = 20  # control horizon Nu [steps] (paper), 1 <= n_ctrl <= n_pred
    lambda_y: float = 50.0  # tracking weight (paper), > 0
    lambda_u: float = 80.0  # move-suppression weight (paper), >= 0
    decoupling: bool = True  # eq. 4
    tc_s: float | None = None  # decoupled time constant [s]; None: V/Q of the zone
    kc: float = 1.0  # decoupled gain, > 0
    disturbance_comp: bool = True  # eq. 11: lambda_u = 0 while a future disturbance increment is seen
    # the measured disturbance (outdoor temperature through the facade, D of eq. 6) in the predictor;
    # false: an MPC without a disturbance model (paper Fig. 3), the outdoor change left to the feedback
    disturbance_model: bool = True
    # |ΔT0| per step [K] above which a forecast increment switches eq. 11 on (paper: any non-zero one);
    # with hourly weather the forecast always moves, and "non-zero" would keep Λu = 0 for good
    dist_threshold_c: float = 1e-9
    shift: bool = False  # occupancy reference shift (eq. 15)
    shift_candidates: int = 15  # number of shifted references (paper: 15)
    # our extension of eq. 15: also candidates delayed by 1 … shift_delays steps, so a setpoint that
    # falls when occupancy ends is not anticipated while the room is still occupied (paper: 0)
    shift_delays: int = 0
    delta_y: float = 1.0  # eq. 15 tracking weight, >= 0
    delta_u: float = 0.1  # eq. 15 move weight, >= 0
    # weight of |ŷ − w| while unoccupied (our extension of eq. 15; 0 = the paper's J): arriving early
    # costs energy, so among candidates that meet the occupied setpoint the latest wins
    delta_y_unocc: float = 0.0
    t_supply_min_c: float = 15.0  # supply-air limits (paper: 15..35 °C)
    t_supply_max_c: float = 35.0
    dt_supply_max_c: float | None = None  # hard limit on |ΔTu| per step [K], > 0
    dt_room_max_c: float | None = None  # soft limit on |Δy| per step [K], > 0
    # eq. 16–17's other rows: hard limit on |Tu − T| [K] (the paper's "maximal difference between room
    # temperature and temperature of incoming air"), and soft output level bounds T_min <= ŷ <= T_max
    dt_supply_room_max_c: float | None = None
    t_room_min_c: float | None = None
    t_room_max_c: float | None = None
    # the controller knows the scheduled occupant gains (occupant_gain_w x occupancy) and cancels them
    # in the supply air (Tu -= q / (rho cp Q)); the paper leaves all gains to the integral action
    gains_feedforward: bool = False
    pid_feedforward: bool = False  # PID baseline only: static outdoor feed-forward (cancels facade loss)
    # PID baseline only: optimum start, scheduled setpoint rises taken early by a learned lead time
    pid_optimum_start: bool = False
    # what the air handler can do (every controller): "both" heats and cools; "heating" (a heating coil,
    # the cooling plant off: Tu >= T) or "cooling" (Tu <= T) — a hard limit on Tu − T, like
    # dt_supply_room_max_c, over the control horizon (GPC, central MPC) or at the step (PID)
    hvac_mode: str = "both"

    def __post_init__(self) -> None:
        problem = controller_problem({f.name: getattr(self, f.name) for f in fields(self)})
        if problem is not None:
            raise ScenarioError(f"controller.{problem[0][0]}: {problem[1]}")

    def supply_room_bounds(self) -> tuple[float | None, float | None]:
        """The hard limits (lo, hi) on Tu − T [K] from ``dt_supply_room_max_c`` and ``hvac_mode``
        (None: no limit on that side): lo = −dt_supply_room_max_c, raised to 0 when heating only;
        hi = dt_supply_room_max_c, lowered to 0 when cooling only."""
        d = self.dt_supply_room_max_c
        lo, hi = (None, None) if d is None else (-d, d)
        if self.hvac_mode == "heating":
            lo = 0.0
        elif self.hvac_mode == "cooling":
            hi = 0.0
        return lo, hi


@dataclass(frozen=True, slots=True)
class Mass:
    """A zone's envelope / furniture mass node (2R2C): air ↔ mass ↔ outdoor.

    C_m dT_m/dt = g_air_mass (T − T_m) + g_mass_out (T0 − T_m); the air node gains g_air_mass (T_m − T).
    """

    c_j_per_k: float  # heat capacity of the mass node, > 0
    ua_air_w_per_k: float  # conductance air ↔ mass, > 0
    ua_out_w_per_k: float = 0.0  # conductance mass ↔ outdoor, >= 0
    t_init_c: float = 21.0  # initial mass temperature (a file's default: the zone's t_init_c)


_DEFAULT_GAINS = Profile("constant", value=0.0)
_DEFAULT_SETPOINT = Profile("constant", value=21.0)
_DEFAULT_OCCUPANCY = Profile("constant", value=0.0)


@dataclass(frozen=True, slots=True)
class Zone:
    """One modelled zone (office)."""

    name: str  # [A-Za-z0-9_-]+, unique
    volume_m3: float  # air volume, > 0
    airflow_m3_per_h: float  # supply air flow Q, > 0
    t_init_c: float = 21.0  # initial room temperature
    gains_w: Profile = _DEFAULT_GAINS  # unmeasured internal gains K [W]
    occupant_gain_w: float = 0.0  # added to the gains while occupied [W], >= 0
    setpoint_c: Profile = _DEFAULT_SETPOINT
    occupancy: Profile = _DEFAULT_OCCUPANCY  # samples into [0, 1]
    controller: ControllerSettings = ControllerSettings()
    mass: Mass | None = None  # an envelope / furniture mass node (None: air only, the paper's eq. 2)
    # the comfort range of the KPIs (docs/kpis.md): discomfort below comfort_min_c and above comfort_max_c
    # (each widened by the comfort band); None: the setpoint (a symmetric band around w)
    comfort_min_c: Profile | None = None
    comfort_max_c: Profile | None = None

    @property
    def comfort_range(self) -> tuple[Profile, Profile]:
        """(lower, upper) comfort limits, the setpoint where the zone gives none."""
        lo = self.comfort_min_c if self.comfort_min_c is not None else self.setpoint_c
        hi = self.comfort_max_c if self.comfort_max_c is not None else self.setpoint_c
        return lo, hi


@dataclass(frozen=True, slots=True)
class Wall:
    """A surface shared by two distinct modelled zones (dynamic coupling)."""

    zones: tuple[str, str]
    area_m2: float
    u_w_per_m2k: float


@dataclass(frozen=True, slots=True)
class Boundary:
    """A surface from a zone to an unmodelled space held at a fixed temperature."""

    zone: str
    area_m2: float
    u_w_per_m2k: float
    t_c: float


@dataclass(frozen=True, slots=True)
class Facade:
    """Glass from a zone to outdoors (the measured disturbance path)."""

    zone: str
    area_m2: float
    u_w_per_m2k: float


@dataclass(frozen=True, slots=True)
class OutdoorStep:
    """Event: the outdoor temperature rises by ``delta_c`` for ``t >= t_s``."""

    t_s: float
    delta_c: float


@dataclass(frozen=True, slots=True)
class Window:
    """Event: the zone's facade U·A rises by ``ua_w_per_k`` over ``[start_s, start_s + duration_s)``."""

    zone: str
    start_s: float
    duration_s: float
    ua_w_per_k: float


@dataclass(frozen=True, slots=True)
class Scenario:
    """A validated scenario. Build it with :func:`load_scenario` or :func:`parse_scenario`."""

    name: str
    description: str
    source: str  # file path or "builtin:NAME"
    dt_s: float  # control / integration step, > 0
    duration_s: float  # >= dt_s
    physics: Physics
    zones: tuple[Zone, ...]
    walls: tuple[Wall, ...]
    boundaries: tuple[Boundary, ...]
    facades: tuple[Facade, ...]
    t_out_c: Profile  # [weather]
    outdoor_steps: tuple[OutdoorStep, ...]
    windows: tuple[Window, ...]
    forecast: str = "perfect"  # "perfect" | "persistent"
    calendar: Calendar | None = None  # [calendar]: the date of t_s = 0 and the holidays
    plant_engine: str = "model"  # [plant] engine: "model" (eq. 2) or "energyplus"
    plant_model: str = ""  # [plant] model: the EnergyPlus IDF (a path, or a file of the wheel)
    text: str = field(default="", repr=False)  # the TOML text it was parsed from
    models: tuple[ZoneModel, ...] = ()  # [models]: identified models for the controllers (zone order)
    excitation: Excitation | None = None  # [excitation]: an identification experiment drives the zones

    def model_of(self, zone: str) -> ZoneModel | None:
        """The identified model of ``zone`` for its controller, or None (the physical one)."""
        return next((m for m in self.models if m.zone == zone), None)

    @property
    def n_steps(self) -> int:
        """Number of simulation steps, ``round(duration_s / dt_s)``."""
        return round(self.duration_s / self.dt_s)

    @property
    def zone_names(self) -> tuple[str, ...]:
        """Zone names in file order (the column order of every ``(n, n_zones)`` array)."""
        return tuple(z.name for z in self.zones)

    def zone_index(self, name: str) -> int:
        """Column of zone ``name``; raises ``KeyError`` for an unknown zone."""
        for i, z in enumerate(self.zones):
            if z.name == name:
                return i
        raise KeyError(f"unknown zone {name!r} (zones: {', '.join(self.zone_names)})")

    def neighbours(self, zone: str) -> tuple[str, ...]:
        """Zones sharing a wall with ``zone``, in zone order."""
        self.zone_index(zone)
        linked = {w.zones[1] if w.zones[0] == zone else w.zones[0] for w in self.walls if zone in w.zones}
        return tuple(n for n in self.zone_names if n in linked)


# -------------------------------------------------------------------------------------------- parser

_REQUIRED: Any = object()


def _type_name(v: object) -> str:
    if isinstance(v, bool):
        return f"boolean ({str(v).lower()})"
    if isinstance(v, int):
        return f"integer ({v})"
    if isinstance(v, float):
        return f"float ({v})"
    if isinstance(v, str):
        return f"string ({v!r})"
    if isinstance(v, list):
        return "array"
    if isinstance(v, dict):
        return "table"
    return type(v).__name__


def _suggest(word: str, options: Iterable[str]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class _Table:
    """A TOML table being read: typed getters that fail with the field path."""

    def __init__(self, source: str, data: dict[str, Any], path: str, allowed: Iterable[str]) -> None:
        self.source = source
        self.data = data
        self.path = path
        allowed = tuple(allowed)
        for key in data:
            if key not in allowed:
                self.fail(key, f"unknown key {key!r}{_suggest(key, allowed)} (allowed: {', '.join(allowed)})")

    def at(self, key: str | int) -> str:
        if isinstance(key, int):
            return f"{self.path}[{key}]"
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str | int | None, problem: str) -> NoReturn:
        where = self.path if key is None else self.at(key)
        raise ScenarioError(f"{self.source}: {where}: {problem}" if where else f"{self.source}: {problem}")

    def get(self, key: str, default: Any = _REQUIRED) -> Any:
        if key not in self.data:
            if default is _REQUIRED:
                self.fail(None, f"missing required key {key!r}")
            return default
        return self.data[key]

    def number(self, key: str, default: Any = _REQUIRED, *, check: str = "") -> float:
        return _check_number(self, key, self.get(key, default), check)

    def integer(self, key: str, default: Any = _REQUIRED) -> int:
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(key, f"expected an integer, got {_type_name(v)}")
        return v

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        v = self.get(key, default)
        if not isinstance(v, bool):
            self.fail(key, f"expected a boolean (true/false), got {_type_name(v)}")
        return v

    def string(self, key: str, default: Any = _REQUIRED, *, choices: tuple[str, ...] = ()) -> str:
        v = self.get(key, default)
        if not isinstance(v, str):
            self.fail(key, f"expected a string, got {_type_name(v)}")
        if choices and v not in choices:
            self.fail(key, f"unknown value {v!r}{_suggest(v, choices)} (one of: {', '.join(choices)})")
        return v

    def name(self, key: str) -> str:
        v = self.string(key)
        if not NAME_RE.fullmatch(v):
            self.fail(key, f"{v!r} is not a valid name (letters, digits, '_' and '-' only)")
        return v

    def numbers(self, key: str, default: Any = _REQUIRED) -> tuple[float, ...]:
        v = self.get(key, default)
        if not isinstance(v, list | tuple):
            self.fail(key, f"expected an array of numbers, got {_type_name(v)}")
        self.short(key, v)
        sub = _Table(self.source, {}, self.at(key), ())
        return tuple(_check_number(sub, i, x, "") for i, x in enumerate(v))

    def integers(self, key: str, default: Any = _REQUIRED) -> tuple[int, ...]:
        v = self.get(key, default)
        if not isinstance(v, list | tuple):
            self.fail(key, f"expected an array of integers, got {_type_name(v)}")
        self.short(key, v)
        sub = _Table(self.source, {}, self.at(key), ())
        for i, x in enumerate(v):
            if isinstance(x, bool) or not isinstance(x, int):
                sub.fail(i, f"expected an integer, got {_type_name(x)}")
        return tuple(v)

    def short(self, key: str, v: list[Any] | tuple[Any, ...]) -> None:
        if len(v) > ARRAY_MAX:
            self.fail(key, f"at most {ARRAY_MAX} entries, got {len(v)}")

    def within(self, key: str, x: float, lo: float, hi: float, unit: str, what: str = "") -> float:
        """``x`` (read from ``key``) if ``lo <= x <= hi``, else fail naming the range."""
        if not lo <= x <= hi:
            self.fail(key, f"must be within [{lo:g}, {hi:g}]{unit}{what}, got {x:g}")
        return x

    def below(self, key: str, x: float, hi: float, unit: str) -> float:
        if x > hi:
            self.fail(key, f"must be <= {hi:g}{unit}, got {x:g}")
        return x

    def table(self, key: str, allowed: Iterable[str]) -> _Table | None:
        if key not in self.data:
            return None
        v = self.data[key]
        if not isinstance(v, dict):
            self.fail(key, f"expected a table, got {_type_name(v)}")
        return _Table(self.source, v, self.at(key), allowed)

    def required_table(self, key: str, allowed: Iterable[str]) -> _Table:
        t = self.table(key, allowed)
        if t is None:
            self.fail(key, f"missing required table [{self.at(key)}]")
        return t

    def tables(self, key: str, allowed: Iterable[str], *, required: bool = False) -> list[_Table]:
        if key not in self.data:
            if required:
                self.fail(key, f"missing required array of tables [[{self.at(key)}]]")
            return []
        v = self.data[key]
        if not isinstance(v, list):
            self.fail(key, f"expected an array of tables [[{self.at(key)}]], got {_type_name(v)}")
        self.short(key, v)
        allowed = tuple(allowed)
        out = []
        for i, item in enumerate(v):
            if not isinstance(item, dict):
                self.fail(key, f"item {i}: expected a table, got {_type_name(item)}")
            out.append(_Table(self.source, item, f"{self.at(key)}[{i}]", allowed))
        return out


def _check_number(t: _Table, key: str | int, v: object, check: str) -> float:
    if not _is_number(v):
        t.fail(key, f"expected a number, got {_type_name(v)}")
    x = float(v)  # type: ignore[arg-type]
    if not math.isfinite(x):
        t.fail(key, f"must be finite, got {x}")
    if abs(x) > NUMBER_MAX:
        t.fail(key, f"must be within ±{NUMBER_MAX:g}, got {v}")
    if check == ">0" and x <= 0:
        t.fail(key, f"must be > 0, got {v}")
    if check == ">=0" and x < 0:
        t.fail(key, f"must be >= 0, got {v}")
    return x


# keys of each table
_TOP_KEYS = (
    "scenario",
    "calendar",
    "physics",
    "controller",
    "weather",
    "zones",
    "walls",
    "boundaries",
    "facades",
    "events",
    "models",
    "excitation",
    "plant",
)
_PLANT_KEYS = ("engine", "model")
_SCENARIO_KEYS = ("name", "description", "dt_s", "duration_s", "forecast")
_CALENDAR_KEYS = ("start_date", "holidays")
_PHYSICS_KEYS = ("rho_kg_per_m3", "cp_j_per_kgk")
_ZONE_KEYS = (
    "name",
    "volume_m3",
    "length_m",
    "width_m",
    "height_m",
    "airflow_m3_per_h",
    "t_init_c",
    "occupant_gain_w",
    "gains_w",
    "setpoint_c",
    "comfort_min_c",
    "comfort_max_c",
    "occupancy",
    "controller",
    "mass",
)
_MASS_KEYS = ("c_j_per_k", "ua_air_w_per_k", "ua_out_w_per_k", "t_init_c")
_PROFILE_KEYS = {
    "constant": ("kind", "value"),
    "steps": ("kind", "initial", "times_s", "values"),
    "daily": ("kind", "hours", "values"),
    "weekly": ("kind", "days", "start_h", "end_h", "value_in", "value_out"),
    "epw": ("kind", "file", "start_month", "start_day", "start_hour"),
}
_PROFILE_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(Profile)}
_CONTROLLER_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(ControllerSettings)}
_CONTROLLER_INTS = ("n_pred", "n_ctrl", "shift_candidates", "shift_delays")
_CONTROLLER_BOOLS = (
    "decoupling",
    "disturbance_comp",
    "disturbance_model",
    "shift",
    "gains_feedforward",
    "pid_feedforward",
    "pid_optimum_start",
)
_EVENT_KEYS = {
    "outdoor_step": ("kind", "t_s", "delta_c"),
    "window": ("kind", "zone", "start_s", "duration_s", "ua_w_per_k"),
}


def _energyplus_weather(file: str) -> Path | None:
    """``file`` among the weather files of the EnergyPlus wheel (``zonempc[energyplus]``), if installed."""
    spec = importlib.util.find_spec("pyenergyplus")  # finds the package without importing it
    if spec is None or spec.origin is None:
        return None
    path = Path(spec.origin).parent / "data" / "weather" / Path(file).name
    return path if Path(file).name == file and path.is_file() else None


def _epw_data(t: _Table, file: str, energyplus: bool = False) -> EpwData:
    """Find and read weather file ``file`` for the profile table ``t`` (see the module docstring);
    ``energyplus``: the scenario's engine is EnergyPlus (its wheel's weather files are looked at too)."""
    path = Path(file)
    looked = []
    if not t.source.startswith("builtin:"):
        local = path if path.is_absolute() else Path(t.source).parent / path
        looked.append(str(local))
        if local.is_file():
            try:
                return read_epw(local)
            except ScenarioError as exc:
                t.fail("file", str(exc))
    names = builtin_epw_names()
    if file in names:
        return read_builtin_epw(file)
    looked.append(f"the built-in weather files ({', '.join(names)})")
    if energyplus:
        wheel = _energyplus_weather(file)
        if wheel is not None:
            return read_epw(wheel)
        if importlib.util.find_spec("pyenergyplus") is None:
            t.fail("file", f"{file!r}: {ENERGYPLUS_MISSING}")
        looked.append("the EnergyPlus weather files")
    t.fail(
        "file", f"no such weather file {file!r}{_suggest(file, names)} (looked for {' and '.join(looked)})"
    )


def _epw_profile(
    t: _Table,
    duration_s: float,
    *,
    read: bool = True,
    calendar: Calendar | None = None,
    energyplus: bool = False,
) -> Profile:
    file = t.string("file")
    start = (t.integer("start_month"), t.integer("start_day"), t.integer("start_hour", 0))
    if calendar is not None:
        _check_weather_date(t, start, calendar)
    if not read:
        return Profile("unread", file=file)
    epw = _epw_data(t, file, energyplus)
    problem = start_problem(epw, start, duration_s)
    if problem is not None:
        t.fail(problem[0], problem[1])
    if calendar is not None:
        _check_weather_leap(t, epw.leap, calendar, duration_s)
    return dry_bulb_profile(epw, start, duration_s)


def _check_weather_date(t: _Table, start: tuple[int, int, int], calendar: Calendar) -> None:
    """With a calendar, a weather file starts at Monday 00:00 of its ``start_date``, as ``t_s = 0``."""
    date = _dt.date.fromisoformat(calendar.start_date)
    if (start[0], start[1]) != (date.month, date.day):
        t.fail(
            "start_month",
            f"the weather starts on month {start[0]} day {start[1]},"
            f" the calendar's start_date is {calendar.start_date}: t_s = 0 is one date for both",
        )
    if start[2] != 0:
        t.fail(
            "start_hour",
            f"with a [calendar], t_s = 0 is {calendar.start_date} 00:00: the weather must start at hour 0,"
            f" got {start[2]}",
        )


def _check_weather_leap(t: _Table, file_leap: bool, calendar: Calendar, duration_s: float) -> None:
    """The calendar's end of February and the weather file's must have the same length: a file without
    a Feb 29 in a leap year would run a day behind the calendar after it (and one with it, ahead)."""
    first = _dt.datetime.fromisoformat(calendar.start_date)
    last = first + _dt.timedelta(seconds=duration_s)
    for year in range(first.year, last.year + 1):
        end_of_28 = _dt.datetime(year, 2, 28) + _dt.timedelta(days=1)  # the span goes past Feb 28
        if first < end_of_28 < last:
            leap = year % 4 == 0 and (year % 100 != 0 or year % 400 == 0)
            if leap != file_leap:
                has = "has a Feb 29" if file_leap else "has no Feb 29"
                t.fail(
                    "file",
                    f"the weather file {has} but the calendar's {year} {'is' if leap else 'is not'} a leap"
                    " year: after February the weather would be a day off the calendar's dates",
                )


def _profile(
    parent: _Table,
    key: str,
    default: Profile | None,
    *,
    duration_s: float | None = None,
    weather: bool = True,
    calendar: Calendar | None = None,
    energyplus: bool = False,
) -> Profile:
    """Read a profile: a bare number (constant) or a table with ``kind``; ``default=None``: required.

    ``duration_s`` (the scenario's) is given only for the weather, the one place kind ``"epw"`` is allowed;
    the file must cover ``[0, duration_s]``. ``weather=False``: an ``"epw"`` file is not read (kind
    ``"unread"``).
    """
    if key not in parent.data:
        if default is None:
            parent.fail(None, f"missing required key {key!r}")
        return default
    v = parent.data[key]
    if _is_number(v):
        return Profile("constant", value=parent.number(key))
    if not isinstance(v, dict):
        parent.fail(key, f"expected a number or a profile table (with 'kind'), got {_type_name(v)}")
    kind = v.get("kind")
    if not isinstance(kind, str):
        probe = _Table(parent.source, {}, parent.at(key), ())
        if kind is None:
            probe.fail(None, f"missing required key 'kind' (one of: {', '.join(_PROFILE_KEYS)})")
        probe.fail("kind", f"expected a string, got {_type_name(kind)}")
    if kind not in _PROFILE_KEYS:
        _Table(parent.source, {}, parent.at(key), ()).fail(
            "kind",
            f"unknown profile kind {kind!r}{_suggest(kind, _PROFILE_KEYS)}"
            f" (one of: {', '.join(_PROFILE_KEYS)})",
        )
    t = _Table(parent.source, v, parent.at(key), _PROFILE_KEYS[kind])
    if kind == "epw":
        if duration_s is None:
            t.fail("kind", "profile kind 'epw' (a weather file) is only allowed for [weather] t_out_c")
        return _epw_profile(t, duration_s, read=weather, calendar=calendar, energyplus=energyplus)
    kw: dict[str, Any] = {"kind": kind}
    if kind == "constant":
        kw["value"] = t.number("value")
    elif kind == "steps":
        kw["initial"] = t.number("initial")
        kw["times_s"] = t.numbers("times_s")
        kw["values"] = t.numbers("values")
    elif kind == "daily":
        kw["hours"] = t.numbers("hours")
        kw["values"] = t.numbers("values")
    else:
        kw["days"] = t.integers("days", _PROFILE_DEFAULTS["days"])
        for name in ("start_h", "end_h", "value_in", "value_out"):
            kw[name] = t.number(name, _PROFILE_DEFAULTS[name])
    problem = profile_problem({**_PROFILE_DEFAULTS, **kw})
    if problem is not None:
        t.fail(problem[0], problem[1])
    return Profile(**kw)


def _iso(v: object) -> object:
    """A TOML date literal (``2024-01-01``, unquoted) as the ISO string it stands for; else ``v``."""
    return v.isoformat() if type(v) is _dt.date else v


def _calendar(t: _Table | None) -> Calendar | None:
    """Read ``[calendar]``: ``start_date`` (required) and ``holidays`` (default none)."""
    if t is None:
        return None
    start = _iso(t.get("start_date"))
    raw = t.get("holidays", [])
    if not isinstance(raw, list):
        t.fail("holidays", f"expected an array of dates, got {_type_name(raw)}")
    t.short("holidays", raw)
    holidays = tuple(_iso(h) for h in raw)
    problem = calendar_problem(start, holidays)
    if problem is not None:
        t.fail(problem[0], problem[1])
    return Calendar(str(start), tuple(str(h) for h in holidays))


def _with_calendar(p: Profile, calendar: Calendar | None) -> Profile:
    """``p`` reading ``calendar``'s holidays if it is weekly (the other kinds do not)."""
    return dataclasses.replace(p, calendar=calendar) if calendar is not None and p.kind == "weekly" else p


def _air(t: _Table, key: str, x: float) -> float:
    """An air temperature [°C] within [T_AIR_MIN_C, T_AIR_MAX_C]."""
    return t.within(key, x, T_AIR_MIN_C, T_AIR_MAX_C, " °C", " (air)")


def _profile_within(
    t: _Table, key: str, prof: Profile, lo: float, hi: float, unit: str, what: str
) -> Profile:
    """``prof`` (read from ``key``) if all its values lie in ``[lo, hi]``, else fail naming the range."""
    p_lo, p_hi = prof.value_range()
    if p_lo < lo or p_hi > hi:
        t.fail(key, f"must stay within [{lo:g}, {hi:g}]{unit}{what}, got values in [{p_lo:g}, {p_hi:g}]")
    return prof


def _controller_values(t: _Table | None) -> tuple[dict[str, Any], dict[str, str]]:
    """Read a (possibly partial) controller table; return ``(values, path of each value)``."""
    if t is None:
        return {}, {}
    values: dict[str, Any] = {}
    for key in t.data:
        if key == "kind":
            values[key] = t.string(key, choices=CONTROLLER_KINDS)
        elif key == "hvac_mode":
            values[key] = t.string(key, choices=HVAC_MODES)
        elif key in _CONTROLLER_INTS:
            values[key] = t.integer(key)
        elif key in _CONTROLLER_BOOLS:
            values[key] = t.boolean(key)
        else:
            values[key] = t.number(key)
    return values, {key: t.at(key) for key in values}


def _check_zone_ref(t: _Table, key: str | int, v: object, zone_names: tuple[str, ...]) -> str:
    if not isinstance(v, str):
        t.fail(key, f"expected a zone name (string), got {_type_name(v)}")
    if v not in zone_names:
        t.fail(key, f"unknown zone {v!r}{_suggest(v, zone_names)} (zones: {', '.join(zone_names)})")
    return v


def _zone(
    t: _Table, ctrl_values: dict[str, Any], ctrl_paths: dict[str, str], calendar: Calendar | None
) -> Zone:
    name = t.name("name")
    dims = [k for k in ("length_m", "width_m", "height_m") if k in t.data]
    if "volume_m3" in t.data:
        if dims:
            t.fail(dims[0], "give either volume_m3 or all of length_m, width_m, height_m, not both")
        volume_m3 = t.below("volume_m3", t.number("volume_m3", check=">0"), VOLUME_MAX_M3, " m³")
    elif dims:
        sizes = [t.number(k, check=">0") for k in ("length_m", "width_m", "height_m") if k in t.data]
        if len(sizes) < 3:
            missing = next(k for k in ("length_m", "width_m", "height_m") if k not in t.data)
            t.fail(
                None,
                f"missing required key {missing!r}"
                f" (with {dims[0]} given, need all of length_m, width_m, height_m)",
            )
        volume_m3 = sizes[0] * sizes[1] * sizes[2]
        if volume_m3 > VOLUME_MAX_M3:
            t.fail(
                dims[0], f"length_m × width_m × height_m must be <= {VOLUME_MAX_M3:g} m³, got {volume_m3:g}"
            )
    else:
        t.fail(None, "missing required key 'volume_m3' (or all of length_m, width_m, height_m)")
    airflow = t.below(
        "airflow_m3_per_h", t.number("airflow_m3_per_h", check=">0"), AIRFLOW_MAX_M3_PER_H, " m³/h"
    )
    occupancy = _with_calendar(_profile(t, "occupancy", _DEFAULT_OCCUPANCY), calendar)
    lo, hi = occupancy.value_range()
    if lo < 0.0 or hi > 1.0:
        t.fail("occupancy", f"occupancy must stay within [0, 1], got values in [{lo}, {hi}]")

    own_values, own_paths = _controller_values(t.table("controller", _CONTROLLER_DEFAULTS))
    values = {**_CONTROLLER_DEFAULTS, **ctrl_values, **own_values}
    paths = {**ctrl_paths, **own_paths}
    problem = controller_problem(values)
    if problem is not None:
        at_fault, text = problem
        where = next((paths[f] for f in at_fault if f in paths), f"{t.path}.controller")
        raise ScenarioError(f"{t.source}: {where}: {text}")
    for key in ("t_supply_min_c", "t_supply_max_c"):  # in a file (code may switch the limits off)
        if not T_AIR_MIN_C <= values[key] <= T_AIR_MAX_C:
            where = paths.get(key, f"{t.path}.controller")
            raise ScenarioError(
                f"{t.source}: {where}: must be within [{T_AIR_MIN_C:g}, {T_AIR_MAX_C:g}] °C (air),"
                f" got {values[key]:g}"
            )

    t_init_c = _air(t, "t_init_c", t.number("t_init_c", 21.0))
    zone = Zone(
        name=name,
        volume_m3=volume_m3,
        airflow_m3_per_h=airflow,
        t_init_c=t_init_c,
        gains_w=_profile_within(
            t,
            "gains_w",
            _with_calendar(_profile(t, "gains_w", _DEFAULT_GAINS), calendar),
            -POWER_MAX_W,
            POWER_MAX_W,
            " W",
            "",
        ),
        occupant_gain_w=t.below(
            "occupant_gain_w", t.number("occupant_gain_w", 0.0, check=">=0"), POWER_MAX_W, " W"
        ),
        setpoint_c=_profile_within(
            t,
            "setpoint_c",
            _with_calendar(_profile(t, "setpoint_c", _DEFAULT_SETPOINT), calendar),
            T_AIR_MIN_C,
            T_AIR_MAX_C,
            " °C",
            " (air)",
        ),
        occupancy=occupancy,
        controller=ControllerSettings(**values),
        mass=_mass(t, t_init_c),
        comfort_min_c=_comfort(t, "comfort_min_c", calendar),
        comfort_max_c=_comfort(t, "comfort_max_c", calendar),
    )
    _comfort_ordered(t, zone)
    return zone


def _comfort(t: _Table, key: str, calendar: Calendar | None) -> Profile | None:
    """A zone's optional comfort limit (a profile like ``setpoint_c``), None when absent."""
    if key not in t.data:
        return None
    p = _with_calendar(_profile(t, key, _DEFAULT_SETPOINT), calendar)
    return _profile_within(t, key, p, T_AIR_MIN_C, T_AIR_MAX_C, " °C", " (air)")


def _breakpoints_s(p: Profile) -> list[float]:
    """The times of a week (and a steps profile's own times) where ``p`` may change slope or value."""
    week = [d * 86400.0 for d in range(7)]
    if p.kind == "steps":
        return list(p.times_s)
    if p.kind == "daily":
        return [d + h * 3600.0 for d in week for h in p.hours]
    if p.kind == "weekly":
        return [d + h * 3600.0 for d in week for h in (p.start_h, p.end_h)]
    return []


def _comfort_ordered(t: _Table, zone: Zone) -> None:
    """Fail unless the zone's comfort range (``Zone.comfort_range``: a missing end is the setpoint) has
    its bottom below its top everywhere: checked at the profiles' breakpoints, on each side of a step,
    and every 5 min of a week."""
    if zone.comfort_min_c is None and zone.comfort_max_c is None:
        return
    lo, hi = zone.comfort_range
    pts = np.array([*_breakpoints_s(lo), *_breakpoints_s(hi)])
    t_s = np.unique(np.concatenate([np.arange(0.0, 7 * 86400.0, 300.0), pts, pts - 1e-3]))
    gap = lo.sample(t_s) - hi.sample(t_s)
    i = int(np.argmax(gap))
    if gap[i] > 0.0:
        key = "comfort_min_c" if zone.comfort_min_c is not None else "comfort_max_c"
        what = "comfort_min_c" if zone.comfort_min_c is not None else "setpoint_c"
        other = "comfort_max_c" if zone.comfort_max_c is not None else "setpoint_c"
        t.fail(key, f"inverted comfort range: {what} exceeds {other} by {gap[i]:g} K at t = {t_s[i]:g} s")


def _mass(zt: _Table, t_init_c: float) -> Mass | None:
    """The zone's optional ``mass`` table (docs/scenario-format.md, "Thermal mass")."""
    t = zt.table("mass", _MASS_KEYS)
    if t is None:
        return None
    return Mass(
        c_j_per_k=t.below("c_j_per_k", t.number("c_j_per_k", check=">0"), C_MASS_MAX_J_PER_K, " J/K"),
        ua_air_w_per_k=t.below(
            "ua_air_w_per_k", t.number("ua_air_w_per_k", check=">0"), UA_MAX_W_PER_K, " W/K"
        ),
        ua_out_w_per_k=t.below(
            "ua_out_w_per_k", t.number("ua_out_w_per_k", 0.0, check=">=0"), UA_MAX_W_PER_K, " W/K"
        ),
        t_init_c=_air(t, "t_init_c", t.number("t_init_c", t_init_c)),
    )


def _area(t: _Table) -> float:
    return t.below("area_m2", t.number("area_m2", check=">0"), AREA_MAX_M2, " m²")


def _u_value(t: _Table) -> float:
    return t.below("u_w_per_m2k", t.number("u_w_per_m2k", check=">0"), U_MAX_W_PER_M2K, " W/(m² K)")


def parse_scenario(text: str, source: str, *, weather: bool = True) -> Scenario:
    """Parse and validate a scenario from TOML text.

    Parameters
    ----------
    text : str
        the TOML document.
    source : str
        where it came from (a file path or ``"builtin:NAME"``); named in every error message.
    weather : bool
        read a weather file (``[weather] t_out_c`` of kind ``"epw"``). ``False`` (zones, reports):
        the file is neither looked for nor read, ``t_out_c`` is a profile of kind ``"unread"``
        (sampling it raises) and the outdoor range is not checked; everything else is validated.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        on a TOML syntax error or the first invalid field.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: invalid TOML: {exc}") from exc
    top = _Table(source, data, "", _TOP_KEYS)

    head = top.required_table("scenario", _SCENARIO_KEYS)
    name = head.name("name")
    description = head.string("description", "")
    dt_s = head.within("dt_s", head.number("dt_s", check=">0"), DT_MIN_S, DT_MAX_S, " s", " (1 s … 1 day)")
    duration_s = head.number("duration_s", check=">0")
    if duration_s < dt_s:
        head.fail("duration_s", f"must be >= dt_s ({dt_s}), got {duration_s}")
    head.below("duration_s", duration_s, DURATION_MAX_S, " s (10 years)")
    n_steps = round(duration_s / dt_s)
    if n_steps > STEPS_MAX:
        head.fail(
            "duration_s", f"at most {STEPS_MAX} steps of dt_s, got {n_steps} ({duration_s:g} s / {dt_s:g} s)"
        )
    forecast = head.string("forecast", "perfect", choices=FORECASTS)
    calendar = _calendar(top.table("calendar", _CALENDAR_KEYS))

    phys = top.table("physics", _PHYSICS_KEYS)
    physics = (
        Physics()
        if phys is None
        else Physics(
            rho_kg_per_m3=phys.below(
                "rho_kg_per_m3",
                phys.number("rho_kg_per_m3", Physics().rho_kg_per_m3, check=">0"),
                5.0,
                " kg/m³",
            ),
            cp_j_per_kgk=phys.below(
                "cp_j_per_kgk",
                phys.number("cp_j_per_kgk", Physics().cp_j_per_kgk, check=">0"),
                5000.0,
                " J/(kg K)",
            ),
        )
    )

    ctrl_values, ctrl_paths = _controller_values(top.table("controller", _CONTROLLER_DEFAULTS))

    plant_t = top.table("plant", _PLANT_KEYS)
    engine = "model" if plant_t is None else plant_t.string("engine", "model", choices=ENGINES)
    plant_model = "" if plant_t is None else plant_t.string("model", "")
    weather_t = top.required_table("weather", ("t_out_c",))
    eplus = engine == "energyplus"
    t_out_c = _profile(
        weather_t,
        "t_out_c",
        None,
        duration_s=duration_s,
        weather=weather,
        calendar=calendar,
        energyplus=eplus,
    )
    if eplus:
        assert plant_t is not None
        if not plant_model:
            plant_t.fail(None, "engine 'energyplus' needs 'model' (the building's IDF file)")
        if calendar is None:
            top.fail(
                "calendar", "engine 'energyplus' needs [calendar] start_date (its run period's first day)"
            )
        if t_out_c.kind not in ("epw", "unread"):
            weather_t.fail(
                "t_out_c", "engine 'energyplus' reads its weather file: give a profile of kind 'epw'"
            )

    zone_tables = top.tables("zones", _ZONE_KEYS, required=True)
    if not zone_tables:
        top.fail("zones", "need at least one zone")
    if len(zone_tables) > ZONES_MAX:
        top.fail("zones", f"at most {ZONES_MAX} zones, got {len(zone_tables)}")
    if n_steps * len(zone_tables) > ZONE_STEPS_MAX:
        head.fail(
            "duration_s",
            f"at most {ZONE_STEPS_MAX} zone-steps (steps × zones),"
            f" got {n_steps} steps × {len(zone_tables)} zones",
        )
    zones: list[Zone] = []
    first_seen: dict[str, int] = {}
    for i, zt in enumerate(zone_tables):
        zone = _zone(zt, ctrl_values, ctrl_paths, calendar)
        if zone.name in first_seen:
            zt.fail("name", f"duplicate zone name {zone.name!r} (also zones[{first_seen[zone.name]}])")
        first_seen[zone.name] = i
        zones.append(zone)
    zone_names = tuple(z.name for z in zones)

    walls: list[Wall] = []
    pairs: dict[frozenset[str], int] = {}
    for i, wt in enumerate(top.tables("walls", ("zones", "area_m2", "u_w_per_m2k"))):
        pair = wt.get("zones")
        if not isinstance(pair, list) or len(pair) != 2:
            wt.fail("zones", f"expected an array of two zone names, got {_type_name(pair)}")
        sub = _Table(source, {}, wt.at("zones"), ())
        a = _check_zone_ref(sub, 0, pair[0], zone_names)
        b = _check_zone_ref(sub, 1, pair[1], zone_names)
        if a == b:
            wt.fail("zones", f"a wall needs two distinct zones, got {a!r} twice")
        key = frozenset((a, b))
        if key in pairs:
            wt.fail(
                "zones", f"duplicate wall between {a!r} and {b!r} (also walls[{pairs[key]}]); merge the areas"
            )
        pairs[key] = i
        walls.append(Wall((a, b), _area(wt), _u_value(wt)))

    boundaries = tuple(
        Boundary(
            zone=_check_zone_ref(bt, "zone", bt.get("zone"), zone_names),
            area_m2=_area(bt),
            u_w_per_m2k=_u_value(bt),
            t_c=_air(bt, "t_c", bt.number("t_c")),
        )
        for bt in top.tables("boundaries", ("zone", "area_m2", "u_w_per_m2k", "t_c"))
    )
    facades = tuple(
        Facade(
            zone=_check_zone_ref(ft, "zone", ft.get("zone"), zone_names),
            area_m2=_area(ft),
            u_w_per_m2k=_u_value(ft),
        )
        for ft in top.tables("facades", ("zone", "area_m2", "u_w_per_m2k"))
    )

    outdoor_steps: list[OutdoorStep] = []
    windows: list[Window] = []
    raw_events = top.data.get("events", [])
    event_tables = top.tables("events", {k for keys in _EVENT_KEYS.values() for k in keys})
    for i, et in enumerate(event_tables):
        kind = et.string("kind", choices=tuple(_EVENT_KEYS))
        et = _Table(source, raw_events[i], et.path, _EVENT_KEYS[kind])  # re-check with the keys of this kind
        if kind == "outdoor_step":
            delta = et.within("delta_c", et.number("delta_c"), -DT_TEMP_MAX_K, DT_TEMP_MAX_K, " K", "")
            outdoor_steps.append(OutdoorStep(t_s=et.number("t_s", check=">=0"), delta_c=delta))
        else:
            windows.append(
                Window(
                    zone=_check_zone_ref(et, "zone", et.get("zone"), zone_names),
                    start_s=et.number("start_s", check=">=0"),
                    duration_s=et.number("duration_s", check=">0"),
                    ua_w_per_k=et.below(
                        "ua_w_per_k", et.number("ua_w_per_k", check=">0"), UA_MAX_W_PER_K, " W/K"
                    ),
                )
            )

    # the outdoor temperature, steps included, stays a plausible air temperature
    lo, hi = t_out_c.value_range() if t_out_c.kind != "unread" else (0.0, 0.0)
    lo += sum(min(0.0, e.delta_c) for e in outdoor_steps)
    hi += sum(max(0.0, e.delta_c) for e in outdoor_steps)
    if lo < T_AIR_MIN_C or hi > T_AIR_MAX_C:
        what = " with the outdoor_step events" if outdoor_steps else ""
        weather_t.fail(
            "t_out_c",
            f"must stay within [{T_AIR_MIN_C:g}, {T_AIR_MAX_C:g}] °C (air){what},"
            f" got values in [{lo:g}, {hi:g}]",
        )

    models = _models(top, zones, walls, dt_s)
    return Scenario(
        name=name,
        description=description,
        source=source,
        dt_s=dt_s,
        duration_s=duration_s,
        physics=physics,
        zones=tuple(zones),
        walls=tuple(walls),
        boundaries=boundaries,
        facades=facades,
        t_out_c=t_out_c,
        outdoor_steps=tuple(outdoor_steps),
        windows=tuple(windows),
        forecast=forecast,
        calendar=calendar,
        plant_engine=engine,
        plant_model=plant_model,
        text=text,
        models=models,
        excitation=parse_excitation(source, top.data["excitation"]) if "excitation" in top.data else None,
    )


def _models(top: _Table, zones: list[Zone], walls: list[Wall], dt_s: float) -> tuple[ZoneModel, ...]:
    """The ``[models]`` table (identified zone models, ``building.scenario.zone_model``), in zone order."""
    if "models" not in top.data:
        return ()
    names = tuple(z.name for z in zones)
    nbs = {
        z: tuple(n for n in names if frozenset((z, n)) in {frozenset(w.zones) for w in walls}) for z in names
    }
    models = parse_models(top.source, top.data["models"], names, dt_s, nbs)
    for m in models:
        zone = zones[names.index(m.zone)]
        if zone.controller.decoupling and zone.controller.kind == "gpc":
            problem = decoupling_problem(m)
            if problem is not None:
                raise ScenarioError(f"{top.source}: models.{m.zone}.{problem[0]}: {problem[1]}")
    return tuple(sorted(models, key=lambda m: names.index(m.zone)))


# ----------------------------------------------------------------------------------------- built-ins


GENERATED_BUILTINS: dict[str, tuple[int, int, int]] = {
    "campus-100": (4, 5, 5),
    "campus-1000": (10, 10, 10),
}
"""Built-ins made by ``building.scenario.generate`` (floors, rows, cols; seed 0), not stored as files."""


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (``building/scenario/builtin/*.toml`` and the generated
    :data:`GENERATED_BUILTINS`), sorted."""
    root = resources.files("building.scenario.builtin")
    files = [p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml")]
    return sorted([*files, *GENERATED_BUILTINS])


def builtin_text(name: str) -> str:
    """The TOML text of built-in scenario ``name``; raises ScenarioError for an unknown name."""
    names = builtin_names()
    if name not in names:
        raise ScenarioError(
            f"unknown built-in scenario {name!r}{_suggest(name, names)} (built-ins: {', '.join(names)})"
        )
    if name in GENERATED_BUILTINS:
        from building.scenario.generate import generate_building

        return generate_building(*GENERATED_BUILTINS[name], seed=0, name=name)
    return resources.files("building.scenario.builtin").joinpath(f"{name}.toml").read_text(encoding="utf-8")


def load_scenario(path_or_name: str | Path, *, weather: bool = True) -> Scenario:
    """Load a scenario from a ``.toml`` file or by built-in name.

    A ``str`` without a path separator and without a ``.toml`` suffix that names a built-in loads the
    built-in (``source = "builtin:NAME"``); anything else is read as a file path. ``weather``: as for
    :func:`parse_scenario`.

    Raises
    ------
    ScenarioError
        if the file does not exist or cannot be read (the message lists the built-ins), or is invalid.
    """
    if (
        isinstance(path_or_name, str)
        and "/" not in path_or_name
        and not path_or_name.endswith(".toml")
        and path_or_name in builtin_names()
    ):
        return parse_scenario(builtin_text(path_or_name), f"builtin:{path_or_name}", weather=weather)
    path = Path(path_or_name)
    if not path.is_file():
        what = "is not a file" if path.exists() else "no such file"
        hint = _suggest(str(path_or_name), builtin_names()) if isinstance(path_or_name, str) else ""
        names = ", ".join(builtin_names())
        raise ScenarioError(f"{path}: {what}, and not a built-in scenario name{hint} (built-ins: {names})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from exc
    return parse_scenario(text, str(path), weather=weather)
