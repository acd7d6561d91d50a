"""Zenoh session helper: configuration, opening, publishers, queue-feeding subscribers, liveliness.

This is the only module of ``building`` that imports ``zenoh`` (the node files are the others).

Environment variables (read by the CLIs and by the helpers named here):

``ZONEMPC_CONNECT``
    Comma-separated endpoints to connect to, e.g. ``tcp/10.0.0.5:7447,tcp/10.0.0.6:7447``
    (``endpoints_from_env(ENV_CONNECT)``).
``ZONEMPC_LISTEN``
    Comma-separated endpoints to listen on (``endpoints_from_env(ENV_LISTEN)``).
``ZENOH_CONFIG``
    Path of a Zenoh JSON5 config file; ``make_config`` starts from it when no ``config_file`` is
    given (explicit arguments are applied on top of it).
``ZONEMPC_BUILDING``
    Building name, the second chunk of every key (``building_from_env``).
``ZONEMPC_KEYS``
    The building's credentials directory (``zonempc keys init``; ``building.transport.credentials``):
    with it a node runs secure (mutual TLS, access control: ``secure_config``). Without it a node
    listens on loopback only, unless ``--insecure``.
``RUST_LOG``
    Zenoh's own log filter; ``open_session`` defaults it to ``error`` (a node that counts its
    access-control refusals adds the access-control target at ``trace``: ``acl_audit``).
``ZENOH_RUNTIME``
    Zenoh's thread pools (RON). The plant and zone nodes default it to ``NODE_RUNTIME``
    (``use_node_runtime``): every pool handed over to one worker thread. A node's traffic is a few
    small messages per step, and one thread saves the cross-thread wake-ups that otherwise dominate
    its CPU on a small machine (the lockstep floor ran about 2x faster on two cores,
    ``benchmarks/zenoh_lockstep_floor.py``). Set the variable to give Zenoh more threads. Routers,
    a plant in router mode included, keep Zenoh's defaults: a single-thread router that forwards
    its clients' traffic stalls (for seconds when a client was killed; every step when the zones
    were its clients).
``RUST_MIN_STACK``
    The stack of every thread Zenoh starts [bytes]. The plant and zone nodes default it to
    ``NODE_STACK_BYTES`` (``use_node_stack``): their numpy work runs in Zenoh's callbacks.

Threading rule (see docs/protocol.md): the lockstep messages are handled *inside* Zenoh's callback
(``subscribe_callback``, ``indirect=False``: on Zenoh's own thread, no hand-off), under the node's
lock (``NodeLock``); such a callback must never block on Zenoh (a ``get()`` whose replies it waits
for deadlocks there; a ``get()`` with a callback handler returns at once and is fine) nor wait for
the main thread. The main thread applies the deadlines. Callback subscribers run on non-daemon
threads: always close the session (``with open_session(cfg) as s:``) or the interpreter hangs at
exit. ``building.transport.zenohbus.ZenohBus`` puts these rules behind the nodes' bus interface.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Final, Literal, ParamSpec, TypeAlias

import zenoh

from building.transport import acl_audit
from building.transport.base import ALIVE, GONE
from building.transport.credentials import Credentials, CredentialsError, access_control
from building.transport.threadstate import KEPT, get_ident, keep_thread_state
from building.wire import keys
from building.wire.drops import DropCounter

__all__ = [
    "ALIVE",
    "ENV_BUILDING",
    "ENV_CONNECT",
    "ENV_KEYS",
    "ENV_LISTEN",
    "ENV_RUNTIME",
    "ENV_RUST_MIN_STACK",
    "ENV_ZENOH_CONFIG",
    "GONE",
    "NODE_RUNTIME",
    "NODE_STACK_BYTES",
    "PLANT_SINGLE_WORKER_MAX_ZONES",
    "BusError",
    "LockedPublisher",
    "NodeLock",
    "QueueItem",
    "apply_security",
    "building_from_env",
    "check_listen_secure",
    "declare_alive",
    "declare_pub",
    "endpoints_from_env",
    "free_tcp_port",
    "get_replies",
    "load_credentials",
    "make_config",
    "open_session",
    "secure_config",
    "split_endpoints",
    "subscribe_callback",
    "subscribe_liveliness",
    "subscribe_liveliness_queue",
    "subscribe_queue",
    "use_node_runtime",
    "use_node_stack",
    "wait_for_liveliness",
]

ENV_CONNECT: Final = "ZONEMPC_CONNECT"
ENV_LISTEN: Final = "ZONEMPC_LISTEN"
ENV_ZENOH_CONFIG: Final = "ZENOH_CONFIG"
ENV_BUILDING: Final = "ZONEMPC_BUILDING"
ENV_RUNTIME: Final = "ZENOH_RUNTIME"
ENV_KEYS: Final = "ZONEMPC_KEYS"
ENV_RUST_MIN_STACK: Final = "RUST_MIN_STACK"

NODE_RUNTIME: Final = (
    "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app),"
    " app: (worker_threads: 1))"
)
"""Default ``ZENOH_RUNTIME`` of every zonempc process: all of Zenoh's pools on one worker thread."""

# ALIVE and GONE (building.transport.base): what the liveliness helpers report for a token that
# appears and one that disappears.

QueueItem = tuple[str, str, bytes]
"""What the subscriber helpers enqueue: ``(tag, key_expr, payload)``."""

_log = logging.getLogger(__name__)

_MODES: Final = ("client", "peer", "router")
_PROTOCOLS: Final = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT_PROTOCOLS: Final = ("tcp", "udp", "tls", "quic", "ws")
_ENDPOINT_RE: Final = re.compile(r"(?P<proto>[a-z0-9-]+)/(?P<addr>[^?#]+)(\?[^#]*)?(#.*)?")
_PRIORITIES: Final = {
    "real_time": zenoh.Priority.REAL_TIME,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
}

_log_initialised = False


class BusError(RuntimeError):
    """The Zenoh bus cannot be configured or reached (bad endpoint, unreadable file, no router)."""


# --- configuration ---------------------------------------------------------------------------


def split_endpoints(text: str | None) -> tuple[str, ...]:
    """Split a comma-separated endpoint list (``"tcp/a:7447, tcp/b:7447"``); empty items are dropped."""
    if not text:
        return ()
    return tuple(item.strip() for item in text.split(",") if item.strip())


def endpoints_from_env(var: str = ENV_CONNECT) -> tuple[str, ...]:
    """Endpoints listed in the environment variable ``var`` (``ZONEMPC_CONNECT`` by default)."""
    return split_endpoints(os.environ.get(var))


def building_from_env(default: str) -> str:
    """The building name from ``ZONEMPC_BUILDING``, else ``default``; ``ValueError`` if invalid."""
    return keys.check_name(os.environ.get(ENV_BUILDING) or default, "building")


def _check_endpoint(endpoint: object, what: str) -> str:
    if not isinstance(endpoint, str):
        raise BusError(f"{what} endpoint must be a str, got {endpoint!r}")
    m = _ENDPOINT_RE.fullmatch(endpoint.strip())
    if m is None:
        raise BusError(
            f"bad {what} endpoint {endpoint!r}: expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447"
        )
    proto, addr = m["proto"], m["addr"]
    if proto not in _PROTOCOLS:
        raise BusError(
            f"bad {what} endpoint {endpoint!r}: unknown protocol {proto!r} ({', '.join(_PROTOCOLS)})"
        )
    if proto in _HOST_PORT_PROTOCOLS:
        host, sep, port = addr.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise BusError(f"bad {what} endpoint {endpoint!r}: expected {proto}/<host>:<port 0..65535>")
    return endpoint.strip()


def _insert(cfg: zenoh.Config, key: str, value: object) -> None:
    text = json.dumps(value)  # insert_json5 takes JSON5 *text*: '"client"', not 'client'
    try:
        cfg.insert_json5(key, text)
    except zenoh.ZError as exc:
        raise BusError(f"invalid zenoh config {key} = {text}: {exc}") from exc


def make_config(
    *,
    mode: str | None = "client",
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: Path | None = None,
    lease_ms: int | None = 1000,
    multicast: bool | None = False,
) -> zenoh.Config:
    """Build a Zenoh configuration.

    Starts from ``config_file`` if given, else from the file named by ``$ZENOH_CONFIG`` if set,
    else from Zenoh's defaults; then applies the arguments on top (``None`` or an empty sequence
    leaves the file's value).

    Parameters
    ----------
    mode : {"client", "peer", "router"} or None
        Session mode. Zone controllers are clients; the plant may embed the router.
    connect, listen : sequence of str
        Endpoints, e.g. ``["tcp/127.0.0.1:7447"]``; checked for the form ``<proto>/<address>``
        and, for tcp/udp/tls/quic/ws, ``<host>:<port>``.
    config_file : Path, optional
        Zenoh JSON5 configuration file.
    lease_ms : int or None
        ``transport/link/tx/lease`` [ms]. The lease a node *announces* is what lets others see
        it die after a hang (default 1000 ms → about 0.75 s; Zenoh's own default is 10 s).
    multicast : bool or None
        Multicast scouting; off by default (containers and CI often break it). Use explicit
        ``connect`` endpoints instead. With ``mode="router"`` and multicast off, ``scouting/delay``
        is set to 0 so that ``open()`` returns at once instead of after 0.5 s.

    Returns
    -------
    zenoh.Config

    Raises
    ------
    BusError
        On a bad mode, endpoint or lease, or an unreadable or invalid configuration file.
    """
    source = "defaults"
    try:
        if config_file is not None:
            path = Path(config_file)
            source = str(path)
            if not path.is_file():
                raise BusError(f"zenoh config file {path} does not exist or is not a file")
            cfg = zenoh.Config.from_file(str(path))
        elif os.environ.get(ENV_ZENOH_CONFIG):
            source = f"${ENV_ZENOH_CONFIG}={os.environ[ENV_ZENOH_CONFIG]}"
            cfg = zenoh.Config.from_env()
        else:
            cfg = zenoh.Config()
    except zenoh.ZError as exc:
        raise BusError(f"cannot load zenoh config from {source}: {exc}") from exc

    if mode is not None:
        if mode not in _MODES:
            raise BusError(f"bad zenoh mode {mode!r}: expected one of {', '.join(_MODES)}")
        _insert(cfg, "mode", mode)
    if isinstance(connect, str) or isinstance(listen, str):
        raise BusError("connect/listen must be sequences of endpoints, not a str (use split_endpoints)")
    if connect:
        _insert(cfg, "connect/endpoints", [_check_endpoint(e, "connect") for e in connect])
    if listen:
        _insert(cfg, "listen/endpoints", [_check_endpoint(e, "listen") for e in listen])
    if multicast is not None:
        _insert(cfg, "scouting/multicast/enabled", bool(multicast))
    if mode == "router" and multicast is False:
        # A router's open() otherwise waits scouting/delay (500 ms in 1.10.2) for scouting
        # results that cannot come with multicast off; explicit endpoints connect regardless.
        _insert(cfg, "scouting/delay", 0)
    if lease_ms is not None:
        if isinstance(lease_ms, bool) or not isinstance(lease_ms, int) or lease_ms <= 0:
            raise BusError(f"lease_ms must be a positive int, got {lease_ms!r}")
        _insert(cfg, "transport/link/tx/lease", lease_ms)
    return cfg


def secure_config(cfg: zenoh.Config, creds: Credentials, node: str, *, building: str | None = None) -> None:
    """Make ``cfg`` a secure session of ``node`` (``credentials.node_names``): TLS links only, mutual
    TLS with the building's CA (``node``'s certificate and key on every link, listening or
    connecting; the name dialled checked against the peer's certificate), and the building's access
    control (``credentials.access_control``). Every endpoint of ``cfg`` must be ``tls/...``.

    Raises
    ------
    BusError
        When a credential is missing, too open, or of another building, or an endpoint is not TLS.
    """
    try:
        creds.check(node, building)
    except CredentialsError as exc:
        raise BusError(str(exc)) from None
    for what in ("connect", "listen"):
        eps = _cfg_get(cfg, f"{what}/endpoints")
        if isinstance(eps, dict):  # Zenoh's per-mode defaults (tcp on every interface): none here
            _insert(cfg, f"{what}/endpoints", [])
            continue
        bad = (
            [e for e in eps if isinstance(e, str) and not e.startswith("tls/")]
            if isinstance(eps, list)
            else []
        )
        if bad:
            raise BusError(
                f"secure mode needs tls/ endpoints, got {what} {', '.join(bad)} "
                f"(e.g. tls/{bad[0].split('/', 1)[-1]}; or run with --insecure)"
            )
    tls = {
        "root_ca_certificate": str(creds.ca.resolve()),
        "listen_certificate": str(creds.cert(node).resolve()),
        "listen_private_key": str(creds.key(node).resolve()),
        "connect_certificate": str(creds.cert(node).resolve()),
        "connect_private_key": str(creds.key(node).resolve()),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    _insert(cfg, "transport/link/protocols", ["tls"])
    _insert(cfg, "transport/link/tls", tls)
    _insert(cfg, "access_control", access_control(creds.building, creds.zones, creds.zone_hosts))


_LOOPBACK_HOSTS: Final = ("localhost", "127.0.0.1", "[::1]", "::1")


def _is_loopback(endpoint: str) -> bool:
    addr = endpoint.split("/", 1)[-1].split("#")[0].split("?")[0]
    host = addr.rpartition(":")[0] if ":" in addr else addr
    if host in _LOOPBACK_HOSTS or host.startswith("127."):
        return True
    return endpoint.split("/", 1)[0] in ("unixsock-stream", "unixpipe")


def check_listen_secure(cfg: zenoh.Config, secure: bool) -> None:
    """Refuse a session that would listen beyond loopback without credentials.

    Raises
    ------
    BusError
        When ``secure`` is False and ``cfg`` listens on an address other than loopback (including
        Zenoh's defaults, which listen on every interface: a node without endpoints listens on
        ``tcp/[::]:0`` or ``:7447``).
    """
    if secure:
        return
    eps = _cfg_get(cfg, "listen/endpoints")
    if isinstance(eps, dict):
        mode = _cfg_get(cfg, "mode")
        eps = eps.get(mode if isinstance(mode, str) else "peer") or []
    wide = [e for e in eps if isinstance(e, str) and not _is_loopback(e)] if isinstance(eps, list) else []
    if wide:
        raise BusError(
            f"refusing to listen on {', '.join(wide)} without credentials: give --keys DIR "
            f"(`zonempc keys init`), listen on 127.0.0.1, or pass --insecure"
        )


def load_credentials(
    keys_dir: Path | None, insecure: bool, *, count_refusals: bool = False
) -> Credentials | None:
    """The credentials a node runs with: ``keys_dir`` (else ``$ZONEMPC_KEYS``), or None with
    ``insecure`` or when neither is given. ``count_refusals``: a node that runs secure counts what its
    access control refuses (``acl_audit.install``, before its session opens).

    Raises
    ------
    BusError
        When both ``keys_dir`` and ``insecure`` are given, or the directory is not usable.
    """
    if insecure and keys_dir is not None:
        raise BusError("--keys and --insecure exclude each other")
    if insecure:
        return None
    path = keys_dir
    if path is None and os.environ.get(ENV_KEYS):
        path = Path(os.environ[ENV_KEYS])
    if path is None:
        return None
    try:
        creds = Credentials.load(path)
    except CredentialsError as exc:
        raise BusError(str(exc)) from None
    if count_refusals:
        acl_audit.install()
    return creds


def apply_security(
    cfg: zenoh.Config, creds: Credentials | None, node: str, building: str | None, *, insecure: bool
) -> None:
    """``secure_config`` with ``creds``; without them (and not ``insecure``), refuse to listen beyond
    loopback (``check_listen_secure``)."""
    if creds is not None:
        secure_config(cfg, creds, node, building=building)
    else:
        check_listen_secure(cfg, insecure)


def _cfg_get(cfg: zenoh.Config, key: str) -> object:
    try:
        return json.loads(cfg.get_json(key))
    except Exception:  # a summary for an error message only
        return "?"


NODE_STACK_BYTES: Final = 16 << 20
"""Default ``RUST_MIN_STACK`` of the plant and zone processes: the stack of every thread Zenoh starts
[bytes] (Zenoh's runtime leaves it to Rust's default, 2 MiB)."""


def use_node_stack() -> bool:
    """Default ``RUST_MIN_STACK`` to ``NODE_STACK_BYTES`` in this process (an explicit value is kept);
    return whether it did. Call it before the first session: Rust reads the variable when it starts
    its first thread.

    The nodes' numpy work runs in Zenoh's callbacks (the plant's step, a zone's or a zone host's
    controllers), on Zenoh's threads, below Zenoh's own frames (TLS, routing, access control): on
    Rust's default 2 MiB the secure plant of the 100-zone building crashed with SIGSEGV inside
    OpenBLAS at its first step (the old access control of 19,909 key expressions); with
    ``RUST_MIN_STACK=524288`` it crashes so at once. 16 MiB (twice the main thread's usual 8 MiB)
    costs address space only: pages are committed when touched."""
    if os.environ.get(ENV_RUST_MIN_STACK, "").strip().isdigit():
        return False
    os.environ[ENV_RUST_MIN_STACK] = str(NODE_STACK_BYTES)
    return True


PLANT_SINGLE_WORKER_MAX_ZONES: Final = 50
"""Zones of a building above which its plant keeps Zenoh's thread pools (``use_node_runtime(long=True)``)."""


def config_mode(cfg: zenoh.Config) -> str | None:
    """The Zenoh mode ``cfg`` sets ("client", "peer", "router"), or None."""
    mode = _cfg_get(cfg, "mode")
    return mode if isinstance(mode, str) else None


def use_node_runtime(cfg: zenoh.Config, *, bursts: bool = False, long: bool = False) -> bool:
    """Default ``ZENOH_RUNTIME`` to ``NODE_RUNTIME`` in this process unless ``cfg`` is a router's;
    return whether it did. Call it before the first session (Zenoh reads the variable once, when
    its runtime starts). An explicit value is kept; an empty one (which would make Zenoh panic) is
    replaced. Zenoh's threads get the nodes' stack in any case (``use_node_stack``).

    A router keeps Zenoh's pools: it forwards its clients' traffic, and on a single thread a
    forwarding router stalls (a standalone plant, which embeds the router its zones connect to as
    clients, missed every deadline and dropped its links). So does a node that publishes a burst
    from one callback (``bursts``: a zone host, several zones' plans per State): on one thread a put
    that finds its queue full waits for the very thread it blocks, and Zenoh closes the link after
    5 s. And so does a node whose callbacks run long (``long``: the plant of a building of more than
    ``PLANT_SINGLE_WORKER_MAX_ZONES`` zones): on one worker the secure campus-100 plant saw every
    zone's token go at once at step 1 (a step of failsafe, the tokens back a step later) in 10 of 20
    runs on a loaded machine (load 14-20), on Zenoh's pools in none of 8. (With the former deny-rule
    access control it did not in 9 runs on one worker: the cause is not known.)"""
    use_node_stack()
    if bursts or long or _cfg_get(cfg, "mode") == "router":
        if os.environ.get(ENV_RUNTIME) in ("", NODE_RUNTIME):
            del os.environ[ENV_RUNTIME]
        return False
    if not os.environ.get(ENV_RUNTIME):
        os.environ[ENV_RUNTIME] = NODE_RUNTIME
    return os.environ[ENV_RUNTIME] == NODE_RUNTIME


@contextlib.contextmanager
def _env(name: str, value: str) -> Iterator[None]:
    old = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if old is None:
            del os.environ[name]
        else:
            os.environ[name] = old


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    """Open a Zenoh session; use it as a context manager so it is always closed.

    Raises
    ------
    BusError
        When the session cannot be opened: a client whose router cannot be reached fails at
        once, as does a listen endpoint that cannot be bound.
    """
    global _log_initialised
    if not _log_initialised:
        if acl_audit.installed():  # Zenoh's refusals are in its access-control trace lines only
            # NO_COLOR: plain lines, fewer bytes per message to write and to read
            with _env("RUST_LOG", acl_audit.log_filter(os.environ.get("RUST_LOG"))), _env("NO_COLOR", "1"):
                zenoh.init_log_from_env_or("error")
        else:
            zenoh.init_log_from_env_or("error")
        _log_initialised = True
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise BusError(
            f"cannot open zenoh session (mode={_cfg_get(cfg, 'mode')}, "
            f"connect={_cfg_get(cfg, 'connect/endpoints')}, listen={_cfg_get(cfg, 'listen/endpoints')}): "
            f"{exc}. Is the router/plant running and the endpoint right?"
        ) from exc


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """Return a TCP port that is free on ``host`` right now (for tests and the orchestrator)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port: int = sock.getsockname()[1]
        return port


# --- publishing ------------------------------------------------------------------------------


def declare_pub(
    session: zenoh.Session,
    key: str,
    *,
    priority: Literal["data", "real_time", "data_low"] = "data",
    block: bool = True,
    remote_only: bool = False,
    express: bool = True,
) -> zenoh.Publisher:
    """Declare a publisher with congestion control BLOCK and ``express=True``.

    BLOCK because a lockstep message must never be dropped silently (DROP loses them when a
    queue is full); express to send at once, without batching. Commands use
    ``priority="real_time"`` so that a wedged DATA queue (a stuck subscriber) cannot delay them.

    Parameters
    ----------
    session : zenoh.Session
    key : str
        Concrete key expression (from ``building.wire.keys``).
    priority : {"data", "real_time", "data_low"}
        Zenoh priority; ``"data_low"`` is for best-effort streams such as telemetry.
    block : bool
        ``False`` selects congestion control DROP: for best-effort streams only (telemetry),
        which must never stall the lockstep messages.
    remote_only : bool
        Not delivered to the session's own subscribers (``Locality.REMOTE``): a zone host, whose
        zones share one session, hands their plans to each other itself (a local delivery would run
        the subscriber's callback inside the publisher's, under the node lock it holds).
    express : bool
        ``False`` lets Zenoh batch the message with those published around it: for a burst (a zone
        host's plans and commands: an express put cost its sender ~26 µs and its receiver ~27 µs of
        CPU, one write and one wake-up each; batched ~3 and ~14, `zenoh-notes`-style probe of 500-put
        bursts on two cores); a message alone is still sent at once (its round trip measured the same).
    """
    if priority not in _PRIORITIES:
        raise ValueError(f"priority must be one of {', '.join(_PRIORITIES)}, got {priority!r}")
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
        priority=_PRIORITIES[priority],
        express=express,
        allowed_destination=zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY,
    )


def declare_alive(session: zenoh.Session, building: str, role: str, ident: str) -> zenoh.LivelinessToken:
    """Declare the liveliness token ``keys.alive(building, role, ident)``.

    Declare it *after* the node's subscribers and queryables: others treat the token as "ready".
    """
    return session.liveliness().declare_token(keys.alive(building, role, ident))


# --- subscribing -----------------------------------------------------------------------------


AnyQueue: TypeAlias = "queue.Queue[QueueItem] | queue.SimpleQueue[QueueItem]"
"""A ``queue.Queue`` or (cheaper: C put/get, no Python-level Condition) a ``queue.SimpleQueue``."""


def _enqueue(q: AnyQueue, item: QueueItem, drops: DropCounter) -> None:
    try:
        q.put_nowait(item)
    except queue.Full:
        drops.drop("queue full", f"queue for {item[0]!r} is full; dropped a sample on {item[1]}")


def subscribe_queue(
    session: zenoh.Session,
    key: str,
    q: AnyQueue,
    tag: str,
    *,
    drops: DropCounter | None = None,
) -> zenoh.Subscriber[None]:
    """Subscribe to ``key``; every PUT sample is enqueued as ``(tag, key_expr, payload_bytes)``.

    The callback does nothing else (no decoding, no Zenoh calls). DELETE samples are ignored.
    With a bounded queue that is full, the sample is dropped and counted in ``drops`` (never
    blocking Zenoh's thread); an unbounded queue is the usual choice.

    Returns
    -------
    zenoh.Subscriber
        Keep a reference; it lives until undeclared or until the session closes.
    """
    counter = drops if drops is not None else DropCounter(_log)

    def on_sample(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            _enqueue(q, (tag, str(sample.key_expr), sample.payload.to_bytes()), counter)

    return session.declare_subscriber(key, on_sample)


def subscribe_callback(
    session: zenoh.Session, key: str, fn: Callable[[str, bytes], None]
) -> zenoh.Subscriber[None]:
    """Subscribe to ``key``; ``fn(key_expr, payload_bytes)`` runs for every PUT sample on Zenoh's own
    thread (``Callback(indirect=False)``: no thread hand-off, the lockstep's hot path).

    ``fn`` must return promptly and never block on Zenoh (no ``get()``: it deadlocks there) nor wait
    for another thread of the node; ``put()`` on a publisher is fine. Exceptions are ``fn``'s to
    handle (Zenoh only logs them). For a key without wildcards ``fn`` gets ``key`` itself (the only
    key such a subscriber receives), which saves converting each sample's key.
    """
    put_kind = zenoh.SampleKind.PUT
    if "*" in key:

        def on_sample(sample: zenoh.Sample) -> None:
            if get_ident() not in KEPT:
                keep_thread_state()
            if sample.kind == put_kind:
                fn(str(sample.key_expr), sample.payload.to_bytes())

    else:

        def on_sample(sample: zenoh.Sample) -> None:
            if get_ident() not in KEPT:
                keep_thread_state()
            if sample.kind == put_kind:
                fn(key, sample.payload.to_bytes())

    return session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))


def subscribe_liveliness_queue(
    session: zenoh.Session,
    key: str,
    q: AnyQueue,
    tag: str,
    *,
    history: bool = True,
    drops: DropCounter | None = None,
) -> zenoh.Subscriber[None]:
    """Subscribe to liveliness tokens on ``key``; enqueue ``(tag, token_key, ALIVE | GONE)``.

    With ``history=True`` tokens that already exist arrive as ``ALIVE``. Feeding the same queue
    as ``subscribe_queue`` gives one ordered event stream (commands and liveliness) to a loop.
    """
    counter = drops if drops is not None else DropCounter(_log)

    def on_sample(sample: zenoh.Sample) -> None:
        state = ALIVE if sample.kind == zenoh.SampleKind.PUT else GONE
        _enqueue(q, (tag, str(sample.key_expr), state), counter)

    return session.liveliness().declare_subscriber(key, on_sample, history=history)


def subscribe_liveliness(
    session: zenoh.Session, key: str, fn: Callable[[str, bytes], None], *, history: bool = True
) -> zenoh.Subscriber[None]:
    """Subscribe to liveliness tokens on ``key``; ``fn(token_key, ALIVE | GONE)`` runs on a callback
    thread of Zenoh's (the default ``Callback``); with ``history=True`` existing tokens arrive as ALIVE.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        fn(str(sample.key_expr), ALIVE if sample.kind == zenoh.SampleKind.PUT else GONE)

    return session.liveliness().declare_subscriber(key, on_sample, history=history)


P = ParamSpec("P")


class NodeLock:
    """The lock a node's Zenoh callbacks and its main thread share, and the rules that go with it.

    ``guard(fn)`` wraps a callback: it runs ``fn`` under the lock unless the node has stopped, and
    an exception in it (a bug) stops the node and is queued as ``("error", exc)`` on ``errors`` for
    the main thread to re-raise. ``put(pub, data)`` (or ``publisher(pub).put(data)``) publishes;
    inside ``locked()`` (the main thread, or ``guard(fn, worker=False)``/``deferred(fn)``: callbacks
    on other threads than Zenoh's worker) only after the lock is released, because a ``put`` waits
    for Zenoh's one worker thread when its send queue is full, and that thread may be waiting for
    the lock in a callback (a stall of seconds). Callbacks on the worker itself publish at once: the
    lockstep's hot path. ``later(fn, arg)`` defers any such call (a query's reply) the same way.
    """

    def __init__(self, errors: queue.SimpleQueue[Any]) -> None:
        self.lock = threading.Lock()
        self.stopped = False
        self._errors = errors
        # calls to make after the lock is released: (pub.put or a reply, its argument)
        self._outbox: list[tuple[Callable[[Any], None], Any]] | None = None

    def guard(self, fn: Callable[[str, bytes], None], *, worker: bool = True) -> Callable[[str, bytes], None]:
        """``fn`` as a callback (see the class); ``worker=False`` for callbacks on other threads."""
        if not worker:
            return self.deferred(fn)

        def run(key: str, payload: bytes) -> None:
            try:
                with self.lock:
                    if not self.stopped:
                        fn(key, payload)
            except BaseException as exc:
                self.stopped = True
                self._errors.put(("error", exc))

        return run

    def deferred(self, fn: Callable[P, None]) -> Callable[P, None]:
        """``fn`` as a callback on a thread other than Zenoh's worker: under ``locked()``, so what it
        publishes goes out after the lock is released; errors as in ``guard``."""

        def run_deferred(*args: P.args, **kwargs: P.kwargs) -> None:
            try:
                with self.locked():
                    if not self.stopped:
                        fn(*args, **kwargs)
            except BaseException as exc:
                self.stopped = True
                self._errors.put(("error", exc))

        return run_deferred

    def put(self, pub: Any, data: bytes) -> None:
        """Publish now, or inside ``locked()`` after the lock is released."""
        if self._outbox is None:
            pub.put(data)
        else:
            self._outbox.append((pub.put, data))

    def later(self, fn: Callable[[Any], None], arg: Any) -> None:
        """``fn(arg)`` now, or inside ``locked()`` after the lock is released."""
        if self._outbox is None:
            fn(arg)
        else:
            self._outbox.append((fn, arg))

    def publisher(self, pub: Any) -> LockedPublisher:
        """``pub`` with a ``put`` that follows the rule of ``put`` above."""
        return LockedPublisher(self, pub)

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """The lock for a thread other than Zenoh's worker; what is put inside goes out after it."""
        with self.lock:
            out: list[tuple[Callable[[Any], None], Any]] = []
            self._outbox = out
            try:
                yield
            finally:
                self._outbox = None
        for fn, arg in out:
            fn(arg)

    def stop(self) -> None:
        """No callback runs any more once this returns (one in progress is waited for)."""
        with self.lock:
            self.stopped = True


class LockedPublisher:
    """A Zenoh publisher whose ``put`` follows ``NodeLock.put`` (one Python call on the hot path)."""

    __slots__ = ("_node", "_pub")

    def __init__(self, node: NodeLock, pub: Any) -> None:
        self._node = node
        self._pub = pub

    def put(self, data: bytes, /) -> None:
        out = self._node._outbox
        if out is None:
            self._pub.put(data)
        else:
            out.append((self._pub.put, data))

    def undeclare(self) -> None:
        self._pub.undeclare()


def wait_for_liveliness(
    session: zenoh.Session, key_expr: str, expected: set[str] | int, timeout_s: float
) -> set[str]:
    """Block until the expected liveliness tokens are up; return the set of alive token keys.

    Parameters
    ----------
    session : zenoh.Session
    key_expr : str
        Tokens to watch, usually a wildcard such as ``keys.all_alive(building)``.
    expected : set of str or int
        Either the exact token keys that must all be alive, or a minimum number of tokens.
    timeout_s : float
        Deadline [s].

    Returns
    -------
    set of str
        Every token key alive on ``key_expr`` when the expectation was met (may include more
        than ``expected``).

    Raises
    ------
    TimeoutError
        If the expectation is not met by the deadline; the message lists who is missing.
    ValueError
        If ``expected`` is neither a set of str nor an int >= 0.
    """
    if isinstance(expected, bool) or not isinstance(expected, int | set | frozenset):
        raise ValueError(f"expected must be a set of keys or an int >= 0, got {expected!r}")
    if isinstance(expected, int) and expected < 0:
        raise ValueError(f"expected must be >= 0, got {expected}")

    def met(alive: set[str]) -> bool:
        if isinstance(expected, int):
            return len(alive) >= expected
        return expected <= alive

    events: queue.Queue[tuple[str, bool]] = queue.Queue()
    deadline = time.monotonic() + timeout_s
    alive: set[str] = set()
    sub = session.liveliness().declare_subscriber(
        key_expr,
        lambda s: events.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
        history=True,
    )
    try:
        while not met(alive):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                if isinstance(expected, int):
                    need = f"at least {expected} token(s), saw {len(alive)}"
                else:
                    need = f"missing {sorted(expected - alive)}"
                raise TimeoutError(
                    f"liveliness on {key_expr!r} not reached after {timeout_s:g} s: {need}; "
                    f"alive: {sorted(alive)}"
                )
            try:
                key, is_put = events.get(timeout=remaining)
            except queue.Empty:
                continue
            if is_put:
                alive.add(key)
            else:
                alive.discard(key)
        return alive
    finally:
        sub.undeclare()  # type: ignore[no-untyped-call]


# --- queries ---------------------------------------------------------------------------------


def get_replies(session: zenoh.Session, selector: str, *, timeout_s: float = 2.0) -> list[bytes]:
    """Query ``selector`` (e.g. ``keys.history_selector(b, since)``) and return the OK payloads.

    Returns ``[]`` when nothing answers (no queryable is a zero-reply answer, at once; right
    after the queryable's process started its declaration may not have arrived yet, so wait
    for its liveliness token first).

    Raises
    ------
    BusError
        If every reply is an error (e.g. ``"Timeout"``); the error payloads are in the message.
    """
    oks: list[bytes] = []
    errors: list[str] = []
    for reply in session.get(selector, timeout=timeout_s):
        if reply.ok is not None:
            oks.append(reply.ok.payload.to_bytes())
        elif reply.err is not None:
            errors.append(reply.err.payload.to_string())
    if errors and not oks:
        raise BusError(f"query {selector!r} failed: {'; '.join(errors)}")
    return oks


def node_config(
    connect: Sequence[str] | None,
    listen: Sequence[str] | None,
    zenoh_config: Path | None,
    *,
    default_mode: str = "client",
    listen_mode: str = "peer",
    mode: str | None = None,
    require_endpoint: bool = False,
    connect_timeout_s: float = 10.0,
) -> zenoh.Config:
    """Zenoh configuration of a node from its CLI options, falling back to the environment.

    ``--connect``/``--listen`` items may hold comma-separated lists; when absent, ``ZONEMPC_CONNECT``
    and ``ZONEMPC_LISTEN`` are used. With listen endpoints the node runs as ``listen_mode`` (the plant:
    a router that can embed the bus; a zone: a peer), with connect endpoints only as a client, with
    neither as ``default_mode`` — or, when a ``--zenoh-config`` file (or ``ZENOH_CONFIG``) is given,
    in the file's mode. An explicit ``mode`` overrides the choice. ``require_endpoint``: a client with
    no endpoint and no file is an error. Clients wait up to ``connect_timeout_s`` for their router
    (compose may start it later), retrying quickly.
    """
    con = tuple(e for item in connect or () for e in split_endpoints(item)) or endpoints_from_env(ENV_CONNECT)
    lis = tuple(e for item in listen or () for e in split_endpoints(item)) or endpoints_from_env(ENV_LISTEN)
    has_file = zenoh_config is not None or bool(os.environ.get(ENV_ZENOH_CONFIG))
    chosen: str | None
    if mode is not None:
        chosen = mode
    elif lis:
        chosen = listen_mode
    elif con:
        chosen = "client"
    else:
        chosen = None if has_file else default_mode
    if require_endpoint and chosen == "client" and not con and not has_file:
        raise BusError("no router endpoint: give --connect ENDPOINT or set ZONEMPC_CONNECT")
    cfg = make_config(mode=chosen, connect=con, listen=lis, config_file=zenoh_config)
    if con and connect_timeout_s > 0:
        cfg.insert_json5("connect/timeout_ms", json.dumps({"client": int(connect_timeout_s * 1000)}))
        cfg.insert_json5(
            "connect/retry",
            json.dumps({"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}),
        )
    return cfg
