"""Wire messages: every message survives a round trip; every malformed payload raises MessageError."""

from __future__ import annotations

import contextlib
import logging
import math
import re
import threading
from typing import Any

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from building.errors import MessageError
from building.wire.drops import DropCounter
from building.wire.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    Command,
    History,
    HistoryRow,
    Plan,
    ScenarioReply,
    State,
    decode_any,
    new_run_id,
    tag_of,
    try_decode,
)

# --- strategies --------------------------------------------------------------------------------

names = st.from_regex(r"[A-Za-z0-9_-]{1,8}", fullmatch=True)
temps = st.floats(min_value=-60, max_value=80, allow_nan=False)
finite = st.floats(allow_nan=False, allow_infinity=False)
steps = st.integers(min_value=0, max_value=2**40)
counts = st.integers(min_value=0, max_value=2**31)
runs = st.integers(min_value=0, max_value=2**63 - 1)


@st.composite
def states(draw: st.DrawFn) -> State:
    zones = draw(st.lists(names, min_size=1, max_size=8, unique=True))
    return State(
        run=draw(runs),
        k=draw(steps),
        t_s=draw(finite),
        zones=tuple(zones),
        t_room_c=tuple(draw(st.lists(temps, min_size=len(zones), max_size=len(zones)))),
        t_out_forecast_c=tuple(draw(st.lists(temps, min_size=1, max_size=30))),
    )


plans = st.builds(
    Plan,
    run=runs,
    zone=names,
    k=steps,
    t_room_c=temps,
    t_pred_c=st.lists(temps, min_size=1, max_size=30).map(tuple),
)
commands = st.builds(
    Command,
    run=runs,
    zone=names,
    k=steps,
    t_supply_c=temps,
    v=finite,
    mode=st.sampled_from(["gpc", "gpc-dist", "pid", "failsafe"]),
    shift=st.integers(-15, 14),
    qp_status=st.text(max_size=20),
    v_min=finite,
    v_max=finite,
    active=counts,
    stale=st.integers(0, 10),
    compute_s=st.floats(min_value=0, max_value=10),
)
scenarios = st.builds(ScenarioReply, name=st.text(min_size=1, max_size=20), toml=st.text(max_size=200))


@st.composite
def histories(draw: st.DrawFn) -> History:
    zones = tuple(draw(st.lists(names, min_size=1, max_size=5, unique=True)))
    n = len(zones)
    ks = sorted(draw(st.sets(steps, max_size=6)))
    per_zone = st.lists(temps, min_size=n, max_size=n).map(tuple)
    rows = tuple(
        HistoryRow(
            k=k,
            t_room_c=draw(per_zone),
            t_out_c=draw(temps),
            t_supply_c=draw(per_zone),
            v=draw(per_zone),
            mode=tuple(draw(st.lists(st.sampled_from(["gpc", "failsafe"]), min_size=n, max_size=n))),
        )
        for k in ks
    )
    return History(run=draw(runs), zones=zones, rows=rows)


any_message = st.one_of(states(), plans, commands, histories(), scenarios)


# --- round trips -------------------------------------------------------------------------------


@given(states())
def test_state_round_trip(m: State) -> None:
    assert State.from_bytes(m.to_bytes(), n_zones=len(m.zones), n_pred=len(m.t_out_forecast_c)) == m


@given(plans)
def test_plan_round_trip(m: Plan) -> None:
    assert Plan.from_bytes(m.to_bytes(), n_pred=len(m.t_pred_c)) == m


@given(commands)
def test_command_round_trip(m: Command) -> None:
    assert Command.from_bytes(m.to_bytes()) == m


@given(histories())
def test_history_round_trip(m: History) -> None:
    assert History.from_bytes(m.to_bytes(), n_zones=len(m.zones)) == m


@given(scenarios)
def test_scenario_round_trip(m: ScenarioReply) -> None:
    assert ScenarioReply.from_bytes(m.to_bytes()) == m


@given(any_message)
def test_decode_any_round_trip(m: Any) -> None:
    assert decode_any(m.to_bytes()) == m


def test_decoded_values_are_plain_python() -> None:
    s = State(run=7, k=4, t_s=2000.0, zones=("a", "b"), t_room_c=(20.5, 21.0), t_out_forecast_c=(5, 5.5, 6.0))
    d = State.from_bytes(s.to_bytes())
    assert d == s
    assert type(d.k) is int
    assert all(type(x) is float for x in (d.t_s, *d.t_room_c, *d.t_out_forecast_c))  # 5 (an int) -> 5.0
    assert d.t_out_c == 5.0
    assert d.room("b") == 21.0
    with pytest.raises(KeyError):
        d.room("c")


def test_envelope_layout_is_documented_one() -> None:
    plan = Plan(run=9, zone="a", k=3, t_room_c=20.0, t_pred_c=(20.5, 21.0))
    doc = msgpack.unpackb(plan.to_bytes())
    assert doc == [f"plan/{SCHEMA_VERSION}", 9, "a", 3, 20.0, [20.5, 21.0]]  # [tag, fields in order]
    assert tag_of("plan") == doc[0]
    assert set(MESSAGE_TYPES) == {"state", "plan", "command", "history", "scenario"}


def test_protocol_page_lists_every_field_in_order() -> None:
    """docs/protocol.md's field tables are the messages' fields, in order (the page is the contract)."""
    from pathlib import Path

    page = (Path(__file__).parents[2] / "docs" / "protocol.md").read_text()
    for name, cls in [*MESSAGE_TYPES.items(), ("historyrow", HistoryRow)]:
        heading = f"### `{cls.__name__}`"
        assert heading in page, heading
        section = re.split(r"\n##+ ", page.split(heading, 1)[1], maxsplit=1)[0]
        documented = [
            cell.strip().strip("`")
            for line in section.splitlines()
            if line.startswith("| `")
            for cell in [line.split("|")[1]]
        ]
        # a row may document two fields at once ("`v_min`, `v_max`")
        flat = [f.strip().strip("`") for d in documented for f in d.split(",")]
        assert flat == list(cls.__struct_fields__), (name, flat)


def test_run_ids_are_fresh_and_never_no_run() -> None:
    ids = {new_run_id() for _ in range(1000)}
    assert len(ids) == 1000
    assert min(ids) >= 1
    assert max(ids) < 2**53


def test_ints_accepted_for_floats_and_unknown_fields_ignored() -> None:
    raw = [tag_of("plan"), 1, "a", 1, 20, [21], "a field added later"]
    plan = Plan.from_bytes(msgpack.packb(raw))
    assert plan == Plan(run=1, zone="a", k=1, t_room_c=20.0, t_pred_c=(21.0,))
    assert type(plan.t_room_c) is float


# --- malformed payloads ------------------------------------------------------------------------


def _positional(cls: Any, body: dict[str, Any]) -> list[Any]:
    """A body map as the wire's positional values: the fields present in field order, then extras."""
    names = list(cls.__struct_fields__)
    return [body[n] for n in names if n in body] + [v for k, v in body.items() if k not in names]


def _env(type_name: str, body: object, v: object = SCHEMA_VERSION) -> bytes:
    """An envelope ``["<type>/<v>", values...]``; a map body is laid out by the type's field order."""
    cls = MESSAGE_TYPES.get(type_name)
    if isinstance(body, dict) and cls is not None:
        if type_name == "history" and isinstance(body.get("rows"), list):
            rows = [_positional(HistoryRow, r) if isinstance(r, dict) else r for r in body["rows"]]
            body = {**body, "rows": rows}
        values = _positional(cls, body)
    else:
        values = list(body) if isinstance(body, list) else [body]
    return msgpack.packb([f"{type_name}/{v}", *values], use_bin_type=True)


PLAN = {"run": 5, "zone": "a", "k": 1, "t_room_c": 20.0, "t_pred_c": [21.0, 21.5]}
STATE = {
    "run": 5,
    "k": 1,
    "t_s": 500.0,
    "zones": ["a", "b"],
    "t_room_c": [20.0, 21.0],
    "t_out_forecast_c": [5.0],
}
CMD = {
    "run": 5,
    "zone": "a",
    "k": 1,
    "t_supply_c": 30.0,
    "v": 21.0,
    "mode": "gpc",
    "shift": 0,
    "qp_status": "solved",
    "v_min": 15.0,
    "v_max": 35.0,
    "active": 0,
    "stale": 0,
    "compute_s": 0.001,
}
ROW = {"k": 0, "t_room_c": [20.0, 21.0], "t_out_c": 5.0, "t_supply_c": [30.0, 30.0], "v": [1.0, 2.0]}
ROW |= {"mode": ["gpc", "gpc"]}
HIST = {"run": 5, "zones": ["a", "b"], "rows": [ROW]}


def _with(base: dict[str, Any], **changes: Any) -> dict[str, Any]:
    return {**base, **changes}


def _without(base: dict[str, Any], name: str) -> dict[str, Any]:
    return {k: v for k, v in base.items() if k != name}


MALFORMED: list[tuple[str, type, bytes, dict[str, int]]] = [
    # (id, class, payload, expected lengths)
    ("empty", Plan, b"", {}),
    ("random-bytes", Plan, bytes(range(256))[::7], {}),
    ("invalid-msgpack", Plan, b"\xc1", {}),
    ("truncated", Plan, _env("plan", PLAN)[:-3], {}),
    ("trailing-data", Plan, _env("plan", PLAN) + b"\x00", {}),
    ("a-map", Plan, msgpack.packb({"v": SCHEMA_VERSION, "type": "plan", "body": PLAN}), {}),
    ("not-a-map", Plan, msgpack.packb([1, 2, 3]), {}),
    ("a-scalar", Plan, msgpack.packb(42), {}),
    ("non-str-map-key", Plan, msgpack.packb({1: 2}), {}),
    ("no-version", Plan, msgpack.packb(["plan", *PLAN.values()]), {}),
    ("wrong-version", Plan, _env("plan", PLAN, v=SCHEMA_VERSION + 1), {}),
    ("version-2-envelope", Plan, msgpack.packb([2, "plan", *list(PLAN.values())[1:]]), {}),
    ("version-as-float", Plan, _env("plan", PLAN, v=float(SCHEMA_VERSION)), {}),
    ("version-as-bool", Plan, msgpack.packb([True, "plan", *PLAN.values()]), {}),
    ("unknown-type", Plan, _env("planz", PLAN), {}),
    ("tag-unhashable", Plan, msgpack.packb([["plan"], *PLAN.values()]), {}),
    ("missing-run", Plan, _env("plan", _without(PLAN, "run")), {}),
    ("negative-run", Plan, _env("plan", _with(PLAN, run=-1)), {}),
    ("run-as-float", State, _env("state", _with(STATE, run=5.0)), {}),
    ("other-type", Plan, _env("state", STATE), {}),
    ("body-not-map", Plan, _env("plan", [1, 2]), {}),
    ("no-body", Plan, msgpack.packb([tag_of("plan")]), {}),
    ("flat-fields", Plan, msgpack.packb({"v": SCHEMA_VERSION, "type": "plan", **PLAN}), {}),
    ("missing-field", Plan, _env("plan", _without(PLAN, "t_pred_c")), {}),
    ("missing-zone", Command, _env("command", _without(CMD, "zone")), {}),
    ("nan", Plan, _env("plan", _with(PLAN, t_room_c=math.nan)), {}),
    ("inf-in-list", Plan, _env("plan", _with(PLAN, t_pred_c=[21.0, math.inf])), {}),
    ("neg-inf", State, _env("state", _with(STATE, t_s=-math.inf)), {}),
    ("bool-as-int", Plan, _env("plan", _with(PLAN, k=True)), {}),
    ("bool-as-float", Command, _env("command", _with(CMD, v=False)), {}),
    ("float-as-int", Command, _env("command", _with(CMD, shift=1.0)), {}),
    ("str-as-float", Command, _env("command", _with(CMD, t_supply_c="30")), {}),
    ("none-as-float", Command, _env("command", _with(CMD, v_min=None)), {}),
    ("negative-k", Plan, _env("plan", _with(PLAN, k=-1)), {}),
    ("negative-stale", Command, _env("command", _with(CMD, stale=-2)), {}),
    ("negative-compute", Command, _env("command", _with(CMD, compute_s=-0.1)), {}),
    ("empty-mode", Command, _env("command", _with(CMD, mode="")), {}),
    ("bad-zone-name", Plan, _env("plan", _with(PLAN, zone="a/b")), {}),
    ("wildcard-zone", Command, _env("command", _with(CMD, zone="*")), {}),
    ("bytes-as-str", Command, _env("command", _with(CMD, mode=b"gpc")), {}),
    ("str-for-list", Plan, _env("plan", _with(PLAN, t_pred_c="21.0")), {}),
    ("map-for-list", Plan, _env("plan", _with(PLAN, t_pred_c={"a": 1})), {}),
    ("empty-prediction", Plan, _env("plan", _with(PLAN, t_pred_c=[])), {}),
    ("wrong-n-pred", Plan, _env("plan", PLAN), {"n_pred": 20}),
    ("nested-list-in-floats", Plan, _env("plan", _with(PLAN, t_pred_c=[[1.0], 2.0])), {}),
    ("state-lengths-mismatch", State, _env("state", _with(STATE, t_room_c=[20.0])), {}),
    ("state-wrong-n-zones", State, _env("state", STATE), {"n_zones": 3}),
    ("state-short-forecast", State, _env("state", STATE), {"n_pred": 4}),
    ("state-empty-forecast", State, _env("state", _with(STATE, t_out_forecast_c=[])), {}),
    ("state-no-zones", State, _env("state", _with(STATE, zones=[], t_room_c=[])), {}),
    ("state-duplicate-zones", State, _env("state", _with(STATE, zones=["a", "a"])), {}),
    ("state-zone-not-str", State, _env("state", _with(STATE, zones=["a", 2])), {}),
    ("state-bad-zone-name", State, _env("state", _with(STATE, zones=["a", "b c"])), {}),
    ("history-row-not-map", History, _env("history", _with(HIST, rows=[[1, 2]])), {}),
    ("history-row-missing", History, _env("history", _with(HIST, rows=[_without(ROW, "v")])), {}),
    ("history-row-short", History, _env("history", _with(HIST, rows=[_with(ROW, v=[1.0])])), {}),
    ("history-row-wrong-width", History, _env("history", _with(HIST, zones=["a"])), {}),
    ("history-k-not-increasing", History, _env("history", _with(HIST, rows=[ROW, ROW])), {}),
    ("history-wrong-n-zones", History, _env("history", HIST), {"n_zones": 6}),
    (
        "history-short-forecast",
        History,
        _env("history", _with(HIST, rows=[_with(ROW, t_out_forecast_c=[1.0])])),
        {"n_pred": 3},
    ),
    ("history-nested-garbage", History, _env("history", _with(HIST, rows={"k": [{"x": [None]}]})), {}),
    ("history-mode-not-str", History, _env("history", _with(HIST, rows=[_with(ROW, mode=[1, 2])])), {}),
    ("scenario-empty-name", ScenarioReply, _env("scenario", {"name": "", "toml": ""}), {}),
    ("scenario-toml-bytes", ScenarioReply, _env("scenario", {"name": "x", "toml": b"a=1"}), {}),
    ("deep-nesting", Plan, b"\x91" * 100_000 + b"\x00", {}),
    # deep nesting among the trailing items a receiver ignores (review: a RecursionError escaped)
    ("deep-trailing", Command, bytes([0x9F]) + _env("command", CMD)[1:] + b"\x91" * 1000 + b"\xc0", {}),
    ("zone-name-newline", Plan, _env("plan", _with(PLAN, zone="west\n")), {}),
    ("command-zone-newline", Command, _env("command", _with(CMD, zone="west\n")), {}),
]


def test_malformed_table_bases_are_valid() -> None:
    """The table's valid bases decode, so each row fails for the one reason it names."""
    assert Plan.from_bytes(_env("plan", PLAN), n_pred=2).k == 1
    assert State.from_bytes(_env("state", STATE), n_zones=2, n_pred=1).zones == ("a", "b")
    assert Command.from_bytes(_env("command", CMD)).mode == "gpc"
    assert len(History.from_bytes(_env("history", HIST), n_zones=2).rows) == 1


@pytest.mark.parametrize(("case", "cls", "payload", "lengths"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_raises_message_error(case: str, cls: Any, payload: bytes, lengths: dict[str, int]) -> None:
    with pytest.raises(MessageError):
        cls.from_bytes(payload, **lengths)
    if case != "other-type":  # a valid State is a fine message for decode_any
        with pytest.raises(MessageError):
            decode_any(payload, **lengths)


@given(st.binary(max_size=200))
def test_random_bytes_never_crash(data: bytes) -> None:
    with contextlib.suppress(MessageError):
        decode_any(data)


@given(any_message, st.integers(min_value=0), st.integers(min_value=0, max_value=255))
def test_corrupted_bytes_raise_message_error_or_decode(m: Any, pos: int, byte: int) -> None:
    data = bytearray(m.to_bytes())
    data[pos % len(data)] = byte
    with contextlib.suppress(MessageError):
        decode_any(bytes(data))


@pytest.mark.parametrize(
    "make",
    [
        lambda: Plan(run=1, zone="a", k=0, t_room_c=20.0, t_pred_c=()),
        lambda: Plan(run=1, zone="a", k=0, t_room_c=math.nan, t_pred_c=(1.0,)),
        lambda: State(run=1, k=0, t_s=0.0, zones=("a",), t_room_c=(1.0, 2.0), t_out_forecast_c=(1.0,)),
        lambda: State(run=1, k=0, t_s=0.0, zones=("a", "a"), t_room_c=(1.0, 2.0), t_out_forecast_c=(1.0,)),
        lambda: Command(1, "a", 0, math.inf, 0.0, "gpc", 0, "s", 0.0, 1.0, 0, 0, 0.0),
        lambda: History(
            run=1,
            zones=("a",),
            rows=(
                HistoryRow(1, (1.0,), 2.0, (3.0,), (4.0,), ("gpc",)),
                HistoryRow(1, (1.0,), 2.0, (3.0,), (4.0,), ("gpc",)),
            ),
        ),
    ],
)
def test_constructors_validate(make: Any) -> None:
    with pytest.raises(MessageError):
        make()


# --- drop counter ------------------------------------------------------------------------------


def test_drop_counter_counts_and_logs_once(caplog: pytest.LogCaptureFixture) -> None:
    drops = DropCounter(logging.getLogger("test.drops"))
    with caplog.at_level(logging.WARNING, logger="test.drops"):
        assert drops.drop("bad plan", "detail 1") == 1
        assert drops.drop("bad plan", "detail 2") == 2
        drops.drop("foreign")
    assert drops.counts() == {"bad plan": 2, "foreign": 1}
    assert drops.total == 3
    assert drops.count("nothing") == 0
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 2
    assert "detail 1" in messages[0]
    assert not drops.log_once("foreign", "again")


def test_drop_counter_is_thread_safe() -> None:
    drops = DropCounter(logging.getLogger("test.drops.threads"))

    def work() -> None:
        for _ in range(2000):
            drops.drop("x")

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert drops.count("x") == 8000


def test_try_decode_counts_bad_messages() -> None:
    drops = DropCounter(logging.getLogger("test.drops.try"))
    good = Plan(run=1, zone="a", k=0, t_room_c=20.0, t_pred_c=(1.0,))
    assert try_decode(Plan, good.to_bytes(), drops) == good
    assert try_decode(Plan, b"junk", drops) is None
    assert try_decode(Plan, good.to_bytes(), drops, n_pred=3) is None
    assert drops.counts() == {"bad plan": 2}
