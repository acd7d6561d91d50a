"""An in-memory, deterministic bus for the node state machines' unit tests (no Zenoh, no threads).

One ``MemoryNetwork`` is the wire; each node opens its own ``MemoryBus`` on it (``net.session(name)``),
which implements ``building.transport.base.Bus``. Nothing is delivered until the test pumps:

* **FIFO.** A ``put`` (or a token, a query, a reply) computes its deliveries at once — one per
  matching subscriber *declared at that moment*, as in Zenoh — and appends them to one FIFO;
  ``pump()`` runs them in order, on the caller's thread, until the FIFO is empty (callbacks may
  publish: what they put goes to the back). Same inputs, same order, same result.
* **Keys.** Zenoh key-expression semantics: ``*`` is one chunk, ``**`` zero or more chunks
  (``intersects``); bad expressions (``""``, ``a//b``, ``/a``, ``a/``, ``z*``) are refused.
* **Liveliness.** A token key is alive while at least one token on it is declared (as in Zenoh, two
  tokens on one key give one ``ALIVE`` and, when the last goes, one ``GONE``); ``watch(history=True)``
  reports the live ones. ``MemoryBus.close()`` is a crash: its tokens go, its declarations stop, and
  what was still queued for it is never delivered.
* **Queries.** A query is delivered to every matching queryable; the query ends when each has
  answered or returned without answering (Zenoh drops an unanswered query at the end of the callback),
  or at its timeout on the network's clock (checked by ``pump``) — then ``on_done`` gets
  ``"Timeout"``. With no queryable, ``on_done(())`` is queued at once.
* **Faults.** ``drop``, ``duplicate`` and ``hold`` (keep aside until ``release()``: a reorder) act on
  the next ``n`` messages on a key expression — optionally only on the deliveries to one session
  (``to=``) and only on payloads for which ``where(payload)`` is true; ``inject`` publishes raw bytes
  from a stranger. Every kind of delivery passes the faults: samples (their payload), liveliness
  events (``ALIVE``/``GONE``), queries (their parameters, UTF-8) and replies.

Deadlines: the nodes read the network's clock (a ``ManualClock`` by default, which only the test moves);
``settle(tickers)`` pumps, then moves the clock to the earliest deadline and ticks, until quiet.
"""

from __future__ import annotations

import functools
from collections import Counter, deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from building.transport.base import ALIVE, GONE, Clock, Priority, Query, Ticking

__all__ = ["ManualClock", "MemoryBus", "MemoryNetwork", "check_key_expr", "intersects"]


class ManualClock:
    """A clock that only moves when told (``advance``, ``set``); ``clock()`` reads it [s]."""

    def __init__(self, t0_s: float = 0.0) -> None:
        self.t_s = t0_s

    def __call__(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> None:
        if dt_s < 0:
            raise ValueError(f"a clock does not go back (dt_s = {dt_s})")
        self.t_s += dt_s

    def set(self, t_s: float) -> None:
        """Move to ``t_s`` (never back)."""
        self.t_s = max(self.t_s, t_s)


# --- key expressions -------------------------------------------------------------------------


@functools.lru_cache(maxsize=4096)
def check_key_expr(key: str) -> tuple[str, ...]:
    """The chunks of a valid key expression; ``ValueError`` for what Zenoh refuses (zenoh-notes §7.5)
    and for the ``$*`` sub-chunk wildcard, which this bus does not support."""
    if not isinstance(key, str) or not key:
        raise ValueError(f"invalid key expression {key!r}: empty")
    chunks = tuple(key.split("/"))
    for c in chunks:
        if not c:
            raise ValueError(f"invalid key expression {key!r}: empty chunk (leading, trailing or '//')")
        if c not in ("*", "**") and ("*" in c or "$" in c or "?" in c or "#" in c):
            raise ValueError(f"invalid key expression {key!r}: chunk {c!r}")
    return chunks


@functools.lru_cache(maxsize=65536)
def _inter(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a:
        return all(c == "**" for c in b)
    if not b:
        return all(c == "**" for c in a)
    if a[0] == "**":
        return _inter(a[1:], b) or _inter(a, b[1:])
    if b[0] == "**":
        return _inter(a, b[1:]) or _inter(a[1:], b)
    if a[0] == "*" or b[0] == "*" or a[0] == b[0]:
        return _inter(a[1:], b[1:])
    return False


def intersects(a: str, b: str) -> bool:
    """Whether two key expressions share a key (``a/*`` and ``a/b``; ``a/**`` and ``a``)."""
    return _inter(check_key_expr(a), check_key_expr(b))


# --- the network -----------------------------------------------------------------------------


@dataclass(eq=False)
class _Decl:
    """One declaration: ``kind`` is ``sub``, ``watch``, ``serve``, ``token`` or ``query`` (a querier's
    pending query, which receives the replies)."""

    bus: MemoryBus
    kind: str
    key: str
    fn: Callable[..., None] | None = None
    live: bool = True

    def undeclare(self) -> None:
        self.bus._undeclare(self)


@dataclass(eq=False)
class _Fault:
    action: str  # "drop" | "duplicate" | "hold"
    key: str
    n: int
    to: str | None
    where: Callable[[bytes], bool] | None
    hits: int = 0


@dataclass(eq=False)
class _PendingQuery:
    querier: _Decl
    on_reply: Callable[[bytes], None]
    on_done: Callable[[tuple[str, ...]], None]
    deadline: float
    open: int = 0
    errors: list[str] = field(default_factory=list)
    done: bool = False


_Delivery = tuple[_Decl, Callable[..., None], tuple[Any, ...]]


class MemoryNetwork:
    """The shared in-memory wire (see the module docstring).

    Parameters
    ----------
    clock : callable, optional
        The time source of the query timeouts, and the one to give the nodes; default a new
        ``ManualClock`` at 0 (``net.clock``).
    """

    def __init__(self, clock: Clock | None = None) -> None:
        self.clock: Clock = clock if clock is not None else ManualClock()
        self._fifo: deque[_Delivery] = deque()
        self._subs: list[_Decl] = []
        self._watchers: list[_Decl] = []
        self._queryables: list[_Decl] = []
        self._tokens: Counter[str] = Counter()
        self._faults: list[_Fault] = []
        self._held: list[_Delivery] = []
        self._queries: list[_PendingQuery] = []
        self._match: dict[str, list[_Decl]] = {}  # key -> live subscribers (cleared on any change)
        self.delivered = 0
        self._stranger = MemoryBus(self, "stranger")

    def session(self, name: str) -> MemoryBus:
        """A node's bus on this network (``name``: for ``to=`` in the faults, and for messages)."""
        return MemoryBus(self, name)

    # -- delivery ---------------------------------------------------------------------------
    def pump(self, limit: int = 1_000_000) -> int:
        """Deliver until nothing is queued; return how many deliveries ran.

        Raises
        ------
        RuntimeError
            After ``limit`` deliveries (a livelock: nodes that keep each other busy forever).
        """
        n = 0
        fifo = self._fifo
        while True:
            if self._queries:
                self._expire()
            if not fifo:
                return n
            if n >= limit:
                raise RuntimeError(f"the memory network did not settle after {limit} deliveries")
            decl, fn, args = fifo.popleft()
            if decl.live and decl.bus.open:
                n += 1
                self.delivered += 1
                fn(*args)

    @property
    def idle(self) -> bool:
        """Nothing is queued (held deliveries do not count)."""
        return not self._fifo

    def settle(self, tickers: Iterable[Ticking], until: Callable[[], bool] | None = None) -> None:
        """Pump; then move the clock to the earliest deadline of ``tickers``, tick them all, and
        pump again — until ``until()`` is true or nothing is queued and no deadline is left.

        The clock must be a ``ManualClock`` (it is moved)."""
        clock = self.clock
        if not isinstance(clock, ManualClock):
            raise TypeError("settle() moves the clock: the network needs a ManualClock")
        ts = list(tickers)
        while True:
            self.pump()
            if until is not None and until():
                return
            t = min((m.next_deadline() for m in ts), default=float("inf"))
            pending = min((q.deadline for q in self._queries if not q.done), default=float("inf"))
            t = min(t, pending)
            if t == float("inf"):
                return
            clock.set(t)
            for m in ts:
                m.tick()

    def _enqueue(self, key: str, data: bytes, targets: list[_Delivery]) -> None:
        """Queue the deliveries of one message, through the faults."""
        fault = self._fault_for(key, data, targets) if self._faults else None
        fifo = self._fifo
        if fault is None:
            fifo.extend(targets)
            return
        for item in targets:
            if fault.to is not None and item[0].bus.name != fault.to:
                fifo.append(item)
            elif fault.action == "drop":
                continue
            elif fault.action == "hold":
                self._held.append(item)
            else:  # duplicate
                fifo.append(item)
                fifo.append(item)

    def _fault_for(self, key: str, data: bytes, targets: list[_Delivery]) -> _Fault | None:
        for f in self._faults:
            if not intersects(f.key, key):
                continue
            if f.to is not None and not any(t[0].bus.name == f.to for t in targets):
                continue
            if f.where is not None and not f.where(data):
                continue
            f.hits += 1
            if f.hits >= f.n:
                self._faults.remove(f)
            return f
        return None

    # -- faults -----------------------------------------------------------------------------
    def _add_fault(
        self, action: str, key: str, n: int, to: str | None, where: Callable[[bytes], bool] | None
    ) -> None:
        check_key_expr(key)
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self._faults.append(_Fault(action, key, n, to, where))

    def drop(
        self, key: str, *, n: int = 1, to: str | None = None, where: Callable[[bytes], bool] | None = None
    ) -> None:
        """Lose the next ``n`` messages on ``key`` (to session ``to`` only, if given; only those
        whose payload satisfies ``where``)."""
        self._add_fault("drop", key, n, to, where)

    def duplicate(
        self, key: str, *, n: int = 1, to: str | None = None, where: Callable[[bytes], bool] | None = None
    ) -> None:
        """Deliver the next ``n`` messages on ``key`` twice, back to back."""
        self._add_fault("duplicate", key, n, to, where)

    def hold(
        self, key: str, *, n: int = 1, to: str | None = None, where: Callable[[bytes], bool] | None = None
    ) -> None:
        """Keep the next ``n`` messages on ``key`` aside until ``release()`` (a delay, a reorder)."""
        self._add_fault("hold", key, n, to, where)

    def release(self) -> int:
        """Queue the held deliveries, in the order they were held, behind what is queued now."""
        held, self._held = self._held, []
        self._fifo.extend(held)
        return len(held)

    def clear_faults(self) -> None:
        """Forget the faults not yet used up (held deliveries stay held)."""
        self._faults.clear()

    def inject(self, key: str, payload: bytes) -> None:
        """Publish raw ``payload`` on ``key`` from a stranger (no node sent it)."""
        self._stranger._put(key, payload)

    # -- bookkeeping ------------------------------------------------------------------------
    def _subscribers(self, key: str) -> list[_Decl]:
        subs = self._match.get(key)
        if subs is None:
            subs = [s for s in self._subs if intersects(s.key, key)]
            self._match[key] = subs
        return subs

    def _liveliness(self, key: str, state: bytes) -> None:
        targets: list[_Delivery] = [
            (w, w.fn, (key, state)) for w in self._watchers if intersects(w.key, key) and w.fn is not None
        ]
        self._enqueue(key, state, targets)

    def _expire(self) -> None:
        now = self.clock()
        for q in self._queries:
            if not q.done and now >= q.deadline:
                q.errors.append("Timeout")
                self._finish_query(q)
        self._queries = [q for q in self._queries if not q.done]

    def _finish_query(self, q: _PendingQuery) -> None:
        if q.done:
            return
        q.done = True
        self._fifo.append((q.querier, q.on_done, (tuple(q.errors),)))
        decls = q.querier.bus._decls
        if q.querier in decls:  # (it stays live until its on_done has run, or its bus closes)
            decls.remove(q.querier)


class _MemoryQuery:
    """A query as a queryable of the memory bus sees it (``building.transport.base.Query``)."""

    def __init__(self, net: MemoryNetwork, pq: _PendingQuery, own_key: str, key: str, params: str) -> None:
        self._net, self._pq, self._own_key = net, pq, own_key
        self._key, self._params = key, params
        self.answered = False

    @property
    def key(self) -> str:
        return self._key

    @property
    def parameters(self) -> str:
        return self._params

    def _answer(self) -> None:
        if self.answered:
            raise RuntimeError(f"query {self._key!r} was already answered")
        self.answered = True

    def reply(self, payload: bytes, /) -> None:
        self._answer()
        pq = self._pq
        if not pq.done:
            self._net._enqueue(self._own_key, payload, [(pq.querier, pq.on_reply, (payload,))])

    def reply_err(self, message: str, /) -> None:
        self._answer()
        self._pq.errors.append(message)


class _MemoryPublisher:
    __slots__ = ("_bus", "_key", "_remote_only")

    def __init__(self, bus: MemoryBus, key: str, remote_only: bool = False) -> None:
        self._bus, self._key, self._remote_only = bus, key, remote_only

    def put(self, data: bytes, /) -> None:
        self._bus._put(self._key, data, remote_only=self._remote_only)


class MemoryBus:
    """One node's bus on a ``MemoryNetwork`` (``building.transport.base.Bus``); ``close()`` = crash."""

    def __init__(self, net: MemoryNetwork, name: str) -> None:
        self.net = net
        self.name = name
        self.open = True
        self._decls: list[_Decl] = []
        self.published = 0

    def __repr__(self) -> str:
        return f"MemoryBus({self.name!r}{'' if self.open else ', closed'})"

    # -- Bus --------------------------------------------------------------------------------
    def publisher(
        self,
        key: str,
        *,
        priority: Priority = "data",
        block: bool = True,
        remote_only: bool = False,
        express: bool = True,
    ) -> _MemoryPublisher:
        check_key_expr(key)
        if priority not in ("data", "real_time", "data_low"):
            raise ValueError(f"unknown priority {priority!r}")
        return _MemoryPublisher(self, key, remote_only)

    def subscribe(
        self, key: str, fn: Callable[[str, bytes], None], *, main: bool = False, exact: Sequence[str] = ()
    ) -> _Decl:
        d = self._declare("sub", key, fn)
        self.net._subs.append(d)
        self.net._match.clear()
        return d

    def declare_token(self, key: str) -> _Decl:
        d = self._declare("token", key, None)
        net = self.net
        net._tokens[key] += 1
        if net._tokens[key] == 1:
            net._liveliness(key, ALIVE)
        return d

    def watch(self, key: str, fn: Callable[[str, bytes], None], *, history: bool = True) -> _Decl:
        d = self._declare("watch", key, fn)
        net = self.net
        net._watchers.append(d)
        if history:
            existing = sorted(k for k in net._tokens if intersects(key, k))
            net._fifo.extend((d, fn, (k, ALIVE)) for k in existing)
        return d

    def serve(self, key: str, fn: Callable[[Query], None]) -> _Decl:
        d = self._declare("serve", key, fn)
        self.net._queryables.append(d)
        return d

    def query(
        self,
        selector: str,
        on_reply: Callable[[bytes], None],
        on_done: Callable[[tuple[str, ...]], None],
        *,
        timeout_s: float,
    ) -> None:
        self._check_open()
        key, _, params = selector.partition("?")
        check_key_expr(key)
        net = self.net
        pq = _PendingQuery(self._declare("query", key, None), on_reply, on_done, net.clock() + timeout_s)
        targets = [q for q in net._queryables if q.live and intersects(q.key, key)]
        if not targets:
            net._finish_query(pq)
            return
        net._queries.append(pq)
        pq.open = len(targets)

        def run(qd: _Decl) -> None:
            mq = _MemoryQuery(net, pq, qd.key, key, params)
            try:
                assert qd.fn is not None
                qd.fn(mq)
            finally:
                if not mq.answered:
                    mq.answered = True  # dropped unanswered at the end of the callback (as Zenoh)
                pq.open -= 1
                if pq.open == 0:
                    net._finish_query(pq)

        net._enqueue(key, params.encode(), [(qd, run, (qd,)) for qd in targets])

    # -- crash ------------------------------------------------------------------------------
    def close(self) -> None:
        """The node's process is gone: its tokens disappear (``GONE`` where it was the last), its
        declarations stop, and nothing still queued for it is delivered."""
        if not self.open:
            return
        for d in list(self._decls):
            self._undeclare(d)
        self.open = False

    # -- internals --------------------------------------------------------------------------
    def _check_open(self) -> None:
        if not self.open:
            raise RuntimeError(f"{self!r} is closed")

    def _declare(self, kind: str, key: str, fn: Callable[..., None] | None) -> _Decl:
        self._check_open()
        check_key_expr(key)
        d = _Decl(self, kind, key, fn)
        self._decls.append(d)
        return d

    def _put(self, key: str, data: bytes, *, remote_only: bool = False) -> None:
        self._check_open()
        self.published += 1
        net = self.net
        to = [(s, s.fn, (key, data)) for s in net._subscribers(key) if not (remote_only and s.bus is self)]
        net._enqueue(key, data, [(s, fn, args) for s, fn, args in to if fn is not None])

    def _undeclare(self, d: _Decl) -> None:
        if not d.live:
            return
        d.live = False
        net = self.net
        if d in self._decls:
            self._decls.remove(d)
        if d.kind == "sub":
            net._subs.remove(d)
            net._match.clear()
        elif d.kind == "watch":
            net._watchers.remove(d)
        elif d.kind == "serve":
            net._queryables.remove(d)
        elif d.kind == "token":
            net._tokens[d.key] -= 1
            if net._tokens[d.key] == 0:
                del net._tokens[d.key]
                net._liveliness(d.key, GONE)
