"""Wire messages of the zonempc protocol (msgpack), decoupled from the wire format.

Every message is a frozen dataclass. ``to_bytes()`` encodes it as a msgpack array (the *envelope*)::

    [SCHEMA_VERSION, "<type name>", <the dataclass fields in field order>]

(a ``History``'s rows are arrays of the ``HistoryRow`` fields the same way). Only plain
``int``/``float``/``str`` and arrays go on the wire; the layout is in docs/protocol.md.

``Cls.from_bytes(data, *, n_zones=None, n_pred=None)`` validates everything and raises
``MessageError`` (a ``ValueError``) on any problem: not msgpack, not an array, wrong schema version,
wrong type name, a missing field, a wrong type (``bool`` is not an ``int``; an ``int`` is accepted
for a ``float`` field), a non-finite number, a negative step ``k`` or count, inconsistent or
(when ``n_zones``/``n_pred`` are given) unexpected lengths. Items after the last known field are
ignored (fields may be added at the end; see docs/protocol.md). ``decode_state``/``decode_plan``/
``decode_command`` are the same decoders in one frame for the well-formed case (the nodes' hot path).

Constructors validate and normalise too: sequences (lists, tuples, 1-D numpy arrays) become tuples
of plain ``float``/``str``, numpy scalars become ``float``/``int``. So
``State(k=0, t_s=0.0, zones=names, t_room_c=np_array, t_out_forecast_c=np_array)`` is fine.

Shapes: per-zone signals are ``(n_zones,)`` tuples in the order of ``zones``; horizons are
``(n_pred,)`` tuples; ``History.rows`` is one ``HistoryRow`` per step, oldest first.
Units: temperatures in °C (``_c``), times in seconds (``_s``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import MISSING, dataclass, fields
from numbers import Integral, Real
from typing import Any, ClassVar, Final, Self, TypeVar

import msgpack

from building.errors import MessageError
from building.wire.drops import DropCounter
from building.wire.keys import is_valid_name

__all__ = [
    "MESSAGE_TYPES",
    "SCHEMA_VERSION",
    "Command",
    "History",
    "HistoryRow",
    "Message",
    "MessageError",
    "Plan",
    "ScenarioReply",
    "State",
    "decode_any",
    "decode_command",
    "decode_plan",
    "decode_state",
    "try_decode",
]

_unpackb: Final = msgpack.unpackb
_packb: Final = msgpack.packb

SCHEMA_VERSION: Final = 2
"""Version of the wire schema, sent as ``"v"`` in every envelope; receivers reject any other."""

_log = logging.getLogger(__name__)


# --- field coercion (shared by constructors and decoders) ------------------------------------


def _fail(owner: str, name: str, problem: str) -> MessageError:
    return MessageError(f"{owner}.{name}: {problem}")


def _as_int(x: object, owner: str, name: str, *, min_value: int | None = 0) -> int:
    if type(x) is int and (min_value is None or x >= min_value):  # fast path: a plain int
        return x
    if isinstance(x, bool) or not isinstance(x, Integral):
        raise _fail(owner, name, f"expected int, got {type(x).__name__} {x!r:.60}")
    value = int(x)
    if min_value is not None and value < min_value:
        raise _fail(owner, name, f"must be >= {min_value}, got {value}")
    return value


def _as_float(x: object, owner: str, name: str, *, min_value: float | None = None) -> float:
    # fast path: a plain finite float (x - x is nan for inf and nan)
    if type(x) is float and x - x == 0.0 and (min_value is None or x >= min_value):
        return x
    if isinstance(x, bool) or not isinstance(x, Real):
        raise _fail(owner, name, f"expected float, got {type(x).__name__} {x!r:.60}")
    value = float(x)
    if not math.isfinite(value):
        raise _fail(owner, name, f"must be finite, got {value}")
    if min_value is not None and value < min_value:
        raise _fail(owner, name, f"must be >= {min_value}, got {value}")
    return value


def _as_str(x: object, owner: str, name: str, *, nonempty: bool = False) -> str:
    if not isinstance(x, str):
        raise _fail(owner, name, f"expected str, got {type(x).__name__} {x!r:.60}")
    if nonempty and not x:
        raise _fail(owner, name, "must not be empty")
    return x


_VALID_NAMES: set[str] = set()  # names already checked (zone and building names repeat every step)
_VALID_NAME_TUPLES: set[tuple[str, ...]] = set()  # checked name tuples (State.zones)
_CACHE_MAX: Final = 4096


def _as_name(x: object, owner: str, name: str) -> str:
    if type(x) is str and x in _VALID_NAMES:
        return x
    if not is_valid_name(x):
        raise _fail(owner, name, f"expected a name of [A-Za-z0-9_-]+, got {x!r:.60}")
    if type(x) is str and len(_VALID_NAMES) < _CACHE_MAX:
        _VALID_NAMES.add(x)
    return x


def _as_list(x: object, owner: str, name: str) -> list[Any]:
    if isinstance(x, str | bytes | bytearray | Mapping) or not isinstance(x, Iterable):
        raise _fail(owner, name, f"expected a list, got {type(x).__name__} {x!r:.60}")
    if getattr(x, "ndim", 1) != 1:  # a numpy array must be 1-D
        raise _fail(owner, name, f"expected a 1-D sequence, got shape {getattr(x, 'shape', '?')}")
    return list(x)


_FLOAT_ONLY: Final = frozenset({float})


def _all_finite_floats(items: list[Any] | tuple[Any, ...]) -> bool:
    if not set(map(type, items)) <= _FLOAT_ONLY:  # C-level loop; an empty list passes (lengths are checked)
        return False
    total = sum(items)  # nan/inf if any item is; a finite overflow to inf just takes the slow path
    return bool(total - total == 0.0)


def _as_floats(x: object, owner: str, name: str, *, min_len: int = 0) -> tuple[float, ...]:
    # fast path: a list/tuple (decoded msgpack) or a 1-D numpy array of plain finite floats
    tp = type(x)
    if tp is tuple or tp is list:
        fast: Any = x
    elif tp.__name__ == "ndarray" and getattr(x, "ndim", None) == 1:
        fast = x.tolist()  # type: ignore[attr-defined]  # float64 -> the same plain float values
    else:
        fast = None
    if fast is not None and len(fast) >= min_len and _all_finite_floats(fast):
        return fast if tp is tuple else tuple(fast)
    items = _as_list(x, owner, name)
    if len(items) < min_len:
        raise _fail(owner, name, f"expected at least {min_len} values, got {len(items)}")
    return tuple(_as_float(v, owner, f"{name}[{i}]") for i, v in enumerate(items))


def _as_strs(x: object, owner: str, name: str) -> tuple[str, ...]:
    return tuple(_as_str(v, owner, f"{name}[{i}]") for i, v in enumerate(_as_list(x, owner, name)))


def _as_names(x: object, owner: str, name: str, *, min_len: int = 1) -> tuple[str, ...]:
    if (type(x) is tuple or type(x) is list) and all(type(v) is str for v in x):  # type: ignore[attr-defined]
        t = tuple(x)  # type: ignore[arg-type]
        if t in _VALID_NAME_TUPLES:
            return t
    else:
        t = None
    items = tuple(_as_name(v, owner, f"{name}[{i}]") for i, v in enumerate(_as_list(x, owner, name)))
    if len(items) < min_len:
        raise _fail(owner, name, f"expected at least {min_len} names, got {len(items)}")
    if len(set(items)) != len(items):
        raise _fail(owner, name, f"duplicate names in {items!r}")
    if t is not None and len(_VALID_NAME_TUPLES) < _CACHE_MAX:
        _VALID_NAME_TUPLES.add(items)
    return items


def _check_len(owner: str, name: str, got: int, expected: int, what: str) -> None:
    if got != expected:
        raise _fail(owner, name, f"expected length {expected} ({what}), got {got}")


_set: Final = object.__setattr__  # normalising a frozen dataclass in __post_init__ (and filling one)


_new_obj: Final = object.__new__
"""An empty instance of a frozen dataclass: the decoders' fast path fills it with ``_set`` (no
``__init__``/``__post_init__``) from values already checked."""


def _clean_floats(x: object) -> list[float] | tuple[float, ...] | None:
    """``x`` as a list/tuple of plain finite floats if it already is one or is a 1-D float64 array;
    else None (the caller then takes the validating path)."""
    tp = type(x)
    if tp.__name__ == "ndarray":
        if x.ndim != 1 or x.dtype.char != "d":  # type: ignore[attr-defined]
            return None
        items: Any = x.tolist()  # type: ignore[attr-defined]
        total = sum(items)
        return items if total - total == 0.0 else None
    if (tp is list or tp is tuple) and _all_finite_floats(x):  # type: ignore[arg-type]
        return x  # type: ignore[return-value]
    return None


# --- envelope ----------------------------------------------------------------------------------


def _pack(type_name: str, body: dict[str, Any]) -> bytes:
    """``[SCHEMA_VERSION, type, field values in field order]`` (a History's rows: arrays too)."""
    values = tuple(body.values())
    if type_name == "history":
        values = (values[0], tuple(tuple(row.values()) for row in values[1]))
    data: bytes = _packb((SCHEMA_VERSION, type_name, *values), use_bin_type=True)
    return data


def _open_envelope(data: object) -> tuple[str, dict[str, Any]]:
    """Return ``(type name, body)`` of an encoded message (the fields by name), or raise ``MessageError``."""
    if type(data) is not bytes:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise MessageError(f"expected bytes, got {type(data).__name__}")
        data = bytes(data)
    try:
        doc = msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=False)  # arrays as tuples
    except Exception as exc:  # msgpack raises ValueError, TypeError, StackError, ExtraData, ...
        raise MessageError(f"not a msgpack document ({type(exc).__name__}: {exc})") from exc
    if type(doc) is not tuple or len(doc) < 2:
        raise MessageError(f"expected a msgpack array [v, type, ...], got {type(doc).__name__} {doc!r:.60}")
    version, type_name = doc[0], doc[1]
    if type(version) is not int or version != SCHEMA_VERSION:  # type(True) is bool, not int
        raise MessageError(f"unsupported schema version {version!r:.20} (this side speaks {SCHEMA_VERSION})")
    if type(type_name) is not str or type_name not in MESSAGE_TYPES:
        raise MessageError(f"unknown message type {type_name!r:.40} (known: {', '.join(MESSAGE_TYPES)})")
    cls = MESSAGE_TYPES[type_name]
    names = [n for n, _ in _field_specs(cls)]
    body = dict(zip(names, doc[2:], strict=False))  # missing trailing (optional) fields: absent
    if type_name == "history" and "rows" in body and type(body["rows"]) is tuple:
        row_names = [n for n, _ in _field_specs(HistoryRow)]
        body["rows"] = tuple(
            dict(zip(row_names, row, strict=False)) if type(row) is tuple else row for row in body["rows"]
        )
    return type_name, body


_FIELDS: dict[type, tuple[tuple[str, bool], ...]] = {}


def _field_specs(cls: type) -> tuple[tuple[str, bool], ...]:
    """``(name, optional)`` of every dataclass field of ``cls`` (cached: ``fields()`` is slow)."""
    specs = _FIELDS.get(cls)
    if specs is None:
        specs = _FIELDS[cls] = tuple((f.name, f.default is not MISSING) for f in fields(cls))
    return specs


def _kwargs(cls: type, body: Mapping[str, Any]) -> dict[str, Any]:
    """Pick the dataclass fields of ``cls`` from a decoded body; every field must be present."""
    out: dict[str, Any] = {}
    for fname, optional in _field_specs(cls):
        if fname not in body:
            if optional:  # an optional field added later (same schema version)
                continue
            raise MessageError(f"{cls.__name__}: missing field {fname!r}")
        out[fname] = body[fname]
    return out


class _Wire:
    """Mixin: envelope encoding and decoding for the top-level messages."""

    __slots__ = ()
    TYPE: ClassVar[str]

    def _body(self) -> dict[str, Any]:
        return {n: _plain(getattr(self, n)) for n, _ in _field_specs(type(self))}

    @property
    def type_name(self) -> str:
        """The wire type name (``"state"``, ``"plan"``, ...)."""
        return self.TYPE

    def to_bytes(self) -> bytes:
        """Encode as a msgpack envelope ``[SCHEMA_VERSION, type, fields...]``."""
        return _pack(self.TYPE, self._body())

    @classmethod
    def from_bytes(cls, data: bytes, *, n_zones: int | None = None, n_pred: int | None = None) -> Self:
        """Decode and validate a message of this type.

        Parameters
        ----------
        data : bytes
            The payload as received.
        n_zones, n_pred : int, optional
            Expected lengths, when the receiver knows them; what each one fixes is stated in the
            class docstring ("Decoding"). ``None`` checks only internal consistency.

        Raises
        ------
        MessageError
            On any malformed or unexpected content (see the module docstring).
        """
        type_name, body = _open_envelope(data)
        if type_name != cls.TYPE:
            raise MessageError(f"expected a {cls.TYPE!r} message, got {type_name!r}")
        msg = cls._from_body(body)
        msg._check_lengths(n_zones, n_pred)
        return msg

    @classmethod
    def _from_body(cls, body: Mapping[str, Any]) -> Self:
        return cls(**_kwargs(cls, body))

    def _check_lengths(self, n_zones: int | None, n_pred: int | None) -> None:
        """Check lengths against the receiver's expectation (no-op unless overridden)."""


def _plain(value: object) -> object:
    if type(value) is tuple:
        # msgpack packs a tuple exactly like a list; only nested rows need converting
        if not value or type(value[0]) in (float, str, int):
            return value
        return [_plain(v) for v in value]
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, HistoryRow):
        return value._body()
    return value


M = TypeVar("M", bound="_Wire")


# --- messages ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class State(_Wire):
    """Plant state at step ``k``; plant -> everyone, on ``keys.plant_state``.

    Attributes
    ----------
    k : int
        Step index, >= 0.
    t_s : float
        Time of step ``k`` [s] (simulation time, or wall time of a real building).
    zones : tuple of str, (n_zones,)
        Zone names; the order of every per-zone tuple.
    t_room_c : tuple of float, (n_zones,)
        Measured room temperatures at t_k [°C].
    t_out_forecast_c : tuple of float, (n_forecast,), n_forecast >= 1
        ``[0]`` is the outdoor temperature held over [t_k, t_k+1) [°C], then the forecast for
        the following steps (``[j]`` held over [t_k+j, t_k+j+1)).

    Decoding: ``n_zones`` fixes len(zones); ``n_pred`` is a *minimum* forecast length (a longer
    forecast is fine: the receiver takes what its horizon needs).
    """

    TYPE: ClassVar[str] = "state"
    k: int
    t_s: float
    zones: tuple[str, ...]
    t_room_c: tuple[float, ...]
    t_out_forecast_c: tuple[float, ...]

    def __post_init__(self) -> None:
        o = "State"
        _set(self, "k", _as_int(self.k, o, "k"))
        _set(self, "t_s", _as_float(self.t_s, o, "t_s"))
        _set(self, "zones", _as_names(self.zones, o, "zones"))
        _set(self, "t_room_c", _as_floats(self.t_room_c, o, "t_room_c"))
        _check_len(o, "t_room_c", len(self.t_room_c), len(self.zones), "one per zone")
        _set(self, "t_out_forecast_c", _as_floats(self.t_out_forecast_c, o, "t_out_forecast_c", min_len=1))

    @staticmethod
    def encode(k: int, t_s: float, zones: tuple[str, ...], t_room_c: Any, t_out_forecast_c: Any) -> bytes:
        """``State(...).to_bytes()`` without building the object when the inputs are already clean
        (plain ints/floats, float64 arrays or float lists, cached zone names); same bytes, same checks."""
        room, fc = _clean_floats(t_room_c), _clean_floats(t_out_forecast_c)
        if (
            type(k) is int
            and k >= 0
            and type(t_s) is float
            and t_s - t_s == 0.0
            and type(zones) is tuple
            and zones in _VALID_NAME_TUPLES
            and room is not None
            and fc
            and len(room) == len(zones)
        ):
            return _packb((SCHEMA_VERSION, "state", k, t_s, zones, room, fc))
        return State(k, t_s, zones, t_room_c, t_out_forecast_c).to_bytes()

    def to_bytes(self) -> bytes:
        return _pack(
            "state",
            {
                "k": self.k,
                "t_s": self.t_s,
                "zones": self.zones,
                "t_room_c": self.t_room_c,
                "t_out_forecast_c": self.t_out_forecast_c,
            },
        )

    def _check_lengths(self, n_zones: int | None, n_pred: int | None) -> None:
        if n_zones is not None:
            _check_len("State", "zones", len(self.zones), n_zones, "n_zones")
        if n_pred is not None and len(self.t_out_forecast_c) < n_pred:
            raise _fail(
                "State",
                "t_out_forecast_c",
                f"expected at least n_pred={n_pred} values, got {len(self.t_out_forecast_c)}",
            )

    @property
    def t_out_c(self) -> float:
        """Outdoor temperature held over [t_k, t_k+1) [°C] (``t_out_forecast_c[0]``)."""
        return self.t_out_forecast_c[0]

    def room(self, zone: str) -> float:
        """Return the room temperature of ``zone`` [°C]; ``KeyError`` if it is not in ``zones``."""
        try:
            return self.t_room_c[self.zones.index(zone)]
        except ValueError:
            raise KeyError(zone) from None


@dataclass(frozen=True, slots=True)
class Plan(_Wire):
    """One zone's predicted trajectory at step ``k``; zone -> neighbours, on ``keys.zone_plan``.

    Attributes
    ----------
    zone : str
        Sending zone (must equal the zone of the key it arrives on; receivers check).
    k : int
        Step of the ``State`` this plan answers, >= 0.
    t_room_c : float
        Room temperature the plan starts from (the measured T(k)) [°C].
    t_pred_c : tuple of float, (n_pred,), n_pred >= 1
        Predicted room temperature at k+1 .. k+n_pred [°C].

    Decoding: ``n_pred`` fixes len(t_pred_c); ``n_zones`` is ignored.
    """

    TYPE: ClassVar[str] = "plan"
    zone: str
    k: int
    t_room_c: float
    t_pred_c: tuple[float, ...]

    def __post_init__(self) -> None:
        o = "Plan"
        _set(self, "zone", _as_name(self.zone, o, "zone"))
        _set(self, "k", _as_int(self.k, o, "k"))
        _set(self, "t_room_c", _as_float(self.t_room_c, o, "t_room_c"))
        _set(self, "t_pred_c", _as_floats(self.t_pred_c, o, "t_pred_c", min_len=1))

    @staticmethod
    def encode(zone: str, k: int, t_room_c: float, t_pred_c: Any) -> bytes:
        """``Plan(...).to_bytes()`` without building the object when the inputs are clean."""
        pred = _clean_floats(t_pred_c)
        if (
            type(zone) is str
            and zone in _VALID_NAMES
            and type(k) is int
            and k >= 0
            and type(t_room_c) is float
            and t_room_c - t_room_c == 0.0
            and pred
        ):
            return _packb((SCHEMA_VERSION, "plan", zone, k, t_room_c, pred))
        return Plan(zone, k, t_room_c, t_pred_c).to_bytes()

    def to_bytes(self) -> bytes:
        return _pack(
            "plan", {"zone": self.zone, "k": self.k, "t_room_c": self.t_room_c, "t_pred_c": self.t_pred_c}
        )

    def _check_lengths(self, n_zones: int | None, n_pred: int | None) -> None:
        if n_pred is not None:
            _check_len("Plan", "t_pred_c", len(self.t_pred_c), n_pred, "n_pred")


@dataclass(frozen=True, slots=True)
class Command(_Wire):
    """One zone's actuator command for step ``k``; zone -> plant, on ``keys.zone_command``.

    Attributes
    ----------
    zone : str
        Sending zone (must equal the zone of the key).
    k : int
        Step the command applies to (held over [t_k, t_k+1)), >= 0.
    t_supply_c : float
        Supply-air temperature Tu [°C] — the physical input.
    v : float
        Decoupled input v (eq. 4) [°C].
    mode : str
        Controller mode, non-empty: ``"gpc"``, ``"gpc-dist"`` (disturbance compensation on),
        ``"pid"``, ``"failsafe"``, ...
    shift : int
        Occupancy reference shift chosen (eq. 15) [steps], >= 0.
    qp_status : str
        Solver outcome (``"unconstrained"``, ``"solved"``, ``"fallback"``, ...).
    v_min, v_max : float
        Limits on v for this step derived from the Tu limits [°C].
    active : int
        Bitmask of active constraints, >= 0.
    stale : int
        Number of neighbour plans that were stale (shifted old plans), >= 0.
    compute_s : float
        Controller compute time for this step [s], >= 0.

    Decoding: ``n_zones`` and ``n_pred`` are ignored.
    """

    TYPE: ClassVar[str] = "command"
    zone: str
    k: int
    t_supply_c: float
    v: float
    mode: str
    shift: int
    qp_status: str
    v_min: float
    v_max: float
    active: int
    stale: int
    compute_s: float

    def __post_init__(self) -> None:
        o = "Command"
        _set(self, "zone", _as_name(self.zone, o, "zone"))
        _set(self, "k", _as_int(self.k, o, "k"))
        _set(self, "t_supply_c", _as_float(self.t_supply_c, o, "t_supply_c"))
        _set(self, "v", _as_float(self.v, o, "v"))
        _set(self, "mode", _as_str(self.mode, o, "mode", nonempty=True))
        _set(self, "shift", _as_int(self.shift, o, "shift", min_value=None))  # < 0: a delay
        _set(self, "qp_status", _as_str(self.qp_status, o, "qp_status"))
        _set(self, "v_min", _as_float(self.v_min, o, "v_min"))
        _set(self, "v_max", _as_float(self.v_max, o, "v_max"))
        _set(self, "active", _as_int(self.active, o, "active"))
        _set(self, "stale", _as_int(self.stale, o, "stale"))
        _set(self, "compute_s", _as_float(self.compute_s, o, "compute_s", min_value=0.0))

    @staticmethod
    def encode(*values: Any) -> bytes:
        """``Command(*values).to_bytes()`` (positional, in field order) without building the object
        when the values are already clean (plain floats/ints/strs, a cached zone name)."""
        if len(values) == len(_COMMAND_FIELDS) and _clean_command(values):
            return _packb((SCHEMA_VERSION, "command", *values))
        return Command(*values).to_bytes()

    def to_bytes(self) -> bytes:
        return _pack("command", {f: getattr(self, f) for f in _COMMAND_FIELDS})


_COMMAND_FIELDS: Final = (
    "zone",
    "k",
    "t_supply_c",
    "v",
    "mode",
    "shift",
    "qp_status",
    "v_min",
    "v_max",
    "active",
    "stale",
    "compute_s",
)


def _clean_command(vals: tuple[Any, ...]) -> bool:
    """Are the Command field values (in field order) already what the constructor would keep?"""
    zone, k, tsup, v, mode, shift, qps, vmin, vmax, act, stale, comp = vals
    return (
        type(zone) is str
        and zone in _VALID_NAMES
        and type(k) is int
        and k >= 0
        and type(tsup) is float
        and type(v) is float
        and type(vmin) is float
        and type(vmax) is float
        and type(comp) is float
        and (tsup + v + vmin + vmax + comp) * 0.0 == 0.0  # all finite (nan/inf propagate)
        and comp >= 0.0
        and type(mode) is str
        and mode != ""
        and type(qps) is str
        and type(shift) is int
        and type(act) is int
        and act >= 0
        and type(stale) is int
        and stale >= 0
    )


@dataclass(frozen=True, slots=True)
class HistoryRow:
    """One recorded plant step inside ``History`` (not sent on its own).

    Attributes
    ----------
    k : int
        Step index, >= 0.
    t_room_c : tuple of float, (n_zones,)
        Room temperatures at t_k [°C].
    t_out_c : float
        Outdoor temperature held over [t_k, t_k+1) [°C].
    t_supply_c : tuple of float, (n_zones,)
        Supply-air temperatures applied over [t_k, t_k+1) [°C].
    v : tuple of float, (n_zones,)
        Decoupled inputs of the applied commands [°C].
    mode : tuple of str, (n_zones,)
        Mode of each applied command (``"failsafe"`` when the plant held an old one).
    t_out_forecast_c : tuple of float, (n_forecast,), optional
        The outdoor forecast the plant sent in ``State(k)`` (``[0] == t_out_c``), so that a
        restarted controller replays exactly what it would have seen. Optional on the wire
        (``()`` when absent: the receiver then assumes a persistent forecast).
    """

    k: int
    t_room_c: tuple[float, ...]
    t_out_c: float
    t_supply_c: tuple[float, ...]
    v: tuple[float, ...]
    mode: tuple[str, ...]
    t_out_forecast_c: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        o = "HistoryRow"
        _set(self, "k", _as_int(self.k, o, "k"))
        _set(self, "t_room_c", _as_floats(self.t_room_c, o, "t_room_c", min_len=1))
        _set(self, "t_out_c", _as_float(self.t_out_c, o, "t_out_c"))
        _set(self, "t_supply_c", _as_floats(self.t_supply_c, o, "t_supply_c"))
        _set(self, "v", _as_floats(self.v, o, "v"))
        _set(self, "mode", _as_strs(self.mode, o, "mode"))
        _set(self, "t_out_forecast_c", _as_floats(self.t_out_forecast_c, o, "t_out_forecast_c"))
        n = len(self.t_room_c)
        for name in ("t_supply_c", "v", "mode"):
            _check_len(o, name, len(getattr(self, name)), n, "len(t_room_c)")

    def _body(self) -> dict[str, Any]:
        return {n: _plain(getattr(self, n)) for n, _ in _field_specs(type(self))}


@dataclass(frozen=True, slots=True)
class History(_Wire):
    """Reply of the ``keys.plant_history`` queryable: the recorded steps, for a resync.

    Attributes
    ----------
    zones : tuple of str, (n_zones,)
        Zone names, the order of every per-zone tuple in ``rows``.
    rows : tuple of HistoryRow, (n_rows,)
        Steps with strictly increasing ``k`` (may be empty).

    Decoding: ``n_zones`` fixes len(zones) (and so every row's length); ``n_pred`` is ignored.
    """

    TYPE: ClassVar[str] = "history"
    zones: tuple[str, ...]
    rows: tuple[HistoryRow, ...]

    def __post_init__(self) -> None:
        o = "History"
        _set(self, "zones", _as_names(self.zones, o, "zones"))
        rows = _as_list(self.rows, o, "rows")
        for i, row in enumerate(rows):
            if not isinstance(row, HistoryRow):
                raise _fail(o, f"rows[{i}]", f"expected HistoryRow, got {type(row).__name__}")
            _check_len(o, f"rows[{i}]", len(row.t_room_c), len(self.zones), "one value per zone")
            if i and row.k <= rows[i - 1].k:
                raise _fail(o, f"rows[{i}].k", f"steps must increase, got {rows[i - 1].k} then {row.k}")
        _set(self, "rows", tuple(rows))

    @classmethod
    def _from_body(cls, body: Mapping[str, Any]) -> History:
        kw = _kwargs(cls, body)
        rows = _as_list(kw["rows"], "History", "rows")
        parsed = []
        for i, row in enumerate(rows):
            if not isinstance(row, dict):
                raise _fail("History", f"rows[{i}]", f"expected a map, got {type(row).__name__}")
            parsed.append(HistoryRow(**_kwargs(HistoryRow, row)))
        return cls(zones=kw["zones"], rows=tuple(parsed))

    def _check_lengths(self, n_zones: int | None, n_pred: int | None) -> None:
        if n_zones is not None:
            _check_len("History", "zones", len(self.zones), n_zones, "n_zones")


@dataclass(frozen=True, slots=True)
class ScenarioReply(_Wire):
    """Reply of the ``keys.scenario`` queryable: the scenario a remote zone needs.

    Attributes
    ----------
    name : str
        Scenario name, non-empty.
    toml : str
        The full scenario as TOML text (parsed and validated by the receiver).
    source : str, optional
        Where the plant read it (an absolute file path, or ``builtin:NAME``); a receiver on the same
        host resolves relative paths inside the scenario (a weather file) against it. ``""`` if unknown.

    Decoding: ``n_zones`` and ``n_pred`` are ignored.
    """

    TYPE: ClassVar[str] = "scenario"
    name: str
    toml: str
    source: str = ""

    def __post_init__(self) -> None:
        _set(self, "name", _as_str(self.name, "ScenarioReply", "name", nonempty=True))
        _set(self, "toml", _as_str(self.toml, "ScenarioReply", "toml"))
        _set(self, "source", _as_str(self.source, "ScenarioReply", "source"))


Message = State | Plan | Command | History | ScenarioReply
"""Any top-level message."""

MESSAGE_TYPES: Final[dict[str, type[State | Plan | Command | History | ScenarioReply]]] = {
    c.TYPE: c for c in (State, Plan, Command, History, ScenarioReply)
}
"""Type name on the wire -> message class."""


def decode_any(data: bytes, *, n_zones: int | None = None, n_pred: int | None = None) -> Message:
    """Decode a message of any type (dispatching on ``"type"``) and validate it.

    Raises
    ------
    MessageError
        On any malformed or unexpected content.
    """
    type_name, body = _open_envelope(data)
    msg = MESSAGE_TYPES[type_name]._from_body(body)
    msg._check_lengths(n_zones, n_pred)
    return msg


def decode_state(data: bytes, n_zones: int, n_pred: int) -> State:
    """``State.from_bytes(data, n_zones=, n_pred=)`` in one frame for the well-formed case (a zone's
    hot path); anything else takes the validating path, which raises the precise ``MessageError``."""
    try:
        doc = _unpackb(data, raw=False, strict_map_key=True, use_list=False)
        if (
            type(doc) is tuple
            and len(doc) >= 7
            and type(doc[0]) is int
            and doc[0] == SCHEMA_VERSION
            and doc[1] == "state"
        ):
            k, t_s, zones, room, fc = doc[2:7]
            if (
                type(k) is int
                and k >= 0
                and type(t_s) is float
                and t_s - t_s == 0.0
                and type(zones) is tuple
                and len(zones) == n_zones
                and zones in _VALID_NAME_TUPLES
                and type(room) is tuple
                and len(room) == n_zones
                and type(fc) is tuple
                and len(fc) >= n_pred
                and len(fc) > 0
                and set(map(type, room)) <= _FLOAT_ONLY
                and set(map(type, fc)) <= _FLOAT_ONLY
                and (sum(room) + sum(fc)) * 0.0 == 0.0  # all finite
            ):
                st = _new_obj(State)
                _set(st, "k", k)
                _set(st, "t_s", t_s)
                _set(st, "zones", zones)
                _set(st, "t_room_c", room)
                _set(st, "t_out_forecast_c", fc)
                return st
    except Exception:
        pass
    return State.from_bytes(data, n_zones=n_zones, n_pred=n_pred)


def decode_plan(data: bytes, n_pred: int) -> Plan:
    """``Plan.from_bytes(data, n_pred=)`` in one frame for the well-formed case (see ``decode_state``)."""
    try:
        doc = _unpackb(data, raw=False, strict_map_key=True, use_list=False)
        if (
            type(doc) is tuple
            and len(doc) >= 6
            and type(doc[0]) is int
            and doc[0] == SCHEMA_VERSION
            and doc[1] == "plan"
        ):
            zone, k, t_room, pred = doc[2:6]
            if (
                type(zone) is str
                and zone in _VALID_NAMES
                and type(k) is int
                and k >= 0
                and type(t_room) is float
                and type(pred) is tuple
                and len(pred) == n_pred
                and len(pred) > 0
                and set(map(type, pred)) <= _FLOAT_ONLY
                and (t_room + sum(pred)) * 0.0 == 0.0  # all finite
            ):
                p = _new_obj(Plan)
                _set(p, "zone", zone)
                _set(p, "k", k)
                _set(p, "t_room_c", t_room)
                _set(p, "t_pred_c", pred)
                return p
    except Exception:
        pass
    return Plan.from_bytes(data, n_pred=n_pred)


def decode_command(data: bytes) -> Command:
    """``Command.from_bytes(data)`` in one frame for the well-formed case (the plant's hot path: a
    cold call costs per Python frame and per object touched); anything else takes the validating
    path, which raises the precise ``MessageError``."""
    try:
        doc = _unpackb(data, raw=False, strict_map_key=True, use_list=False)
        if type(doc) is tuple and len(doc) >= 14 and type(doc[0]) is int and doc[0] == SCHEMA_VERSION:
            vals = doc[2:14]
            if doc[1] == "command" and _clean_command(vals):
                c = _new_obj(Command)
                for name, value in zip(_COMMAND_FIELDS, vals, strict=True):
                    _set(c, name, value)
                return c
    except Exception:
        pass
    return Command.from_bytes(data)


def try_decode(
    cls: type[M],
    data: bytes,
    drops: DropCounter,
    *,
    n_zones: int | None = None,
    n_pred: int | None = None,
) -> M | None:
    """Decode ``data`` as ``cls``; on ``MessageError`` count a drop ``"bad <type>"`` and return None."""
    try:
        return cls.from_bytes(data, n_zones=n_zones, n_pred=n_pred)
    except MessageError as exc:
        drops.drop(f"bad {cls.TYPE}", str(exc))
        return None
