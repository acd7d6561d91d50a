"""Wire messages of the zonempc protocol: each declared once, as a msgspec ``Struct`` (msgpack on the wire).

Every message is a frozen ``msgspec.Struct`` with ``array_like=True``: it travels as one msgpack array
whose first item is its *tag* (the type name and the schema version), then its fields in declaration
order::

    ["<type>/<SCHEMA_VERSION>", <field 1>, <field 2>, ...]       e.g. ["plan/4", 7, "west", 17, 21.3, [...]]

(a ``History``'s rows are arrays of the ``HistoryRow`` fields the same way, without a tag). The layout
is documented in docs/protocol.md; a test checks that page against these classes.

Checks, in one place per message:

* **types** by msgspec while decoding (``bool`` is not an ``int``; an ``int`` is accepted for a
  ``float``; a name must match ``[A-Za-z0-9_-]+``; a step or count must be ``>= 0``);
* **meaning** in the message's ``__post_init__``, which runs both when a message is decoded and when
  one is constructed: finite numbers, lengths that agree, unique zone names, steps that increase;
* **the receiver's expectations** (``n_zones``, ``n_pred``) in the message's ``check``.

``Cls.from_bytes(data, *, n_zones=None, n_pred=None)`` (or ``decode(Cls, data, ...)``) raises
``MessageError`` (a ``ValueError``) on any problem. Items after the last known field are ignored
(fields may be added at the end; see docs/protocol.md). ``msg.to_bytes()`` encodes.

Constructors trust their argument types (msgspec checks types and ranges only when decoding) but run
the semantic checks: pass tuples of plain ``float`` (``tuple(array.tolist())``) and ``int``, never
numpy arrays or numpy integers (encoding those fails with ``TypeError``). The nodes build every
message they send from values they computed themselves; a receiver validates it all again.

Shapes: per-zone signals are ``(n_zones,)`` tuples in the order of ``zones``; horizons are ``(n_pred,)``
tuples; ``History.rows`` is one ``HistoryRow`` per step, oldest first. Units: temperatures in °C
(``_c``), times in seconds (``_s``).

The run id. The plant picks one per run (``new_run_id``: a random integer ``>= 1``) and every
``State``, ``Plan``, ``Command`` and ``History`` carries it: a zone tells a new run (reset), a message
of an old run (dropped as ``"other run"``) and its own restart in the middle of a run (resync) by it,
not by step numbers. ``NO_RUN`` (0) marks a command or plan not yet stamped with a run (what a
controller returns; the node stamps it).
"""

from __future__ import annotations

import math
import secrets
from typing import Annotated, Any, ClassVar, Final, Self, TypeVar

import msgspec

from building.errors import MessageError
from building.wire.drops import DropCounter
from building.wire.keys import is_valid_name

__all__ = [
    "BODY_FIELDS",
    "MESSAGE_TYPES",
    "NO_RUN",
    "NUMERIC_BODY_FIELDS",
    "SCHEMA_VERSION",
    "TEXT_BODY_FIELDS",
    "Command",
    "History",
    "HistoryRow",
    "Message",
    "MessageError",
    "Plan",
    "ScenarioReply",
    "State",
    "decode",
    "decode_any",
    "new_run_id",
    "tag_of",
    "try_decode",
]

SCHEMA_VERSION: Final = 4
"""Version of the wire schema, the part after ``/`` of every message's tag; receivers reject any other."""

NO_RUN: Final = 0
"""The run id of a plan or command not yet stamped with a run (controllers; the in-process simulation)."""

Name = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_-]+\Z")]  # \Z: "$" would let "west\n" in
"""A building, zone or process name: it becomes a key chunk (docs/protocol.md, "Names")."""
Step = Annotated[int, msgspec.Meta(ge=0)]
"""A step index k >= 0."""
Count = Annotated[int, msgspec.Meta(ge=0)]
RunId = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
"""A run id: 1 … 2**63−1 for a plant's run, ``NO_RUN`` (0) for one not yet stamped."""


def new_run_id() -> int:
    """A fresh run id for a plant's run: random, >= 1 (53 bits, exact in any JSON or float reader)."""
    return secrets.randbits(53) | 1


def tag_of(type_name: str) -> str:
    """The tag of a message type on the wire: ``"<type>/<SCHEMA_VERSION>"``."""
    return f"{type_name}/{SCHEMA_VERSION}"


# --- semantic checks (called from __post_init__) ------------------------------------------------


def _fail(owner: str, name: str, problem: str) -> MessageError:
    return MessageError(f"{owner}.{name}: {problem}")


def _finite(owner: str, names: str, *values: float) -> None:
    """``values`` are the fields named in ``names`` (comma-separated), in that order."""
    total = sum(values)
    if total - total != 0.0:  # nan or inf somewhere (inf − inf is nan), or the sum overflowed
        for name, v in zip(names.split(", "), values, strict=True):
            if not math.isfinite(v):
                raise _fail(owner, name, f"must be finite, got {v}")


def _finite_seq(owner: str, name: str, values: tuple[float, ...], *, min_len: int = 0) -> None:
    if len(values) < min_len:
        raise _fail(owner, name, f"expected at least {min_len} values, got {len(values)}")
    total = sum(values)
    if total - total != 0.0:  # nan or inf somewhere (or an overflow of the sum: look one by one)
        for i, v in enumerate(values):
            if not math.isfinite(v):
                raise _fail(owner, f"{name}[{i}]", f"must be finite, got {v}")


def _same_len(owner: str, name: str, got: int, expected: int, what: str) -> None:
    if got != expected:
        raise _fail(owner, name, f"expected length {expected} ({what}), got {got}")


_CHECKED_ZONES: set[tuple[str, ...]] = set()
"""Zone-name tuples already found valid (a plant sends the same one every step; checking a tuple of
names costs a regex per name, a lookup here one hash). Bounded by ``_CHECKED_MAX``."""
_CHECKED_MAX: Final = 64


def _zone_names(owner: str, zones: tuple[str, ...]) -> None:
    if zones in _CHECKED_ZONES:
        return
    if not zones:
        raise _fail(owner, "zones", "expected at least 1 names, got 0")
    for i, z in enumerate(zones):
        if not is_valid_name(z):
            raise _fail(owner, f"zones[{i}]", f"expected a name of [A-Za-z0-9_-]+, got {z!r:.60}")
    if len(set(zones)) != len(zones):
        raise _fail(owner, "zones", f"duplicate names in {zones!r}")
    if len(_CHECKED_ZONES) < _CHECKED_MAX:
        _CHECKED_ZONES.add(zones)


# --- the messages -------------------------------------------------------------------------------


class _Wire(msgspec.Struct, array_like=True, frozen=True, gc=False):
    """Base of the top-level messages: encoding, decoding, the receiver's length checks."""

    TYPE: ClassVar[str]

    @property
    def type_name(self) -> str:
        """The type name (``"state"``, ``"plan"``, ...); the wire tag is ``tag_of(type_name)``."""
        return self.TYPE

    def to_bytes(self) -> bytes:
        """Encode as ``[tag, fields...]``."""
        return _encode(self)

    @classmethod
    def from_bytes(cls, data: bytes, *, n_zones: int | None = None, n_pred: int | None = None) -> Self:
        """Decode and validate a message of this type; see ``decode``."""
        return decode(cls, data, n_zones=n_zones, n_pred=n_pred)

    def check(self, n_zones: int | None, n_pred: int | None) -> None:
        """Check lengths against the receiver's expectation (what each one fixes is in the class
        docstring, "Decoding"); raise ``MessageError``. ``None`` checks nothing."""


class State(_Wire, tag=tag_of("state"), frozen=True):
    """Plant state at step ``k``; plant -> everyone, on ``keys.plant_state``.

    Attributes
    ----------
    run : int
        The plant's run id (``new_run_id``).
    k : int
        Step index, >= 0.
    t_s : float
        Time of step ``k`` [s] (simulation time, or wall time of a real building).
    zones : tuple of str, (n_zones,)
        Zone names, unique, >= 1; the order of every per-zone tuple.
    t_room_c : tuple of float, (n_zones,)
        Measured room temperatures at t_k [°C].
    t_out_forecast_c : tuple of float, (n_forecast,), n_forecast >= 1
        ``[0]`` is the outdoor temperature held over [t_k, t_k+1) [°C], then the forecast for the
        following steps (``[j]`` held over [t_k+j, t_k+j+1)).

    Decoding: ``n_zones`` fixes len(zones); ``n_pred`` is a *minimum* forecast length (a longer
    forecast is fine: the receiver takes what its horizon needs).
    """

    TYPE: ClassVar[str] = "state"
    run: RunId
    k: Step
    t_s: float
    zones: tuple[str, ...]  # names: checked in __post_init__ (cached)
    t_room_c: tuple[float, ...]
    t_out_forecast_c: tuple[float, ...]

    def __post_init__(self) -> None:
        _zone_names("State", self.zones)
        room, fc = self.t_room_c, self.t_out_forecast_c
        total = self.t_s + sum(room) + sum(fc)
        if len(room) == len(self.zones) and fc and total - total == 0.0:
            return  # the well-formed case in one test; else find what is wrong
        o = "State"
        _finite(o, "t_s", self.t_s)
        _same_len(o, "t_room_c", len(room), len(self.zones), "one per zone")
        _finite_seq(o, "t_room_c", room)
        _finite_seq(o, "t_out_forecast_c", fc, min_len=1)

    def check(self, n_zones: int | None, n_pred: int | None) -> None:
        if n_zones is not None:
            _same_len("State", "zones", len(self.zones), n_zones, "n_zones")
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


class Plan(_Wire, tag=tag_of("plan"), frozen=True):
    """One zone's predicted trajectory at step ``k``; zone -> neighbours, on ``keys.zone_plan``.

    Attributes
    ----------
    run : int
        The run id of the ``State`` this plan answers.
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
    run: RunId
    zone: Name
    k: Step
    t_room_c: float
    t_pred_c: tuple[float, ...]

    def __post_init__(self) -> None:
        _finite("Plan", "t_room_c", self.t_room_c)
        _finite_seq("Plan", "t_pred_c", self.t_pred_c, min_len=1)

    def check(self, n_zones: int | None, n_pred: int | None) -> None:
        if n_pred is not None:
            _same_len("Plan", "t_pred_c", len(self.t_pred_c), n_pred, "n_pred")


class Command(_Wire, tag=tag_of("command"), frozen=True):
    """One zone's actuator command for step ``k``; zone -> plant, on ``keys.zone_command``.

    Also what every zone controller returns for a step (with ``run = NO_RUN``; the node stamps the
    run), and the definition the time series is derived from: the fields after ``k`` are the
    command's body (``BODY_FIELDS``), recorded per zone and step (plant_sim.timeseries).

    Attributes
    ----------
    run : int
        The run id of the ``State`` this command answers (``NO_RUN`` before the node stamps it).
    zone : str
        Sending zone (must equal the zone of the key).
    k : int
        Step the command applies to (held over [t_k, t_k+1)), >= 0.
    t_supply_c : float
        Supply-air temperature Tu [°C]: the physical input.
    v : float
        Decoupled (virtual) input v of eq. 4 [°C]; the model input in every mode.
    mode : str
        Non-empty: ``gpc``, ``gpc-dist`` (Λu = 0, eq. 11), ``gpc-nodec``, ``pid``, ``central``, ...
    shift : int
        Occupancy reference shift chosen (eq. 15) [steps]: > 0 earlier, < 0 delayed.
    qp_status : str
        Solver outcome: ``skipped`` (the unconstrained move met every limit), ``solved``, ...
    v_min, v_max : float
        Limits on v for this step (from the Tu limits through eq. 4) [°C].
    active : int
        Bitmask of the constraints active in the solution, >= 0 (zone_controller.limits).
    stale : int
        Neighbour plans that were missing or late this step, >= 0.
    compute_s : float
        Controller compute time of this step [s], >= 0.

    Decoding: ``n_zones`` and ``n_pred`` are ignored.
    """

    TYPE: ClassVar[str] = "command"
    run: RunId
    zone: Name
    k: Step
    t_supply_c: float
    v: float
    mode: Annotated[str, msgspec.Meta(min_length=1)]
    shift: int
    qp_status: str
    v_min: float
    v_max: float
    active: Count
    stale: Count
    compute_s: float

    def __post_init__(self) -> None:
        _finite("Command", "t_supply_c, v, v_min, v_max, compute_s", self.t_supply_c, self.v,
                self.v_min, self.v_max, self.compute_s)  # fmt: skip
        if self.compute_s < 0.0:
            raise _fail("Command", "compute_s", f"must be >= 0, got {self.compute_s}")


class HistoryRow(msgspec.Struct, array_like=True, frozen=True, gc=False):
    """One recorded plant step inside ``History`` (not sent on its own; no tag).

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
        The outdoor forecast the plant sent in ``State(k)`` (``[0] == t_out_c``), so that a restarted
        controller replays exactly what it would have seen. ``()`` when absent: the receiver then
        assumes a persistent forecast.
    """

    k: Step
    t_room_c: tuple[float, ...]
    t_out_c: float
    t_supply_c: tuple[float, ...]
    v: tuple[float, ...]
    mode: tuple[str, ...]
    t_out_forecast_c: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        o = "HistoryRow"
        _finite_seq(o, "t_room_c", self.t_room_c, min_len=1)
        _finite(o, "t_out_c", self.t_out_c)
        n = len(self.t_room_c)
        for name in ("t_supply_c", "v", "mode"):
            _same_len(o, name, len(getattr(self, name)), n, "len(t_room_c)")
        _finite_seq(o, "t_supply_c", self.t_supply_c)
        _finite_seq(o, "v", self.v)
        _finite_seq(o, "t_out_forecast_c", self.t_out_forecast_c)


class History(_Wire, tag=tag_of("history"), frozen=True):
    """Reply of the ``keys.plant_history`` queryable: the recorded steps of one run, for a resync.

    Attributes
    ----------
    run : int
        The run these steps belong to.
    zones : tuple of str, (n_zones,)
        Zone names, the order of every per-zone tuple in ``rows``.
    rows : tuple of HistoryRow, (n_rows,)
        Steps with strictly increasing ``k``, each with one value per zone (may be empty).

    Decoding: ``n_zones`` fixes len(zones) (and so every row's length); ``n_pred`` is the minimum
    length of a row's forecast when it has one.
    """

    TYPE: ClassVar[str] = "history"
    run: RunId
    zones: tuple[str, ...]  # names: checked in __post_init__
    rows: tuple[HistoryRow, ...]

    def __post_init__(self) -> None:
        o = "History"
        _zone_names(o, self.zones)
        n = len(self.zones)
        prev = -1
        for i, row in enumerate(self.rows):
            _same_len(o, f"rows[{i}]", len(row.t_room_c), n, "one value per zone")
            if row.k <= prev:
                raise _fail(o, f"rows[{i}].k", f"steps must increase, got {prev} then {row.k}")
            prev = row.k

    def check(self, n_zones: int | None, n_pred: int | None) -> None:
        if n_zones is not None:
            _same_len("History", "zones", len(self.zones), n_zones, "n_zones")
        if n_pred is not None:
            for i, row in enumerate(self.rows):
                n_fc = len(row.t_out_forecast_c)
                if 0 < n_fc < n_pred:
                    raise _fail(
                        "History",
                        f"rows[{i}].t_out_forecast_c",
                        f"expected none or >= n_pred={n_pred}, got {n_fc}",
                    )


class ScenarioReply(_Wire, tag=tag_of("scenario"), frozen=True):
    """Reply of the ``keys.scenario`` queryable: the scenario a remote zone needs.

    Attributes
    ----------
    name : str
        Scenario name, non-empty.
    toml : str
        The full scenario as TOML text (parsed and validated by the receiver; a zone does not read a
        weather file it names: ``parse_scenario(..., weather=False)``).

    Decoding: ``n_zones`` and ``n_pred`` are ignored.
    """

    TYPE: ClassVar[str] = "scenario"
    name: Annotated[str, msgspec.Meta(min_length=1)]
    toml: str


Message = State | Plan | Command | History | ScenarioReply
"""Any top-level message."""

MESSAGE_TYPES: Final[dict[str, type[State | Plan | Command | History | ScenarioReply]]] = {
    c.TYPE: c for c in (State, Plan, Command, History, ScenarioReply)
}
"""Type name -> message class (the wire tag is ``tag_of(name)``)."""

_HEADER: Final = ("run", "zone", "k")
BODY_FIELDS: Final[tuple[str, ...]] = tuple(f for f in Command.__struct_fields__ if f not in _HEADER)
"""The command's body: what a zone decides for a step, recorded per zone in the time series."""
_TYPES: Final = {f.name: f.type for f in msgspec.structs.fields(Command)}
TEXT_BODY_FIELDS: Final[tuple[str, ...]] = tuple(
    f for f in BODY_FIELDS if _TYPES[f] is str or getattr(_TYPES[f], "__origin__", None) is str
)
"""The body's text fields (``mode``, ``qp_status``)."""
NUMERIC_BODY_FIELDS: Final[tuple[str, ...]] = tuple(f for f in BODY_FIELDS if f not in TEXT_BODY_FIELDS)
"""The body's numeric fields, in field order (``t_supply_c``, ``v``, ``shift``, ...)."""


# --- encoding and decoding ----------------------------------------------------------------------

_encode: Final = msgspec.msgpack.Encoder().encode
_DECODERS: Final[dict[type, msgspec.msgpack.Decoder[Any]]] = {
    cls: msgspec.msgpack.Decoder(cls) for cls in MESSAGE_TYPES.values()
}
_ANY: Final = msgspec.msgpack.Decoder(Message)
_RAW: Final = msgspec.msgpack.Decoder()

M = TypeVar("M", bound=_Wire)


def _explain(data: bytes, exc: msgspec.DecodeError, expected: str | None) -> MessageError:
    """A precise ``MessageError`` for a payload msgspec refused (the error path only)."""
    try:
        doc = _RAW.decode(data)
    except (msgspec.DecodeError, RecursionError):  # (nested too deep for a generic decode)
        return MessageError(f"not a msgpack document we can read ({exc})")
    if not isinstance(doc, list) or not doc:
        return MessageError(f"expected a msgpack array [tag, ...], got {type(doc).__name__} {doc!r:.60}")
    tag = doc[0]
    if isinstance(tag, str) and "/" in tag:
        name, _, version = tag.partition("/")
        if version != str(SCHEMA_VERSION):
            return MessageError(
                f"unsupported schema version {version!r:.20} (this side speaks {SCHEMA_VERSION})"
            )
        if name not in MESSAGE_TYPES:
            return MessageError(f"unknown message type {name!r:.40} (known: {', '.join(MESSAGE_TYPES)})")
        if expected is not None and name != expected:
            return MessageError(f"expected a {expected!r} message, got {name!r}")
    elif isinstance(tag, int) and not isinstance(tag, bool):  # schema versions 1 and 2: [v, "type", ...]
        return MessageError(f"unsupported schema version {tag!r:.20} (this side speaks {SCHEMA_VERSION})")
    else:
        return MessageError(f'expected a tag "<type>/{SCHEMA_VERSION}" first, got {tag!r:.40}')
    where = expected.capitalize() if expected else name.capitalize()
    return MessageError(f"{where}: {exc}")


def decode(cls: type[M], data: bytes, *, n_zones: int | None = None, n_pred: int | None = None) -> M:
    """Decode and validate a message of type ``cls``.

    Parameters
    ----------
    cls : type
        ``State``, ``Plan``, ``Command``, ``History`` or ``ScenarioReply``.
    data : bytes
        The payload as received.
    n_zones, n_pred : int, optional
        Expected lengths, when the receiver knows them (see the class docstring, "Decoding").

    Raises
    ------
    MessageError
        On any malformed or unexpected content (see the module docstring).
    """
    try:
        msg: M = _DECODERS[cls].decode(data)
    except RecursionError:  # arrays nested too deep (even among ignored trailing items)
        raise MessageError(f"{cls.TYPE}: arrays nested too deep") from None
    except (msgspec.DecodeError, MessageError) as exc:
        if isinstance(exc, MessageError):
            raise
        cause = exc.__cause__  # a MessageError raised in __post_init__ is wrapped by msgspec
        if isinstance(cause, MessageError):
            raise MessageError(str(cause)) from None
        raise _explain(data, exc, cls.TYPE) from None
    except TypeError as exc:  # not bytes-like
        raise MessageError(f"expected bytes, got {type(data).__name__}") from exc
    if n_zones is not None or n_pred is not None:
        msg.check(n_zones, n_pred)
    return msg


def decode_any(data: bytes, *, n_zones: int | None = None, n_pred: int | None = None) -> Message:
    """Decode a message of any type (by its tag) and validate it; raises ``MessageError``."""
    try:
        msg: Message = _ANY.decode(data)
    except RecursionError:
        raise MessageError("arrays nested too deep") from None
    except msgspec.DecodeError as exc:
        cause = exc.__cause__
        if isinstance(cause, MessageError):
            raise MessageError(str(cause)) from None
        raise _explain(data, exc, None) from None
    except TypeError as exc:
        raise MessageError(f"expected bytes, got {type(data).__name__}") from exc
    msg.check(n_zones, n_pred)
    return msg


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
        return decode(cls, data, n_zones=n_zones, n_pred=n_pred)
    except MessageError as exc:
        drops.drop(f"bad {cls.TYPE}", str(exc))
        return None
