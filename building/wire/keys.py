"""Zenoh key expressions of the zonempc protocol, built in one place.

Every key starts with ``zonempc/<building>/``. Concrete keys (no wildcard)::

    zonempc/<building>/plant/state              State, plant -> all
    zonempc/<building>/plant/history            queryable: History (``?since=<k>``)
    zonempc/<building>/scenario                 queryable: ScenarioReply
    zonempc/<building>/zone/<zone>/plan         Plan, zone -> neighbours
    zonempc/<building>/zone/<zone>/command      Command, zone -> plant
    zonempc/<building>/zone/<zone>/telemetry    free-form diagnostics of one zone
    zonempc/<building>/alive/<role>/<id>        liveliness token, role in ROLES

Building names, zone names and ids match ``[A-Za-z0-9_-]+``; anything else (empty, ``/``, ``*``,
``$``, spaces, ...) raises ``ValueError``, so a name can never inject a wildcard or an extra chunk.
This module knows nothing of Zenoh itself: it returns plain strings.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Final, TypeGuard

__all__ = [
    "PREFIX",
    "ROLES",
    "ZONE_KINDS",
    "alive",
    "alive_of",
    "all_alive",
    "all_commands",
    "all_plans",
    "all_telemetry",
    "building_of",
    "check_name",
    "everything",
    "history_selector",
    "is_valid_name",
    "parse_since",
    "plant_history",
    "plant_state",
    "scenario",
    "zone_command",
    "zone_of",
    "zone_plan",
    "zone_telemetry",
]

PREFIX: Final = "zonempc"
"""First chunk of every key expression of the protocol."""

ROLES: Final = ("plant", "zone", "orchestrator")
"""Roles that may declare a liveliness token under ``alive/<role>/<id>``."""

ZONE_KINDS: Final = ("plan", "command", "telemetry")
"""Last chunk of the per-zone keys ``zone/<zone>/<kind>``."""

_NAME_RE: Final = re.compile(r"[A-Za-z0-9_-]+")


def is_valid_name(name: object) -> TypeGuard[str]:
    """Return whether ``name`` is a valid building name, zone name or id (``[A-Za-z0-9_-]+``)."""
    return isinstance(name, str) and _NAME_RE.fullmatch(name) is not None


def check_name(name: object, what: str = "name") -> str:
    """Return ``name`` unchanged if it is valid, else raise ``ValueError``.

    Parameters
    ----------
    name : object
        Candidate building name, zone name or id.
    what : str
        What the name is, for the error message (``"building"``, ``"zone"``, ...).

    Raises
    ------
    ValueError
        If ``name`` is not a non-empty ``str`` of ``[A-Za-z0-9_-]``.
    """
    if not is_valid_name(name):
        raise ValueError(f"invalid {what} name {name!r}: expected a non-empty string of [A-Za-z0-9_-]")
    return name


def _root(building: str) -> str:
    return f"{PREFIX}/{check_name(building, 'building')}"


def _check_role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"invalid role {role!r}: expected one of {', '.join(ROLES)}")
    return role


# --- concrete keys ---------------------------------------------------------------------------


def plant_state(building: str) -> str:
    """Key of the plant's ``State`` publication: ``zonempc/<building>/plant/state``."""
    return f"{_root(building)}/plant/state"


def plant_history(building: str) -> str:
    """Key of the plant's history queryable: ``zonempc/<building>/plant/history``."""
    return f"{_root(building)}/plant/history"


def scenario(building: str) -> str:
    """Key of the scenario queryable: ``zonempc/<building>/scenario``."""
    return f"{_root(building)}/scenario"


def zone_plan(building: str, zone: str) -> str:
    """Key of one zone's ``Plan``: ``zonempc/<building>/zone/<zone>/plan``."""
    return f"{_root(building)}/zone/{check_name(zone, 'zone')}/plan"


def zone_command(building: str, zone: str) -> str:
    """Key of one zone's ``Command``: ``zonempc/<building>/zone/<zone>/command``."""
    return f"{_root(building)}/zone/{check_name(zone, 'zone')}/command"


def zone_telemetry(building: str, zone: str) -> str:
    """Key of one zone's telemetry: ``zonempc/<building>/zone/<zone>/telemetry``."""
    return f"{_root(building)}/zone/{check_name(zone, 'zone')}/telemetry"


def alive(building: str, role: str, ident: str) -> str:
    """Key of a liveliness token: ``zonempc/<building>/alive/<role>/<ident>``.

    Parameters
    ----------
    building : str
        Building name.
    role : str
        One of ``ROLES`` (``"plant"``, ``"zone"``, ``"orchestrator"``).
    ident : str
        Id of the process within its role (the zone name for a zone controller).
    """
    return f"{_root(building)}/alive/{_check_role(role)}/{check_name(ident, 'id')}"


def history_selector(building: str, since: int = 0) -> str:
    """Selector of a history query: ``zonempc/<building>/plant/history?since=<since>``.

    Raises
    ------
    ValueError
        If ``since`` is not an ``int >= 0``.
    """
    if isinstance(since, bool) or not isinstance(since, int) or since < 0:
        raise ValueError(f"since must be an int >= 0, got {since!r}")
    return f"{plant_history(building)}?since={since}"


# --- wildcards -------------------------------------------------------------------------------


def all_plans(building: str) -> str:
    """Every zone's plan: ``zonempc/<building>/zone/*/plan``."""
    return f"{_root(building)}/zone/*/plan"


def all_commands(building: str) -> str:
    """Every zone's command: ``zonempc/<building>/zone/*/command``."""
    return f"{_root(building)}/zone/*/command"


def all_telemetry(building: str) -> str:
    """Every zone's telemetry: ``zonempc/<building>/zone/*/telemetry``."""
    return f"{_root(building)}/zone/*/telemetry"


def all_alive(building: str, role: str | None = None) -> str:
    """Liveliness tokens: ``zonempc/<building>/alive/<role>/*``, or ``.../alive/*/*`` for every role."""
    return f"{_root(building)}/alive/{'*' if role is None else _check_role(role)}/*"


def everything(building: str) -> str:
    """Every key of one building: ``zonempc/<building>/**``."""
    return f"{_root(building)}/**"


# --- parsers ---------------------------------------------------------------------------------


def _chunks(key: str) -> list[str] | None:
    if not isinstance(key, str):
        return None
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not all(is_valid_name(p) for p in parts[1:]):
        return None
    return parts


def building_of(key: str) -> str | None:
    """Return the building of a concrete zonempc key, or ``None`` if ``key`` is not one."""
    parts = _chunks(key)
    return None if parts is None else parts[1]


_ZONE_OF: dict[str, str | None] = {}  # zone_of results: the same few keys arrive every step
_ZONE_OF_MAX: Final = 4096


def zone_of(key: str) -> str | None:
    """Return the zone a concrete key belongs to, or ``None``.

    Recognises ``zonempc/<b>/zone/<zone>/{plan,command,telemetry}`` and the zone-controller
    liveliness token ``zonempc/<b>/alive/zone/<zone>``. Wildcards, foreign prefixes, invalid names
    and unknown kinds give ``None``; this never raises. Results are cached (bounded).
    """
    try:
        return _ZONE_OF[key]
    except (KeyError, TypeError):  # TypeError: an unhashable non-str
        pass
    zone = _zone_of(key)
    if type(key) is str and len(_ZONE_OF) < _ZONE_OF_MAX:
        _ZONE_OF[key] = zone
    return zone


def _zone_of(key: str) -> str | None:
    parts = _chunks(key)
    if parts is None or len(parts) != 5:
        return None
    if parts[2] == "zone" and parts[4] in ZONE_KINDS:
        return parts[3]
    if parts[2] == "alive" and parts[3] == "zone":
        return parts[4]
    return None


def alive_of(key: str) -> tuple[str, str] | None:
    """Return ``(role, id)`` of a liveliness key ``zonempc/<b>/alive/<role>/<id>``, or ``None``."""
    parts = _chunks(key)
    if parts is None or len(parts) != 5 or parts[2] != "alive" or parts[3] not in ROLES:
        return None
    return parts[3], parts[4]


def parse_since(parameters: Mapping[str, str] | str | None) -> int:
    """Return the ``since`` step of a history query (0 when absent).

    Parameters
    ----------
    parameters : mapping, str or None
        The query parameters, as a mapping (``zenoh.Parameters`` works: it has ``get``) or as
        the raw text ``"since=12"``.

    Raises
    ------
    ValueError
        If ``since`` is present but not a decimal integer ``>= 0``.
    """
    value: str | None
    if parameters is None:
        value = None
    elif isinstance(parameters, str):
        value = None
        for item in parameters.split(";"):
            name, _, val = item.partition("=")
            if name.strip() == "since":
                value = val.strip()
    else:
        value = parameters.get("since")
    if value is None or value == "":
        return 0
    if not value.isascii() or not value.isdigit():
        raise ValueError(f"since must be a decimal integer >= 0, got {value!r}")
    return int(value)
