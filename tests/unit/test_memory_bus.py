"""The in-memory bus behaves as the nodes need Zenoh to: key expressions, FIFO delivery, liveliness
with history, queries with replies and timeouts, and the faults the node tests inject."""

from __future__ import annotations

import pytest

from building.transport.base import ALIVE, GONE
from building.transport.memory import ManualClock, MemoryNetwork, check_key_expr, intersects


@pytest.mark.parametrize(
    ("a", "b", "want"),
    [
        ("a/b", "a/b", True),
        ("a/*", "a/b", True),
        ("a/*", "a/b/c", False),
        ("a/**", "a", True),
        ("a/**", "a/b/c", True),
        ("a/**/c", "a/c", True),
        ("a/**/c", "a/b/x/c", True),
        ("a/**/c", "a/b/x/d", False),
        ("a/*/c", "a/**", True),
        ("**", "x/y", True),
        ("zonempc/b/zone/*/plan", "zonempc/b/zone/west/plan", True),
        ("zonempc/b/zone/*/plan", "zonempc/b/zone/west/command", False),
        ("zonempc/b/alive/*/*", "zonempc/b/alive/zone/west", True),
    ],
)
def test_key_expressions_intersect_as_in_zenoh(a: str, b: str, want: bool) -> None:
    assert intersects(a, b) is want
    assert intersects(b, a) is want


@pytest.mark.parametrize("key", ["", "/a", "a/", "a//b", "z*", "a/$*3", "a?b"])
def test_bad_key_expressions_are_refused(key: str) -> None:
    with pytest.raises(ValueError, match="invalid key expression"):
        check_key_expr(key)


def test_fifo_delivery_only_to_subscribers_declared_before_the_put() -> None:
    net = MemoryNetwork()
    a, b = net.session("a"), net.session("b")
    got: list[tuple[str, str, bytes]] = []
    a.subscribe("x/*", lambda k, p: got.append(("a", k, p)))
    pub = b.publisher("x/1")
    pub.put(b"1")
    b.subscribe("x/1", lambda k, p: got.append(("b", k, p)))  # after the first put
    pub.put(b"2")
    assert got == []  # nothing before the pump
    assert net.pump() == 3
    assert got == [("a", "x/1", b"1"), ("a", "x/1", b"2"), ("b", "x/1", b"2")]


def test_callbacks_that_publish_go_to_the_back_of_the_queue() -> None:
    net = MemoryNetwork()
    s = net.session("s")
    order: list[str] = []
    pong = s.publisher("pong")

    def ping(key: str, payload: bytes) -> None:
        order.append("ping")
        pong.put(b"")

    s.subscribe("ping", ping)
    s.subscribe("pong", lambda k, p: order.append("pong"))
    s.subscribe("other", lambda k, p: order.append("other"))
    s.publisher("ping").put(b"")
    s.publisher("other").put(b"")
    net.pump()
    assert order == ["ping", "other", "pong"]


def test_liveliness_history_aggregation_and_crash() -> None:
    net = MemoryNetwork()
    w, z1, z2 = net.session("w"), net.session("z1"), net.session("z2")
    seen: list[tuple[str, bytes]] = []
    z1.declare_token("alive/zone/a")
    w.watch("alive/zone/*", lambda k, s: seen.append((k, s)))  # history: a is reported
    net.pump()
    assert seen == [("alive/zone/a", ALIVE)]
    t2 = z2.declare_token("alive/zone/a")  # a second token on the same key: no event (as Zenoh)
    net.pump()
    assert len(seen) == 1
    z1.close()  # a crash: its token goes, but z2's keeps the key alive
    net.pump()
    assert len(seen) == 1
    t2.undeclare()
    net.pump()
    assert seen[-1] == ("alive/zone/a", GONE)
    w2 = net.session("w2")
    late: list[tuple[str, bytes]] = []
    w2.watch("alive/**", lambda k, s: late.append((k, s)))
    net.pump()
    assert late == []


def test_closed_session_gets_nothing_more() -> None:
    net = MemoryNetwork()
    a, b = net.session("a"), net.session("b")
    got: list[bytes] = []
    a.subscribe("k", lambda k, p: got.append(p))
    b.publisher("k").put(b"1")
    a.close()  # before the pump: what was queued for it is lost with it
    net.pump()
    assert got == []
    with pytest.raises(RuntimeError, match="closed"):
        a.publisher("k").put(b"2")


def test_query_replies_then_done_and_no_queryable_is_done_at_once() -> None:
    net = MemoryNetwork()
    srv, cli = net.session("srv"), net.session("cli")
    srv.serve("plant/history", lambda q: q.reply(f"{q.key}?{q.parameters}".encode()))
    events: list[object] = []
    cli.query("plant/history?since=3", events.append, lambda e: events.append(("done", e)), timeout_s=1.0)
    cli.query("nobody/home", events.append, lambda e: events.append(("done", e)), timeout_s=1.0)
    net.pump()
    assert events == [("done", ()), b"plant/history?since=3", ("done", ())]
    srv.serve("bad", lambda q: q.reply_err("no such step"))
    events.clear()
    cli.query("bad", events.append, lambda e: events.append(("done", e)), timeout_s=1.0)
    net.pump()
    assert events == [("done", ("no such step",))]


def test_a_lost_query_times_out_on_the_network_clock() -> None:
    clock = ManualClock()
    net = MemoryNetwork(clock)
    srv, cli = net.session("srv"), net.session("cli")
    srv.serve("h", lambda q: q.reply(b"x"))
    net.drop("h")  # the query is lost on its way
    events: list[object] = []
    cli.query("h", events.append, lambda e: events.append(("done", e)), timeout_s=2.0)
    net.pump()
    assert events == []
    clock.advance(2.0)
    net.pump()
    assert events == [("done", ("Timeout",))]


def test_faults_drop_duplicate_hold_release_inject() -> None:
    net = MemoryNetwork()
    a, b, c = net.session("a"), net.session("b"), net.session("c")
    got: list[tuple[str, bytes]] = []
    b.subscribe("k/*", lambda k, p: got.append(("b", p)))
    c.subscribe("k/*", lambda k, p: got.append(("c", p)))
    pub = a.publisher("k/1")
    net.drop("k/*", to="b")  # the next message, for b only
    net.duplicate("k/1", where=lambda p: p == b"3")
    net.hold("k/**", where=lambda p: p == b"4")
    for p in (b"1", b"2", b"3", b"4", b"5"):
        pub.put(p)
    net.inject("k/2", b"junk")
    net.pump()
    assert got == [
        ("c", b"1"),
        ("b", b"2"),
        ("c", b"2"),
        ("b", b"3"),
        ("b", b"3"),
        ("c", b"3"),
        ("c", b"3"),
        ("b", b"5"),
        ("c", b"5"),
        ("b", b"junk"),
        ("c", b"junk"),
    ]
    assert net.release() == 2
    net.pump()
    assert got[-2:] == [("b", b"4"), ("c", b"4")]
