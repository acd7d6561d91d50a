"""Count what Zenoh's access control refuses at this node, per certificate subject (and the TLS
handshakes its listeners refuse, by reason).

Zenoh 1.10 drops a message its access control denies without telling the application; it says so
only in its own log, at ``trace`` level, on the ``zenoh::net::routing::interceptor::access_control``
target — in the same stream as a line for every message it *allows*, one per message and link, in and
out (a default of deny checks both ways). So a node that counts its refusals (``install()``, in the
node CLIs when they run secure):

* turns that one target up to ``trace`` (``log_filter``; ``bus.open_session`` applies it);
* points its file descriptor 1, where Zenoh's Rust log goes, at a pipe (Python's own ``sys.stdout``
  keeps the original), which a daemon thread reads in batches: it passes every other line on to the
  original stdout unchanged, and of the access-control lines keeps only counts (``DenialCounter``), so
  the node's log grows by one warning per (subject, refused kind of message), not by a line per
  message, also under a flood;
* reports ``denials()``: ``{subject: {"<what> <key>": n}}`` — the subject is the common name of the
  certificate the refused message came with (``zone-west``), the key what it was sent on.

What the log says, and what is counted (``DenialCounter.feed``):

* ``Using cached result: <zid> is unauthorized to <what> on <key>`` — a message refused whose key
  the sender named by a declared id (the key was declared on that link: a publisher's, or a
  subscriber's without wildcards, so the plant declares each zone's command key); counted, the subject
  the certificate that zid presented in the cache computation before;
* ``<zid> on <subject> is unauthorized to <what> on <key>`` — a message refused whose key went as a
  declared prefix plus a suffix, or in full (Zenoh looks the rules up for every such message: the
  "uncached" form, longer and dearer); counted; the same form, in a block right after ``ACL
  (ingress): caching permissions for `<key>` ...`` on the same thread (nine kinds in order, each once
  per subject of the link: a kind repeats only with another subject), is Zenoh working out its cache
  for a newly declared key, not a message (not counted; it also teaches the counter which certificate
  a zid presented);
* ``<zid> on <subject> has an authorization error to <what> on <key>: ...`` (debug): refused, counted;
* ``<reason>. Hint: increase the system open file limit.`` (``zenoh_link_tls``, warn): a TLS handshake
  the node's listener refused (no certificate, another CA's), counted under ``TLS handshake`` by reason
  (the peer has no name the node trusts).

The format is Zenoh's, not an API: ``tests/unit/test_acl_audit.py`` holds lines recorded from
Zenoh 1.10.2 (and replays whole recorded logs of an attacked plant and router), and
``tests/integration/test_attacks.py`` checks that an attack is counted to the message and a clean run
counts nothing, so a change of format shows up as a failing test, not as silent zeros.
``ZONEMPC_ACL_RAW=DIR`` (``ENV_RAW``) also appends every byte read from the pipe to
``DIR/acl-<pid>.raw``, to check or replay the counts.

What the counts are worth: Zenoh writes a refused message's key raw, and a key may hold a newline, so a
session past the TLS handshake (one with a certificate of the building's CA) can forge whole log lines
through a key it knows will be refused — extra refusals charged to any name, or one real refusal hidden
per forged message. Exact against the log; against a stolen zone key, evidence rather than proof
(docs/deployment.md). A failing counter (``_handle``) or raw copy (``_tee``) is logged once and the
pipe keeps draining: Zenoh's log thread never blocks on a pipe nobody reads.

Cost: Zenoh formats and writes a line per message and link (about 225 bytes cached, 330 not; in the
default building's lockstep the plant writes 13 a step, central 12, each other zone 4, every one of them
cached since the plant declares the command keys); the reader takes them in batches (every 50 ms
unless the pipe is filling), and a batch without a refusal or a cache computation costs a few scans at
C speed (``DenialCounter.feed_chunk``: 0.8 µs a line). Measured with ``benchmarks/secure_runs.py
--uncounted`` (docs/performance.md, "Security's cost"): the plant and six zones use about 0.5 ms more
CPU per step than secure without counting (3.9 against 3.4 ms; insecure 3.1), most of it Zenoh's
formatting and writing; ``ZONEMPC_COUNT_REFUSALS=0`` turns it off. No ``zenoh`` import here: ``bus``
owns the sessions.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import logging
import os
import re
import select
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Final

__all__ = [
    "ENV_COUNT",
    "ENV_RAW",
    "MAX_SUBJECTS",
    "MAX_WHATS",
    "TARGET",
    "TLS_SUBJECT",
    "TLS_TARGET",
    "Audit",
    "DenialCounter",
    "denials",
    "install",
    "installed",
    "log_filter",
]

TARGET: Final = "zenoh::net::routing::interceptor::access_control"
TLS_TARGET: Final = "zenoh_link_tls"
TLS_SUBJECT: Final = "TLS handshake"
"""The subject under which refused TLS handshakes are counted (no certificate, another CA's: the peer
has no name the node trusts), by Zenoh's reason."""
_TLS_SEP: Final = f" {TLS_TARGET}::unicast: "
_TLS_HINT: Final = ". Hint: increase the system open file limit."  # Zenoh's words on any accept error
ENV_COUNT: Final = "ZONEMPC_COUNT_REFUSALS"
ENV_RAW: Final = "ZONEMPC_ACL_RAW"
"""A directory: every byte read from the pipe is also appended to ``<dir>/acl-<pid>.raw`` (to replay
the counter on what Zenoh wrote; off by default, a flood writes megabytes)."""
"""``0`` turns the counting off (``install`` does nothing; the results say None: not counted)."""
MAX_WHATS: Final = 32
"""Distinct ``"<what> <key>"`` counted per subject; beyond them into ``"other"``."""
MAX_SUBJECTS: Final = 64
"""Distinct subjects counted; beyond them into ``"other"`` (subjects are certificate names of one CA,
but a subject Zenoh names only by a zid could be new for every session)."""

_log = logging.getLogger(__name__)

_ANSI: Final = re.compile(r"\x1b\[[0-9;]*m")
_SEP: Final = f" {TARGET}: "
_LEVELS: Final = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR")
_USING: Final = "Using cached result: "
_UN: Final = " is unauthorized to "
_OK: Final = " is authorized to "
_CACHING: Final = re.compile(
    r"^ACL \((?P<flow>ingress|egress)\): caching permissions for `(?P<key>.*)` \.\.\.$"
)
_ERROR: Final = re.compile(
    r"^(?P<zid>\S+) on (?P<subject>\S+) has an authorization error to (?P<what>.+?) on (?P<key>\S+?): "
)
_CN: Final = re.compile(r"CertCommonName\(([^)]*)\)")
# the fast path of a batch without refusals (feed_chunk): markers of a batch to parse
_SEP_B: Final = _SEP.encode()
_CACHING_B: Final = b"caching permissions"
_SLOW_B: Final = (_UN.encode(), b" has an authorization error to ", b" WARN ", b" ERROR ", b"\x1b")
_USER: Final = re.compile(r"Username\(([^)]*)\)")
# the order in which Zenoh works out a key's cache (compute_keyexpr_cache)
_CACHE_ORDER: Final = (
    "Query",
    "Reply",
    "Put",
    "Delete",
    "Declare/Undeclare Subscriber",
    "Declare/Undeclare Queryable",
    "Declare/Undeclare Liveliness Token",
    "Liveliness Query",
    "Declare Liveliness Subscriber",
)


def log_filter(current: str | None) -> str:
    """Zenoh's log filter (``RUST_LOG`` syntax) ``current`` (default ``error``) with the access-control
    target at ``trace`` and the TLS link's at ``warn`` (a refused handshake)."""
    return f"{current or 'error'},{TARGET}=trace,{TLS_TARGET}=warn"


class DenialCounter:
    """Counts the refusals in Zenoh's access-control log lines (module docstring); not thread-safe.

    ``feed(line)`` returns True when the line is the access-control target's below ``WARN`` (consumed:
    not to be passed on), False for any other line. ``on_first(subject, what)`` is called the first
    time a subject is refused a kind of message (for a warning).
    """

    def __init__(self, on_first: Callable[[str, str], None] | None = None) -> None:
        self.counts: dict[str, dict[str, int]] = {}
        self.subject_of: dict[str, str] = {}  # zid -> the certificate (or user) it presented
        # thread -> (key, flow, position in the order, the subject of its last line)
        self._block: dict[str, tuple[str, str, int, str]] = {}
        self._on_first = on_first

    def feed_chunk(self, whole: bytes) -> bytes:
        """Feed whole lines (``whole`` ends with a newline); return those to pass on (every line not
        consumed by ``feed``). A batch that holds only access-control lines, no refusal and no cache
        computation (the usual one: a line per message let through) costs a few scans at C speed: of
        the computations left open before it, only the lines of their own threads are parsed, until
        they end. Any other batch is parsed line by line."""
        n = whole.count(b"\n")
        if (
            n
            and whole.count(_SEP_B) == n
            and _CACHING_B not in whole
            and not any(m in whole for m in _SLOW_B)
        ):
            for thread in list(self._block):  # left open: that thread's lines, to the block's end
                mark = f" {thread} ".encode()
                if mark in whole:
                    for ln in whole.split(b"\n"):
                        if mark in ln:
                            self.feed(ln.decode("utf-8", "replace"))
                            if thread not in self._block:
                                break
            return b""
        lines = whole.split(b"\n")[:-1]
        return b"".join(ln + b"\n" for ln in lines if not self.feed(ln.decode("utf-8", "replace")))

    def feed(self, line: str) -> bool:
        # string operations, not one big regex: a node feeds a line per message it receives
        if "\x1b" in line:
            line = _ANSI.sub("", line)
        i = line.find(_SEP)
        if i < 0:
            return self._tls(line)
        head = line[:i].split()  # time, level, [thread name], ThreadId(n)
        if len(head) < 3 or head[1] not in _LEVELS or not head[-1].startswith("ThreadId("):
            return False
        if head[1] in ("WARN", "ERROR"):
            return False
        thread, msg = head[-1], line[i + len(_SEP) :].rstrip("\r\n")
        if msg.startswith(_USING):
            self._block.pop(thread, None)
            zid, un, tail = msg[len(_USING) :].partition(_UN)
            if un:
                what, _, key = tail.rpartition(" on ")
                self._count(self.subject_of.get(zid, f"zid {zid}"), what, key)
            return True
        if msg.startswith("ACL ("):
            c = _CACHING.match(msg)
            if c is not None:
                self._block[thread] = (c["key"], c["flow"], -1, "")
            return True
        left, un, tail = msg.partition(_UN)
        if not un:
            left, ok, tail = msg.partition(_OK)
        if (un or ok) and " on " in left:
            zid, _, subject = left.partition(" on ")
            if zid not in self.subject_of:
                self.subject_of[zid] = self._subject(subject, zid)
            what, _, key = tail.rpartition(" on ")
            if not self._in_block(thread, what, key, subject) and un:
                self._count(self.subject_of[zid], what, key)
            return True
        self._block.pop(thread, None)
        e = _ERROR.match(msg)
        if e is not None:
            self._count(self._subject(e["subject"], e["zid"]), e["what"], e["key"])
        return True

    def _tls(self, line: str) -> bool:
        """A TLS handshake the node's listener refused (Zenoh warns, then pauses its accept loop)."""
        i = line.find(_TLS_SEP)
        msg = line[i + len(_TLS_SEP) :].rstrip("\r\n") if i >= 0 else ""
        if not msg.endswith(_TLS_HINT):
            return False
        self._count(TLS_SUBJECT, msg.removesuffix(_TLS_HINT), "")
        return True

    @staticmethod
    def _subject(text: str, zid: str) -> str:
        cn = _CN.search(text) or _USER.search(text)
        return cn.group(1) if cn is not None else f"zid {zid}"

    def _in_block(self, thread: str, what: str, key: str, subject: str) -> bool:
        """``what`` on ``key`` by ``subject`` continues the cache computation under way on ``thread``:
        the nine kinds in order, each once per subject of the link (Zenoh tries the next subject after
        a refusal), so a kind repeats only with another subject; else that block is over. (A message
        refused right after a computation of its key on its thread is a message, at most one line
        taken for the computation's next kind, not a run of them.)"""
        blk = self._block.get(thread)
        if blk is None:
            return False
        bkey, flow, pos, last = blk
        if key == bkey:
            for j in (pos, pos + 1):
                if (
                    0 <= j < len(_CACHE_ORDER)
                    and what == f"{_CACHE_ORDER[j]} ({flow})"
                    and (j > pos or subject != last)
                ):
                    self._block[thread] = (bkey, flow, j, subject)
                    return True
        del self._block[thread]
        return False

    def _count(self, subject: str, what: str, key: str) -> None:
        if subject not in self.counts and len(self.counts) >= MAX_SUBJECTS:
            subject = "other"
        per = self.counts.setdefault(subject, {})
        item = f"{what} {key}" if key else what
        if item not in per and len(per) >= MAX_WHATS:
            item = "other"
        if item not in per and self._on_first is not None:
            self._on_first(subject, item)
        per[item] = per.get(item, 0) + 1


class Audit:
    """fd 1 pointed at a pipe read by a daemon thread (module docstring). ``denials()`` is safe from any
    thread; ``close()`` puts fd 1 back."""

    BATCH_S: Final = 0.05
    PIPE_BYTES: Final = 1 << 20

    def __init__(self) -> None:
        self.counter = DenialCounter(self._warn)
        self._lock = threading.Lock()
        self._tail = b""
        self._failed = False
        # the raw copy opens first: an error here must leave fd 1 as it was (nobody would read the pipe)
        raw_dir = os.environ.get(ENV_RAW, "").strip()
        self._raw = open(Path(raw_dir) / f"acl-{os.getpid()}.raw", "ab", buffering=0) if raw_dir else None  # noqa: SIM115
        sys.stdout.flush()
        self._orig = os.dup(1)
        r, w = os.pipe()
        with contextlib.suppress(OSError, AttributeError):  # Linux: room for a flood's burst
            fcntl.fcntl(w, fcntl.F_SETPIPE_SZ, self.PIPE_BYTES)  # type: ignore[attr-defined,unused-ignore]
        os.set_blocking(r, False)
        os.dup2(w, 1)
        os.close(w)
        self._r = r
        # Python's own output goes where it went (line-buffered as before), not through the pipe; a
        # line in one write (write_through would make print's text and its newline two), so that the
        # reader's pass-through of Zenoh's lines to the same fd cannot land in the middle of it
        self._stdout = sys.stdout
        sys.stdout = io.TextIOWrapper(
            io.FileIO(self._orig, "w", closefd=False),
            encoding=getattr(sys.stdout, "encoding", None) or "utf-8",
            errors="replace",
            line_buffering=True,
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="acl-audit", daemon=True)
        self._thread.start()

    @staticmethod
    def _warn(subject: str, item: str) -> None:
        _log.warning("access control refused %s: %s (counted; further ones are not logged)", subject, item)

    def _drain(self) -> int:
        """Read what the pipe holds now and handle it (under the lock); bytes read."""
        n = 0
        with self._lock:
            while True:
                try:
                    data = os.read(self._r, self.PIPE_BYTES)
                except OSError as exc:
                    if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                        break
                    raise
                if not data:
                    break
                n += len(data)
                self._tee(data)
                self._handle(data)
        return n

    def _tee(self, data: bytes) -> None:
        """The raw copy (``ENV_RAW``); a write that fails (a full disk) ends the copy, not the reader."""
        if self._raw is None:
            return
        try:
            self._raw.write(data)
        except OSError as exc:
            _log.warning("%s: the raw copy of the log pipe stopped: %s", ENV_RAW, exc)
            with contextlib.suppress(OSError):
                self._raw.close()
            self._raw = None

    def _handle(self, data: bytes) -> None:
        buf = self._tail + data
        cut = buf.rfind(b"\n") + 1
        whole, self._tail = buf[:cut], buf[cut:]
        if not whole:
            return
        if self._failed:  # the counter broke once: pass everything on, so the pipe keeps draining
            self._write(whole)
            return
        try:
            out = self.counter.feed_chunk(whole)
        except Exception:  # a bug must not stop the reader: Zenoh's log would fill the pipe and block
            _log.exception("access-control refusals no longer counted (the log is passed on as is)")
            self._failed = True
            out = whole
        if out:
            self._write(out)

    def _write(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            while data:
                data = data[os.write(self._orig, data) :]

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._r], [], [], 0.2)
            if not ready:
                with self._lock:  # a partial line (not Zenoh's: its lines come whole) goes on
                    if self._tail:
                        self._write(self._tail)
                        self._tail = b""
                continue
            if self._drain() < self.PIPE_BYTES // 4:
                self._stop.wait(self.BATCH_S)  # let lines gather: one wake-up per batch, not per line

    def denials(self) -> dict[str, dict[str, int]]:
        """What was refused so far (everything written to the pipe before the call)."""
        self._drain()
        with self._lock:
            self._tee(b"# denials() read here\n")
            return {s: dict(sorted(w.items())) for s, w in sorted(self.counter.counts.items())}

    def close(self) -> None:
        """Stop reading and put fd 1 (and ``sys.stdout``) back."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._drain()
        with self._lock:
            if self._tail:
                self._write(self._tail)
                self._tail = b""
            if self._raw is not None:
                self._raw.close()
                self._raw = None
        sys.stdout.flush()
        sys.stdout = self._stdout
        os.dup2(self._orig, 1)
        os.close(self._r)
        os.close(self._orig)


_audit: Audit | None = None


def install() -> Audit | None:
    """Count this process's access-control refusals from now on (once per process; call it before the
    first Zenoh session opens, from a node's CLI, never in a test process). None where fd 1 cannot be
    redirected (then nothing is counted) or ``ZONEMPC_COUNT_REFUSALS=0``."""
    global _audit
    if os.environ.get(ENV_COUNT, "").strip() == "0":
        return None
    if _audit is None:
        try:
            _audit = Audit()
        except OSError as exc:
            _log.warning("access-control refusals not counted: %s", exc)
            return None
    return _audit


def installed() -> bool:
    return _audit is not None


def denials() -> dict[str, dict[str, int]] | None:
    """``{subject: {"<what> <key>": n}}`` refused at this node so far; None when not counted
    (``install`` not called: an insecure node, or a process that is not a node's CLI)."""
    return _audit.denials() if _audit is not None else None
