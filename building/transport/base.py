"""The bus a node's state machine talks to: publish, subscribe, liveliness, query — and nothing else.

The plant and zone state machines (``plant_sim.node.PlantNode``, ``zone_controller.node.ZoneNode``)
are written against ``Bus``; two implementations exist:

* ``building.transport.zenohbus.ZenohBus`` — an adapter over a ``zenoh.Session`` (the processes);
* ``building.transport.memory.MemoryBus`` — in-memory, deterministic, pumped by the test that owns
  its ``MemoryNetwork`` (unit tests, ``benchmarks/node_callbacks.py``).

Contract of every callback (both implementations):

* it runs on the bus's delivery thread (Zenoh: the callback's own thread, under the node's lock,
  ``bus.NodeLock``; in memory: the caller of ``MemoryNetwork.pump``), one at a time per node, so a
  state machine needs no lock of its own;
* it must not block: no waiting for a reply, no sleep. A query is issued with ``query`` and its
  replies come back as later callbacks; deadlines are applied by ``Ticking.tick``, which the node's
  main loop (or a test) calls at ``next_deadline()``, with the time read from an injectable clock.

Payloads are bytes (msgpack messages of ``building.wire.messages``); keys are Zenoh key expressions
(``building.wire.keys``), where ``*`` matches one chunk and ``**`` zero or more.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Final, Literal, Protocol

__all__ = [
    "ALIVE",
    "GONE",
    "Bus",
    "Clock",
    "Declared",
    "Priority",
    "Publisher",
    "Query",
    "Ticking",
]

ALIVE: Final = b"alive"
"""What a liveliness watcher receives when a token appears (``Bus.watch``)."""
GONE: Final = b"gone"
"""What a liveliness watcher receives when a token disappears."""

Priority = Literal["data", "real_time", "data_low"]
"""Zenoh priorities the project uses: lockstep data, commands (their own queue), best effort."""

Clock = Callable[[], float]
"""A monotonic clock in seconds (``time.perf_counter``, or a test's manual clock)."""


class Publisher(Protocol):
    """A declared publisher on one key."""

    def put(self, data: bytes, /) -> None:
        """Publish ``data`` (never blocks the state machine for long: see ``Bus.publisher``)."""
        ...


class Declared(Protocol):
    """Something declared on the bus (subscriber, token, watcher, queryable)."""

    def undeclare(self) -> None:
        """Take it back (a token: its watchers see ``GONE``)."""
        ...


class Query(Protocol):
    """A query received by a queryable (``Bus.serve``); answered once, by ``reply`` or ``reply_err``."""

    @property
    def key(self) -> str:
        """The querier's key expression (may hold wildcards: parse defensively)."""
        ...

    @property
    def parameters(self) -> str:
        """The selector's parameters, ``name=value;name=value`` (``""`` if none)."""
        ...

    def reply(self, payload: bytes, /) -> None:
        """Answer with ``payload`` on the queryable's own key; this ends the query."""
        ...

    def reply_err(self, message: str, /) -> None:
        """Answer with an error; this ends the query."""
        ...


class Bus(Protocol):
    """What a node's state machine may do on the bus (see the module docstring for the callbacks)."""

    def publisher(
        self,
        key: str,
        *,
        priority: Priority = "data",
        block: bool = True,
        remote_only: bool = False,
        express: bool = True,
    ) -> Publisher:
        """Declare a publisher on ``key``: express, congestion control BLOCK (``block=False``: DROP,
        for best-effort streams only), at ``priority`` (docs/protocol.md, "Why this QoS").
        ``remote_only``: not delivered to this bus's own subscribers (a zone host hands its zones'
        plans to each other itself). ``express=False``: Zenoh may send it in one batch with the
        messages published right before and after it (a zone host's burst of plans and commands: one
        write for many messages instead of one each; a message alone still goes at once)."""
        ...

    def subscribe(
        self,
        key: str,
        fn: Callable[[str, bytes], None],
        *,
        main: bool = False,
        exact: Sequence[str] = (),
    ) -> Declared:
        """``fn(key, payload)`` for every sample published on a key matching ``key``. ``main``: ``fn``
        is heavy or publishes a burst (a zone host's State: every zone's step, plan and command), so it
        runs on the node's main thread, not on the bus's delivery thread (Zenoh: handed over through
        the node's event queue; what it publishes goes out from the main thread, never blocking one of
        Zenoh's own threads on a full queue). In memory there is one thread: the same as without.
        ``exact``: the keys matching ``key`` expected to carry the traffic (the plant's: each zone's
        command key), each declared on its own so that senders name it by its declared id (Zenoh: a
        subscriber without a callback on each; without it a key under a wildcard goes as the prefix's
        id plus a suffix, for which Zenoh's access control looks its verdict up, and logs it, in full
        for every message, not cached; and a peer matches a sample on a key nobody declared against
        every key expression it knows, each time: at 1,000 zones 83 % of the plant's CPU, while a
        declared key's route is computed once); ``fn`` still gets each sample once. The memory bus
        ignores it."""
        ...

    def declare_token(self, key: str) -> Declared:
        """Declare the liveliness token ``key`` (after the subscribers: it means "ready")."""
        ...

    def watch(self, key: str, fn: Callable[[str, bytes], None], *, history: bool = True) -> Declared:
        """``fn(token_key, ALIVE | GONE)`` as tokens matching ``key`` appear and disappear; with
        ``history`` the tokens that exist already are reported (``ALIVE``) too."""
        ...

    def serve(self, key: str, fn: Callable[[Query], None]) -> Declared:
        """Declare a queryable on ``key``: ``fn(query)`` for every query that matches it."""
        ...

    def query(
        self,
        selector: str,
        on_reply: Callable[[bytes], None],
        on_done: Callable[[tuple[str, ...]], None],
        *,
        timeout_s: float,
    ) -> None:
        """Issue a query and return at once: ``on_reply(payload)`` for every OK reply, then
        ``on_done(errors)`` exactly once, when every queryable has answered or ``timeout_s`` has
        passed (``errors``: the error replies' texts, ``"Timeout"`` for a timeout; ``()`` and no reply
        when nothing serves ``selector``)."""
        ...


class Ticking(Protocol):
    """A state machine with deadlines: the node's main loop (or a test) calls ``tick()`` once the
    clock reaches ``next_deadline()`` (calling it earlier, or more often, is harmless)."""

    def next_deadline(self) -> float:
        """The clock time of the next deadline (``inf``: none)."""
        ...

    def tick(self) -> None:
        """Apply every deadline that has passed."""
        ...
