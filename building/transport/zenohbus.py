"""The nodes' bus over Zenoh: ``building.transport.base.Bus`` on a ``zenoh.Session``, with the threading
rules of docs/protocol.md ("Threading of the nodes") and the node's main loop.

Per method, the helper of ``building.transport.bus`` it rests on and the thread its callback runs on:

* ``subscribe`` — ``bus.subscribe_callback`` (``indirect=False``, ``keep_thread_state``): Zenoh's own
  worker thread, under the node lock (``NodeLock.guard``); what the callback publishes goes out at
  once. This is the lockstep's hot path: one frame of Python around the state machine's handler.
  ``subscribe(main=True)``: the callback only puts the sample on the node's event queue, and the
  main thread runs the handler under ``locked()`` (a zone host's State: the steps of all its zones,
  and hundreds of puts, which on one of Zenoh's threads could wait on a full queue for that thread).
  ``subscribe(exact=keys)``: beside it, a subscriber on each of those keys with a ``RingChannel(1)``
  (no Python callback, never read), only so that senders name those keys by their declared id.
* ``watch`` — ``bus.subscribe_liveliness``; ``serve`` — a queryable; ``query`` — ``session.get``
  with a callback handler (it returns at once; it is fine inside a worker callback): their callbacks
  run on Zenoh's callback threads, under ``NodeLock.locked()``, so what they publish (or reply) goes
  out after the lock is released (``NodeLock.deferred``).
* ``publisher`` — ``bus.declare_pub`` (BLOCK, express unless asked not to), wrapped so that a ``put`` inside
  ``locked()`` waits for the lock's release (``bus.LockedPublisher``).

The main thread runs ``serve_until(machine, until)``: it sleeps on the node's event queue until the
machine's next deadline, then calls ``machine.tick()`` under ``locked()``; a callback that raised (a
bug) is re-raised there as ``NodeCrash``. ``wake()`` (the machines' ``wake`` hook) cuts the sleep
short.
"""

from __future__ import annotations

import contextlib
import queue
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from building.transport import bus as zbus
from building.transport.base import Clock, Priority, Query, Ticking

__all__ = ["NodeCrash", "ZenohBus"]


class NodeCrash(RuntimeError):
    """A callback raised (a bug): the node stops with the traceback (never taken for a user error)."""


class _Reply:
    """Sends a query's one answer and ends the query (``zenoh.Query.drop`` finalises it, so the
    querier's ``on_done`` need not wait for its timeout)."""

    __slots__ = ("_key", "_q")

    def __init__(self, q: zenoh.Query, key: str) -> None:
        self._q, self._key = q, key

    def ok(self, payload: bytes) -> None:
        try:
            self._q.reply(self._key, payload)
        finally:
            self._q.drop()  # type: ignore[no-untyped-call]  # (zenoh-python's stub)

    def err(self, message: str) -> None:
        try:
            self._q.reply_err(message)
        finally:
            self._q.drop()  # type: ignore[no-untyped-call]  # (zenoh-python's stub)


class _ZenohQuery:
    """``building.transport.base.Query`` over a ``zenoh.Query``: the answer goes out after the lock."""

    __slots__ = ("_key", "_node", "_params", "_reply")

    def __init__(self, node: zbus.NodeLock, q: zenoh.Query, own_key: str) -> None:
        self._node = node
        self._key = str(q.key_expr)
        self._params = str(q.parameters)
        self._reply = _Reply(q, own_key)

    @property
    def key(self) -> str:
        return self._key

    @property
    def parameters(self) -> str:
        return self._params

    def reply(self, payload: bytes, /) -> None:
        self._node.later(self._reply.ok, payload)

    def reply_err(self, message: str, /) -> None:
        self._node.later(self._reply.err, message)


class ZenohBus:
    """A node's ``Bus`` on an open Zenoh session (see the module docstring).

    Parameters
    ----------
    session : zenoh.Session
        Open; closed by its owner (``with bus.open_session(cfg) as s:``) after ``stop()``.
    name : str
        The node, for the message of a ``NodeCrash``.
    """

    def __init__(self, session: zenoh.Session, name: str = "node") -> None:
        self.session = session
        self.name = name
        self.events: queue.SimpleQueue[tuple[str, Any]] = queue.SimpleQueue()
        self.node = zbus.NodeLock(self.events)
        self._decls: list[Any] = []  # kept alive until the session closes

    # -- Bus --------------------------------------------------------------------------------
    def publisher(
        self,
        key: str,
        *,
        priority: Priority = "data",
        block: bool = True,
        remote_only: bool = False,
        express: bool = True,
    ) -> zbus.LockedPublisher:
        pub = zbus.declare_pub(
            self.session, key, priority=priority, block=block, remote_only=remote_only, express=express
        )
        self._decls.append(pub)
        return self.node.publisher(pub)

    def subscribe(
        self, key: str, fn: Callable[[str, bytes], None], *, main: bool = False, exact: Sequence[str] = ()
    ) -> zenoh.Subscriber[None]:
        for k in exact:  # declarations only: the samples land in a ring of one in Rust, never read
            self._decls.append(self.session.declare_subscriber(k, zenoh.handlers.RingChannel(1)))
        if main:  # to the main thread (serve_until), which runs it under locked()
            events = self.events

            def hand_over(k: str, payload: bytes) -> None:
                events.put(("call", (fn, k, payload)))

            sub = zbus.subscribe_callback(self.session, key, hand_over)
        else:
            sub = zbus.subscribe_callback(self.session, key, self.node.guard(fn))
        self._decls.append(sub)
        return sub

    def declare_token(self, key: str) -> zenoh.LivelinessToken:
        token = self.session.liveliness().declare_token(key)
        self._decls.append(token)
        return token

    def watch(
        self, key: str, fn: Callable[[str, bytes], None], *, history: bool = True
    ) -> zenoh.Subscriber[None]:
        sub = zbus.subscribe_liveliness(self.session, key, self.node.deferred(fn), history=history)
        self._decls.append(sub)
        return sub

    def serve(self, key: str, fn: Callable[[Query], None]) -> zenoh.Queryable[None]:
        run = self.node.deferred(fn)
        node = self.node

        def on_query(q: zenoh.Query) -> None:
            run(_ZenohQuery(node, q, key))

        qbl = self.session.declare_queryable(key, on_query, complete=True)
        self._decls.append(qbl)
        return qbl

    def query(
        self,
        selector: str,
        on_reply: Callable[[bytes], None],
        on_done: Callable[[tuple[str, ...]], None],
        *,
        timeout_s: float,
    ) -> None:
        reply, done = self.node.deferred(on_reply), self.node.deferred(on_done)
        errors: list[str] = []

        def on_sample(r: zenoh.Reply) -> None:  # replies and the drop run on one callback thread
            if r.ok is not None:
                reply(r.ok.payload.to_bytes())
            elif r.err is not None:
                errors.append(r.err.payload.to_string())

        def on_drop() -> None:
            done(tuple(errors))

        try:
            self.session.get(selector, zenoh.handlers.Callback(on_sample, on_drop), timeout=timeout_s)
        except zenoh.ZError as exc:
            raise zbus.BusError(f"query {selector!r} failed: {exc}") from exc

    # -- the main thread --------------------------------------------------------------------
    def locked(self) -> contextlib.AbstractContextManager[None]:
        """The node lock for the main thread (what is published inside goes out after it)."""
        return self.node.locked()

    def wake(self) -> None:
        """Wake ``serve_until`` (from any thread): the machine's deadline or state changed."""
        self.events.put(("wake", None))

    def stop(self) -> None:
        """No callback runs into the machine once this returns."""
        self.node.stop()

    def serve_until(
        self,
        machine: Ticking,
        until: Callable[[], bool],
        *,
        t_end: float = float("inf"),
        idle_s: float = 0.25,
        clock: Clock = time.perf_counter,
    ) -> bool:
        """Apply ``machine``'s deadlines until ``until()`` (True) or ``clock()`` reaches ``t_end``
        (False); sleeps at most ``idle_s`` at a time (a deadline is only ever moved by a callback).

        Raises
        ------
        NodeCrash
            When a callback or ``machine.tick()`` raised (the node has stopped).
        """
        events = self.events
        while not until():
            t = clock()
            if t >= t_end:
                return False
            wake = min(t_end, machine.next_deadline())  # a racy read is fine: only a wake-up time
            try:
                tag, item = events.get(timeout=max(0.0, min(idle_s, wake - t)))
            except queue.Empty:
                pass
            else:
                if tag == "error":
                    raise NodeCrash(f"{self.name}: a callback failed: {item!r}") from item
                if tag == "call":  # a subscriber's sample handed to this thread (subscribe(main=True))
                    fn, key, payload = item
                    try:
                        with self.node.locked():
                            if not self.node.stopped:
                                fn(key, payload)
                    except Exception as exc:  # a bug in the handler: never taken for a user error
                        self.node.stopped = True
                        raise NodeCrash(f"{self.name}: a callback failed: {exc!r}") from exc
            try:
                with self.node.locked():
                    if not self.node.stopped:
                        machine.tick()
            except Exception as exc:  # a bug in the deadline handling: never taken for a user error
                self.node.stopped = True
                raise NodeCrash(f"{self.name}: a deadline failed: {exc!r}") from exc
        return True
