"""The codec's fast paths (``State/Plan/Command.encode`` and ``decode_state/plan/command``) are
exactly the validating path: the same bytes, equal objects, and the same errors for bad input."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from building.errors import MessageError
from building.wire.messages import (
    SCHEMA_VERSION,
    Command,
    Plan,
    State,
    decode_command,
    decode_plan,
    decode_state,
)

ZONES = ("central", "west", "east")
values = st.floats(allow_nan=True, allow_infinity=True, width=64)
int_like = st.one_of(st.integers(min_value=-3, max_value=2**40), st.booleans())
fields_cmd = tuple(f.name for f in dataclasses.fields(Command))


def _slow_decode(cls: type[Any], data: bytes) -> Any:
    """Decode through the constructor only (what the fast path must agree with)."""
    doc = msgpack.unpackb(data)  # [v, type, fields in order]
    body = dict(zip([f.name for f in dataclasses.fields(cls)], doc[2:], strict=False))
    return cls(**body)


def _same_outcome(fast: Any, slow: Any) -> None:
    """Both calls give equal results, or both raise MessageError with the same message."""
    want, error = None, None
    try:
        want = slow()
    except MessageError as exc:
        error = str(exc)
    if error is None:
        assert fast() == want
        return
    with pytest.raises(MessageError) as got:
        fast()
    assert str(got.value) == error


@given(
    k=int_like,
    t_s=values,
    room=st.lists(values, min_size=0, max_size=4),
    fc=st.lists(values, min_size=0, max_size=5),
    as_array=st.booleans(),
)
def test_state_encode_equals_constructor(
    k: int, t_s: float, room: list[float], fc: list[float], as_array: bool
) -> None:
    zones = ZONES[: max(1, len(room))]
    r: Any = np.array(room, dtype=float) if as_array else room
    f: Any = np.array(fc, dtype=float) if as_array else fc
    _same_outcome(lambda: State.encode(k, t_s, zones, r, f), lambda: State(k, t_s, zones, r, f).to_bytes())


@given(
    zone=st.sampled_from(["west", "bad zone", "", "w€st"]),
    k=int_like,
    t_room=st.one_of(values, st.integers(-5, 5)),
    pred=st.lists(values, min_size=0, max_size=6),
    as_array=st.booleans(),
)
def test_plan_encode_equals_constructor(
    zone: str, k: int, t_room: float, pred: list[float], as_array: bool
) -> None:
    p: Any = np.array(pred, dtype=float) if as_array else pred
    _same_outcome(lambda: Plan.encode(zone, k, t_room, p), lambda: Plan(zone, k, t_room, p).to_bytes())


@given(
    floats=st.lists(st.one_of(values, st.integers(-3, 3)), min_size=5, max_size=5),
    ints=st.lists(int_like, min_size=4, max_size=4),
    mode=st.sampled_from(["gpc", "", "pid"]),
)
def test_command_encode_equals_constructor(floats: list[Any], ints: list[Any], mode: str) -> None:
    t_supply, v, v_min, v_max, compute = floats
    k, shift, active, stale = ints
    vals = ("west", k, t_supply, v, mode, shift, "skipped", v_min, v_max, active, stale, compute)
    _same_outcome(lambda: Command.encode(*vals), lambda: Command(*vals).to_bytes())


_FIELDS = {"state": State, "plan": Plan, "command": Command}


def _envelope(type_name: str, body: dict[str, Any], version: Any = SCHEMA_VERSION) -> bytes:
    """``[v, type, fields in order]``; a field missing from ``body`` shortens the array from there."""
    values = []
    for f in dataclasses.fields(_FIELDS[type_name]):
        if f.name not in body:
            break
        values.append(body[f.name])
    return msgpack.packb([version, type_name, *values])


@given(
    k=int_like,
    t_s=st.one_of(values, st.integers(0, 9)),
    room=st.lists(st.one_of(values, st.integers(0, 9)), min_size=0, max_size=4),
    fc=st.lists(values, min_size=0, max_size=4),
    zones=st.sampled_from([list(ZONES), ["a", "a", "b"], ["x y", "b", "c"], []]),
)
def test_state_decode_fast_equals_slow(
    k: int, t_s: float, room: list[Any], fc: list[float], zones: list[str]
) -> None:
    data = _envelope("state", {"k": k, "t_s": t_s, "zones": zones, "t_room_c": room, "t_out_forecast_c": fc})
    _same_outcome(lambda: State.from_bytes(data), lambda: _slow_decode(State, data))


@given(
    k=int_like,
    t_room=st.one_of(values, st.integers(0, 9)),
    pred=st.lists(st.one_of(values, st.integers(0, 9)), min_size=0, max_size=4),
    zone=st.sampled_from(["west", "", "a/b"]),
)
def test_plan_decode_fast_equals_slow(k: int, t_room: float, pred: list[Any], zone: str) -> None:
    data = _envelope("plan", {"zone": zone, "k": k, "t_room_c": t_room, "t_pred_c": pred})
    _same_outcome(lambda: Plan.from_bytes(data), lambda: _slow_decode(Plan, data))


@given(
    floats=st.lists(st.one_of(values, st.integers(-3, 3)), min_size=5, max_size=5),
    ints=st.lists(int_like, min_size=4, max_size=4),
    mode=st.sampled_from(["gpc", ""]),
)
def test_command_decode_fast_equals_slow(floats: list[Any], ints: list[Any], mode: str) -> None:
    t_supply, v, v_min, v_max, compute = floats
    k, shift, active, stale = ints
    vals = ("west", k, t_supply, v, mode, shift, "skipped", v_min, v_max, active, stale, compute)
    data = _envelope("command", dict(zip(fields_cmd, vals, strict=True)))
    _same_outcome(lambda: Command.from_bytes(data), lambda: _slow_decode(Command, data))


def test_fast_paths_are_taken_and_round_trip() -> None:
    """A clean message (numpy arrays from the controller) round-trips to plain tuples of floats."""
    pred = np.linspace(20.0, 21.0, 7)
    Plan("west", 0, 20.0, pred)  # caches the zone name as valid
    p = Plan.from_bytes(Plan.encode("west", 3, 20.5, pred), n_pred=7)
    assert p == Plan("west", 3, 20.5, tuple(pred.tolist()))
    assert type(p.t_pred_c) is tuple
    assert all(type(x) is float for x in p.t_pred_c)
    st_ = State.from_bytes(State.encode(2, 1000.0, ZONES, np.array([20.0, 21.0, 22.0]), np.full(4, 5.0)))
    assert st_.zones == ZONES
    assert st_.t_room_c == (20.0, 21.0, 22.0)
    assert math.isclose(st_.t_out_c, 5.0)
    with pytest.raises(MessageError, match="finite"):
        Plan.encode("west", 3, 20.5, np.array([20.0, np.nan]))


@given(
    k=int_like,
    t_s=st.one_of(values, st.integers(0, 9)),
    room=st.lists(st.one_of(values, st.integers(0, 9)), min_size=0, max_size=4),
    fc=st.lists(values, min_size=0, max_size=5),
    zones=st.sampled_from([list(ZONES), ["a", "a", "b"], ["x y", "b", "c"], [], ["west"]]),
    version=st.sampled_from([SCHEMA_VERSION, SCHEMA_VERSION + 1, True]),
)
def test_decode_state_equals_from_bytes(
    k: int, t_s: float, room: list[Any], fc: list[float], zones: list[str], version: Any
) -> None:
    State(0, 0.0, ZONES, [20.0] * 3, [5.0])  # caches the zone tuple as valid
    body = {"k": k, "t_s": t_s, "zones": zones, "t_room_c": room, "t_out_forecast_c": fc}
    data = _envelope("state", body, version)
    _same_outcome(lambda: decode_state(data, 3, 2), lambda: State.from_bytes(data, n_zones=3, n_pred=2))


@given(
    k=int_like,
    t_room=st.one_of(values, st.integers(0, 9)),
    pred=st.lists(st.one_of(values, st.integers(0, 9)), min_size=0, max_size=4),
    zone=st.sampled_from(["west", "", "a/b"]),
    type_name=st.sampled_from(["plan", "state"]),
)
def test_decode_plan_equals_from_bytes(
    k: int, t_room: float, pred: list[Any], zone: str, type_name: str
) -> None:
    Plan("west", 0, 20.0, [1.0])
    body = {"zone": zone, "k": k, "t_room_c": t_room, "t_pred_c": pred}
    data = msgpack.packb([SCHEMA_VERSION, type_name, *body.values()])
    _same_outcome(lambda: decode_plan(data, 3), lambda: Plan.from_bytes(data, n_pred=3))


@given(
    floats=st.lists(st.one_of(values, st.integers(-3, 3)), min_size=5, max_size=5),
    ints=st.lists(int_like, min_size=4, max_size=4),
    mode=st.sampled_from(["gpc", ""]),
    drop=st.sampled_from([None, "zone", "compute_s"]),
)
def test_decode_command_equals_from_bytes(
    floats: list[Any], ints: list[Any], mode: str, drop: str | None
) -> None:
    t_supply, v, v_min, v_max, compute = floats
    k, shift, active, stale = ints
    vals = ("west", k, t_supply, v, mode, shift, "skipped", v_min, v_max, active, stale, compute)
    body = dict(zip(fields_cmd, vals, strict=True))
    if drop:
        del body[drop]
    data = _envelope("command", body)
    _same_outcome(lambda: decode_command(data), lambda: Command.from_bytes(data))


@pytest.mark.parametrize(
    "junk", [b"", b"\x00\x01garbage", msgpack.packb([1, 2, 3]), msgpack.packb({"v": SCHEMA_VERSION})]
)
def test_decoders_raise_message_error_on_junk(junk: bytes) -> None:
    for decode in (lambda d: decode_state(d, 3, 1), lambda d: decode_plan(d, 3), decode_command):
        with pytest.raises(MessageError):
            decode(junk)


def test_one_frame_decoders_take_the_fast_path_on_clean_messages(monkeypatch: pytest.MonkeyPatch) -> None:
    """Clean messages never reach the validating path, and give what it would give."""
    st_b = State.encode(4, 2000.0, ZONES, np.array([20.0, 21.0, 22.0]), np.full(5, 3.0))
    pl_b = Plan.encode("west", 4, 20.5, np.linspace(20.0, 21.0, 3))
    cm_b = Command.encode("west", 4, 25.0, 24.0, "gpc", -2, "skipped", 15.0, 35.0, 0, 1, 1e-5)
    want = (State.from_bytes(st_b), Plan.from_bytes(pl_b), Command.from_bytes(cm_b))

    def forbidden(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the validating path was taken")

    for cls in (State, Plan, Command):
        monkeypatch.setattr(cls, "from_bytes", forbidden)
    got = (decode_state(st_b, 3, 5), decode_plan(pl_b, 3), decode_command(cm_b))
    assert got == want
