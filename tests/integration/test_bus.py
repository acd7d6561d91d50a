"""The bus helpers work over real Zenoh: a client exchanges a State with a router session in this
process, liveliness is seen (and missing tokens time out with a clear message), queries answer,
and configuration errors are reported as BusError."""

from __future__ import annotations

import json
import os
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from building.transport.bus import (
    ALIVE,
    ENV_RUNTIME,
    GONE,
    NODE_RUNTIME,
    BusError,
    QueueItem,
    declare_alive,
    declare_pub,
    free_tcp_port,
    get_replies,
    make_config,
    open_session,
    split_endpoints,
    subscribe_callback,
    subscribe_liveliness_queue,
    subscribe_queue,
    use_node_runtime,
    wait_for_liveliness,
)
from building.transport.zenohbus import ZenohBus
from building.wire import keys
from building.wire.messages import History, HistoryRow, State

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]

B = "testbldg"


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def router(endpoint: str) -> Iterator[zenoh.Session]:
    with open_session(make_config(mode="router", listen=[endpoint])) as session:
        yield session


@pytest.fixture
def client(router: zenoh.Session, endpoint: str) -> Iterator[zenoh.Session]:
    with open_session(make_config(mode="client", connect=[endpoint])) as session:
        yield session


def test_state_router_to_client(router: zenoh.Session, client: zenoh.Session) -> None:
    q: queue.Queue[QueueItem] = queue.Queue()
    subscribe_queue(client, keys.plant_state(B), q, "state")
    # The subscriber's declaration reaches the router asynchronously (zenoh-notes §7.9): the
    # client declares a token after subscribing, and the router waits for it — no sleep.
    token = declare_alive(client, B, "zone", "west")
    wait_for_liveliness(router, keys.all_alive(B, "zone"), {keys.alive(B, "zone", "west")}, timeout_s=10)

    pub = declare_pub(router, keys.plant_state(B))
    sent = State(
        run=11, k=3, t_s=1500.0, zones=("west", "east"), t_room_c=(20.5, 21.0), t_out_forecast_c=(5.0, 4.5)
    )
    pub.put(sent.to_bytes())
    tag, key, payload = q.get(timeout=10)
    assert (tag, key) == ("state", keys.plant_state(B))
    assert State.from_bytes(payload, n_zones=2) == sent
    token.undeclare()


def test_command_client_to_router_real_time(router: zenoh.Session, client: zenoh.Session) -> None:
    q: queue.Queue[QueueItem] = queue.Queue()
    subscribe_queue(router, keys.all_commands(B), q, "cmd")
    # The router's subscriber is local to it, but the client learns of it asynchronously; wait
    # until the client's publisher sees a match.
    pub = declare_pub(client, keys.zone_command(B, "west"), priority="real_time")
    listener_q: queue.Queue[bool] = queue.Queue()
    listener = pub.declare_matching_listener(lambda status: listener_q.put(status.matching))
    if not pub.matching_status.matching:
        assert listener_q.get(timeout=10)
    listener.undeclare()
    pub.put(b"\x01payload")
    tag, key, payload = q.get(timeout=10)
    assert (tag, keys.zone_of(key), payload) == ("cmd", "west", b"\x01payload")


def test_exact_keys_of_a_wildcard_subscriber_and_batched_puts_arrive(
    router: zenoh.Session, client: zenoh.Session
) -> None:
    """``ZenohBus.subscribe(exact=...)`` declares the keys (Zenoh's cached routes) and still
    delivers what else matches; batched (non-express) puts arrive, each once."""
    got: queue.Queue[tuple[str, bytes]] = queue.Queue()
    zb = ZenohBus(router, "plant")
    zb.subscribe(keys.all_commands(B), lambda k, p: got.put((k, p)), exact=[keys.zone_command(B, "west")])
    token = declare_alive(router, B, "plant", "sim")  # after the subscriber: "ready"
    wait_for_liveliness(client, keys.all_alive(B, "plant"), 1, timeout_s=10)
    west = declare_pub(client, keys.zone_command(B, "west"), priority="real_time", express=False)
    ghost = declare_pub(client, keys.zone_command(B, "ghost"), priority="real_time", express=False)
    for pub in (west, ghost):  # the client may learn of the subscriber after the token
        if not pub.matching_status.matching:
            listener_q: queue.Queue[bool] = queue.Queue()
            listener = pub.declare_matching_listener(lambda st, q=listener_q: q.put(st.matching))
            if not pub.matching_status.matching:
                assert listener_q.get(timeout=10)
            listener.undeclare()
    for i in range(50):
        (west if i % 2 == 0 else ghost).put(bytes([i]))
    seen = sorted((keys.zone_of(k), p[0]) for k, p in (got.get(timeout=10) for _ in range(50)))
    assert seen == sorted(("west" if i % 2 == 0 else "ghost", i) for i in range(50))
    with pytest.raises(queue.Empty):
        got.get(timeout=0.2)
    zb.stop()
    token.undeclare()


def test_wait_for_liveliness_sees_and_times_out(router: zenoh.Session, client: zenoh.Session) -> None:
    present = keys.alive(B, "zone", "west")
    missing = keys.alive(B, "zone", "ghost")
    with client.liveliness().declare_token(present):
        assert present in wait_for_liveliness(router, keys.all_alive(B), 1, timeout_s=10)
        with pytest.raises(TimeoutError, match=r"missing \['zonempc/testbldg/alive/zone/ghost'\]"):
            wait_for_liveliness(router, keys.all_alive(B), {present, missing}, timeout_s=0.3)
        with pytest.raises(TimeoutError, match=r"at least 2 token\(s\), saw 1"):
            wait_for_liveliness(router, keys.all_alive(B), 2, timeout_s=0.3)


def test_liveliness_queue_sees_put_and_delete(router: zenoh.Session, client: zenoh.Session) -> None:
    q: queue.Queue[QueueItem] = queue.Queue()
    subscribe_liveliness_queue(router, keys.all_alive(B, "zone"), q, "live")
    token = declare_alive(client, B, "zone", "east")
    assert q.get(timeout=10) == ("live", keys.alive(B, "zone", "east"), ALIVE)
    token.undeclare()
    assert q.get(timeout=10) == ("live", keys.alive(B, "zone", "east"), GONE)


def test_history_query(router: zenoh.Session, client: zenoh.Session) -> None:
    rows = tuple(
        HistoryRow(k=k, t_room_c=(20.0 + k,), t_out_c=5.0, t_supply_c=(30.0,), v=(21.0,), mode=("gpc",))
        for k in range(5)
    )

    def on_query(query: zenoh.Query) -> None:  # what the plant node will do
        since = keys.parse_since(query.parameters)
        reply = History(run=11, zones=("west",), rows=tuple(r for r in rows if r.k >= since))
        query.reply(keys.plant_history(B), reply.to_bytes())

    router.declare_queryable(keys.plant_history(B), on_query)
    token = declare_alive(router, B, "plant", "sim")  # "ready" after the queryable (zenoh-notes §7.9)
    wait_for_liveliness(client, keys.all_alive(B, "plant"), {keys.alive(B, "plant", "sim")}, timeout_s=10)
    replies = get_replies(client, keys.history_selector(B, since=3), timeout_s=5)
    assert len(replies) == 1
    assert [r.k for r in History.from_bytes(replies[0], n_zones=1).rows] == [3, 4]
    assert get_replies(client, keys.scenario(B), timeout_s=1) == []  # nobody serves it
    token.undeclare()


def test_client_without_router_fails_clearly() -> None:
    cfg = make_config(mode="client", connect=[f"tcp/127.0.0.1:{free_tcp_port()}"])
    with pytest.raises(BusError, match="cannot open zenoh session"):
        open_session(cfg)


@pytest.mark.parametrize(
    "endpoint", ["foo", "tcp/127.0.0.1", "tcp/127.0.0.1:99999", "tcp/:7447", "smoke/1.2.3.4:7447", ""]
)
def test_bad_endpoint_is_bus_error(endpoint: str) -> None:
    with pytest.raises(BusError, match="endpoint"):
        make_config(connect=[endpoint])


def test_config_errors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(BusError, match="does not exist"):
        make_config(config_file=tmp_path / "nope.json5")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(BusError, match="cannot load zenoh config"):
        make_config(config_file=broken)
    with pytest.raises(BusError, match="mode"):
        make_config(mode="server")
    with pytest.raises(BusError, match="lease"):
        make_config(lease_ms=0)
    with pytest.raises(BusError, match="not a str"):
        make_config(connect="tcp/127.0.0.1:7447")  # type: ignore[arg-type]

    good = tmp_path / "router.json5"
    good.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:0"] } }')
    monkeypatch.setenv("ZENOH_CONFIG", str(good))
    cfg = make_config(mode=None, lease_ms=500)
    assert cfg.get_json("mode") == '"router"'
    assert cfg.get_json("listen/endpoints") == '["tcp/127.0.0.1:0"]'
    assert cfg.get_json("transport/link/tx/lease") == "500"
    assert cfg.get_json("scouting/multicast/enabled") == "false"


def test_split_endpoints() -> None:
    assert split_endpoints(" tcp/a:1, ,tcp/b:2 ") == ("tcp/a:1", "tcp/b:2")
    assert split_endpoints(None) == ()


def _wait_matching(pub: zenoh.Publisher) -> None:
    listener_q: queue.Queue[bool] = queue.Queue()
    listener = pub.declare_matching_listener(lambda status: listener_q.put(status.matching))
    if not pub.matching_status.matching:
        assert listener_q.get(timeout=10)
    listener.undeclare()


def test_callbacks_keep_their_thread_state(router: zenoh.Session, client: zenoh.Session) -> None:
    """A ``subscribe_callback`` callback reuses its thread's Python thread state
    (``keep_thread_state``): a ``threading.local`` set in one callback is still there in the next
    one on the same Zenoh thread. (Without it, zenoh-python makes a new thread state for every
    sample, so the local is gone each time: every count is 1.)"""
    n = 12
    got: queue.Queue[tuple[int, int]] = queue.Queue()
    tl = threading.local()

    def count(_key: str, _payload: bytes) -> None:
        tl.n = getattr(tl, "n", 0) + 1
        got.put((threading.get_ident(), tl.n))

    subscribe_callback(client, "testbldg/kept", count)
    pub = declare_pub(router, "testbldg/kept")
    _wait_matching(pub)
    for _ in range(n):
        pub.put(b"x")
    per_thread: dict[int, list[int]] = {}
    for _ in range(n):
        tid, c = got.get(timeout=10)
        per_thread.setdefault(tid, []).append(c)
    assert len(per_thread) < n  # some thread ran two callbacks or more (Zenoh has a few threads)
    for counts in per_thread.values():
        assert counts == list(range(1, len(counts) + 1))


def test_node_runtime_is_for_nodes_that_do_not_route(monkeypatch: pytest.MonkeyPatch) -> None:
    """One Zenoh worker thread for a client or peer node; a router keeps Zenoh's pools (an empty
    value, which would make Zenoh panic, is removed); an explicit value is kept."""
    monkeypatch.setenv(ENV_RUNTIME, "")  # recorded now, so the variable is restored at the end
    monkeypatch.setenv("RUST_MIN_STACK", "1")  # (use_node_runtime sets it: restored at the end too)
    monkeypatch.delenv("RUST_MIN_STACK")
    for mode, env, want_env, want_ret in (
        ("client", None, NODE_RUNTIME, True),
        ("peer", "", NODE_RUNTIME, True),
        ("router", None, None, False),
        ("router", "", None, False),
        ("peer", "(app: (worker_threads: 2))", "(app: (worker_threads: 2))", False),
    ):
        if env is None:
            monkeypatch.delenv(ENV_RUNTIME, raising=False)
        else:
            monkeypatch.setenv(ENV_RUNTIME, env)
        cfg = make_config(mode=mode, listen=["tcp/127.0.0.1:0"] if mode != "client" else [])
        assert use_node_runtime(cfg) is want_ret, (mode, env)
        assert os.environ.get(ENV_RUNTIME) == want_env, (mode, env)
    # the size of the access control no longer matters (the step's stack is the nodes', below)
    from building.transport.credentials import access_control

    monkeypatch.delenv(ENV_RUNTIME, raising=False)
    cfg = make_config(mode="peer", listen=["tcp/127.0.0.1:0"])
    cfg.insert_json5("access_control", json.dumps(access_control("b", [f"z{i}" for i in range(1000)])))
    assert use_node_runtime(cfg) is True
    assert os.environ.get(ENV_RUNTIME) == NODE_RUNTIME
    # a plant of many zones (long callbacks) keeps Zenoh's pools, as does a zone host (a burst of plans
    # from one callback), even where a zone set the worker
    monkeypatch.delenv(ENV_RUNTIME, raising=False)
    assert use_node_runtime(make_config(mode="peer", listen=["tcp/127.0.0.1:0"]), long=True) is False
    assert os.environ.get(ENV_RUNTIME) is None
    monkeypatch.setenv(ENV_RUNTIME, NODE_RUNTIME)
    assert use_node_runtime(make_config(mode="peer", listen=["tcp/127.0.0.1:0"]), bursts=True) is False
    assert os.environ.get(ENV_RUNTIME) is None


_STACK_PROBE = """
import ctypes, ctypes.util, json, queue, sys
from building.transport import bus
print(json.dumps({"set": bus.use_node_stack()}), flush=True)
import zenoh
libc = ctypes.CDLL(ctypes.util.find_library("c"))
libc.pthread_self.restype = ctypes.c_ulong

def stack_bytes() -> int:
    attr = ctypes.create_string_buffer(256)
    assert libc.pthread_getattr_np(ctypes.c_ulong(libc.pthread_self()), attr) == 0
    addr, size = ctypes.c_void_p(), ctypes.c_size_t()
    libc.pthread_attr_getstack(attr, ctypes.byref(addr), ctypes.byref(size))
    libc.pthread_attr_destroy(attr)
    return size.value

ep = sys.argv[1]
got = queue.Queue()
with bus.open_session(bus.make_config(mode="peer", listen=[ep])) as s:
    bus.subscribe_callback(s, "t/x", lambda k, p: got.put(stack_bytes()))
    with bus.open_session(bus.make_config(mode="client", connect=[ep])) as c:
        pub = c.declare_publisher("t/x")
        while True:  # until the subscriber's declaration reached the client
            pub.put(b"x")
            try:
                n = got.get(timeout=0.2)
                break
            except queue.Empty:
                pass
print(json.dumps({"callback": n, "main": stack_bytes()}), flush=True)
"""


@pytest.mark.parametrize("preset", [None, "4194304"])
def test_zenoh_callbacks_run_on_the_nodes_stack(preset: str | None, endpoint: str) -> None:
    """A node's Zenoh callbacks (where the plant steps and the zones compute) run on threads whose
    stack is NODE_STACK_BYTES (Rust's default is 2 MiB; the 100-zone plant crashed on it), read
    from the thread itself (pthread_getattr_np); an explicit RUST_MIN_STACK is kept."""
    import subprocess
    import sys

    from building.transport.bus import ENV_RUST_MIN_STACK, NODE_STACK_BYTES

    env = {k: v for k, v in os.environ.items() if k != ENV_RUST_MIN_STACK}
    env[ENV_RUNTIME] = NODE_RUNTIME
    if preset is not None:
        env[ENV_RUST_MIN_STACK] = preset
    r = subprocess.run(
        [sys.executable, "-c", _STACK_PROBE, endpoint], capture_output=True, text=True, timeout=50, env=env
    )
    assert r.returncode == 0, r.stderr[-2000:]
    first, last = (json.loads(line) for line in r.stdout.splitlines()[-2:])
    assert first["set"] is (preset is None)
    assert last["callback"] == (NODE_STACK_BYTES if preset is None else int(preset))
    assert last["main"] >= 1 << 20  # the main thread's own stack, whatever the variable
