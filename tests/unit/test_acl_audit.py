"""Counting access-control refusals from Zenoh's log lines (building.transport.acl_audit).

The lines are the forms Zenoh 1.10.2 writes (recorded from a secure run under attack, zids shortened);
the fd-1 pipe is exercised in a child process (never in the test process, whose fd 1 pytest owns)."""

from __future__ import annotations

import json
import lzma
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from building.transport.acl_audit import ENV_RAW, MAX_WHATS, TARGET, DenialCounter, log_filter

WEST, EAST, PLANT = "a1" * 16, "b2" * 16, "c3" * 16
B = "zonempc/attack"
T2 = "app-0 ThreadId(02)"


def _line(msg: str, *, thread: str = T2, level: str = "TRACE", target: str = TARGET) -> str:
    return f"2026-12-18T14:55:35.030126Z {level} {thread} {target}: {msg}\n"


def _subject(zid: str, cn: str) -> str:
    return f"{zid} on Interface(lo)+CertCommonName({cn})+Transport(Tls)+{zid}"


def _action(zid: str, cn: str, what: str, key: str, *, allowed: bool, thread: str = T2) -> str:
    verdict = "authorized" if allowed else "unauthorized"
    return _line(f"{_subject(zid, cn)} is {verdict} to {what} on {key}", thread=thread)


def _cache_block(zid: str, cn: str, key: str, denied: set[str], *, thread: str = T2) -> list[str]:
    """What Zenoh writes when it works out its cache for a newly declared key: nine verdicts."""
    dec = "Declare/Undeclare"
    kinds = ["Query", "Reply", "Put", "Delete", f"{dec} Subscriber", f"{dec} Queryable",
             f"{dec} Liveliness Token", "Liveliness Query", "Declare Liveliness Subscriber"]  # fmt: skip
    head = _line(f"ACL (ingress): caching permissions for `{key}` ...", thread=thread)
    return [head] + [
        _action(zid, cn, f"{k} (ingress)", key, allowed=k not in denied, thread=thread) for k in kinds
    ]


def _cached(zid: str, what: str, key: str, *, allowed: bool) -> str:
    verdict = "authorized" if allowed else "unauthorized"
    return _line(f"Using cached result: {zid} is {verdict} to {what} on {key}")


def test_refusals_are_counted_by_certificate_and_cache_computations_are_not() -> None:
    c = DenialCounter()
    lines = [
        _line("Access control is enabled", level="DEBUG", thread="ThreadId(01)"),
        # west declares a State publisher: the cache says no to Put, Reply, Delete, ... (not messages)
        *_cache_block(
            WEST, "zone-west", f"{B}/plant/state", {"Put", "Reply", "Delete", "Declare/Undeclare Queryable"}
        ),
        # the plant's own block on the same key, all allowed
        *_cache_block(PLANT, "plant", f"{B}/plant/state", set()),
    ]  # fmt: skip
    lines += [_cached(WEST, "Put (ingress)", f"{B}/plant/state", allowed=False)] * 7
    lines += [_cached(PLANT, "Put (ingress)", f"{B}/plant/state", allowed=True)] * 7
    # commands on an undeclared key: one verdict per message, west's refused, east's allowed
    for _ in range(5):
        lines.append(_action(WEST, "zone-west", "Put (ingress)", f"{B}/zone/east/command", allowed=False))
        lines.append(_action(EAST, "zone-east", "Put (ingress)", f"{B}/zone/east/command", allowed=True))
    error = f"{_subject(WEST, 'zone-west')} has an authorization error to Query (ingress) on {B}/x: boom"
    lines.append(_line(error, level="DEBUG"))
    consumed = [c.feed(ln) for ln in lines]
    assert all(consumed)  # every line of the target is kept out of the log
    assert c.counts == {
        "zone-west": {
            f"Put (ingress) {B}/plant/state": 7,
            f"Put (ingress) {B}/zone/east/command": 5,
            f"Query (ingress) {B}/x": 1,
        }
    }
    assert c.subject_of == {WEST: "zone-west", PLANT: "plant", EAST: "zone-east"}


def test_a_message_right_after_a_block_on_another_thread_or_key_is_a_message() -> None:
    c = DenialCounter()
    key = f"{B}/zone/central/plan"
    block = _cache_block(WEST, "zone-west", key, {"Put", "Delete"})
    # a refused put on another thread lands in the middle of the block: a message
    other = _action(WEST, "zone-west", "Put (ingress)", key, allowed=False, thread="ThreadId(01)")
    for ln in [*block[:4], other, *block[4:]]:
        c.feed(ln)
    # after the block, the same kind on the same key and thread starts over: a message too
    c.feed(_action(WEST, "zone-west", "Put (ingress)", key, allowed=False))
    assert c.counts == {"zone-west": {f"Put (ingress) {key}": 2}}


def test_ansi_colours_other_targets_and_warnings_pass_through() -> None:
    c = DenialCounter()
    coloured = (
        f"\x1b[2m2026-12-18T14:55:35.030126Z\x1b[0m \x1b[35mTRACE\x1b[0m \x1b[2mapp-0\x1b[0m ThreadId(02) "
        f"\x1b[2m{TARGET}\x1b[0m\x1b[2m:\x1b[0m Using cached result: {WEST} is unauthorized to Put (ingress) "
        f"on {B}/plant/state\n"
    )
    assert c.feed(coloured)
    assert not c.feed(_line("link closed", target="zenoh_transport::unicast", level="ERROR"))
    assert not c.feed(_line("something the operator should see", level="WARN"))
    assert not c.feed("plain text from a child process\n")
    assert c.counts == {f"zid {WEST}": {f"Put (ingress) {B}/plant/state": 1}}  # zid never seen with a name


def test_counts_are_bounded_under_a_flood_of_new_keys() -> None:
    firsts: list[tuple[str, str]] = []
    c = DenialCounter(lambda s, w: firsts.append((s, w)))
    for i in range(10 * MAX_WHATS):
        c.feed(_action(WEST, "zone-west", "Put (ingress)", f"{B}/zone/east/x{i}", allowed=False))
    per = c.counts["zone-west"]
    assert len(per) == MAX_WHATS + 1
    assert per["other"] == 9 * MAX_WHATS
    assert sum(per.values()) == 10 * MAX_WHATS
    assert len(firsts) == MAX_WHATS + 1  # one warning per kind, "other" included


def test_log_filter_keeps_the_base_and_adds_the_target() -> None:
    assert log_filter(None) == f"error,{TARGET}=trace,zenoh_link_tls=warn"
    assert log_filter("warn,zenoh=debug") == f"warn,zenoh=debug,{TARGET}=trace,zenoh_link_tls=warn"


def test_refused_tls_handshakes_are_counted_by_reason() -> None:
    """What a listener logs when a peer without a certificate, or with another CA's, tries to connect
    (recorded from Zenoh 1.10.2)."""
    c = DenialCounter()
    hint = ". Hint: increase the system open file limit."
    for reason in [
        "peer sent no certificates",
        "received fatal alert: DecryptError",
        "peer sent no certificates",
    ]:
        line = (
            f"2026-12-18T16:04:14.696670Z  WARN acc-0 ThreadId(05) zenoh_link_tls::unicast: {reason}{hint}\n"
        )
        assert c.feed(line)  # counted, not logged
    assert c.counts == {
        "TLS handshake": {"peer sent no certificates": 2, "received fatal alert: DecryptError": 1}
    }


CHILD = textwrap.dedent(
    """
    import json, os, sys, threading
    from building.transport import acl_audit
    audit = acl_audit.install()
    assert acl_audit.installed()
    line = sys.argv[1].encode()
    def flood():  # what Zenoh's threads do: whole lines straight to fd 1
        for _ in range(int(sys.argv[2])):
            os.write(1, line)
    ts = [threading.Thread(target=flood) for _ in range(2)]
    for t in ts: t.start()
    os.write(1, b"native line passed on\\n")
    print("python line", flush=True)
    for t in ts: t.join()
    print(json.dumps(acl_audit.denials()), flush=True)
    audit.close()
    os.write(1, b"after close\\n")
    """
)


def test_fd1_pipe_counts_a_flood_and_passes_the_rest_on(tmp_path: Path) -> None:
    n = 50_000
    line = _cached(WEST, "Put (ingress)", f"{B}/plant/state", allowed=False)
    out = tmp_path / "out.txt"
    with out.open("wb") as fh:
        r = subprocess.run(
            [sys.executable, "-c", CHILD, line, str(n)],
            stdout=fh,
            stderr=subprocess.PIPE,
            timeout=120,
            env={**os.environ, ENV_RAW: str(tmp_path)},
        )
    assert r.returncode == 0, r.stderr.decode()
    text = out.read_text().splitlines()
    # 100,000 refusals (about 15 MB of Zenoh log) became one count, and the log holds 4 lines
    assert len(text) == 4, text[:5]
    assert {"native line passed on", "python line", "after close"} <= set(text)
    assert json.loads(next(t for t in text if t.startswith("{"))) == {
        f"zid {WEST}": {f"Put (ingress) {B}/plant/state": 2 * n}
    }
    assert r.stderr.decode().count("access control refused") == 1
    # ZONEMPC_ACL_RAW: every byte the reader took from the pipe, in a file of the child's pid
    (raw,) = tmp_path.glob("acl-*.raw")
    assert raw.read_bytes().count(line.encode()) == 2 * n
    assert b"native line passed on\n" in raw.read_bytes()


BROKEN_CHILD = textwrap.dedent(
    """
    import os, sys
    from building.transport import acl_audit
    before = os.fstat(1).st_ino
    audit = acl_audit.install()
    if sys.argv[1] == "missing-raw-dir":  # nothing installed, and fd 1 left where it went
        assert audit is None and not acl_audit.installed()
        assert os.fstat(1).st_ino == before
        os.write(1, b"x" * 2_000_000 + b"\\n")  # more than the pipe holds: would block on a pipe
        print("wrote past the pipe", flush=True)
    else:  # the counter breaks: the reader passes everything on and keeps the pipe draining
        def boom(whole):
            raise RuntimeError("counter bug")
        audit.counter.feed_chunk = boom
        line = sys.argv[2].encode()
        for _ in range(20_000):  # about 5 MB: five times the pipe
            os.write(1, line)
        audit.close()
        print("wrote past the pipe", flush=True)
    """
)


@pytest.mark.parametrize("case", ["missing-raw-dir", "counter-error"])
def test_a_broken_audit_never_leaves_fd1_on_a_pipe_nobody_reads(tmp_path: Path, case: str) -> None:
    line = _cached(EAST, "Put (ingress)", f"{B}/plant/state", allowed=True)
    out = tmp_path / "out.txt"
    with out.open("wb") as fh:
        r = subprocess.run(
            [sys.executable, "-c", BROKEN_CHILD, case, line],
            stdout=fh,
            stderr=subprocess.PIPE,
            timeout=120,
            env={**os.environ, ENV_RAW: str(tmp_path / "no-such-dir") if case == "missing-raw-dir" else ""},
        )
    assert r.returncode == 0, r.stderr.decode()
    data = out.read_bytes()
    assert data.endswith(b"wrote past the pipe\n")
    if case == "missing-raw-dir":
        assert b"refusals not counted" in r.stderr
    else:  # every line passed on unchanged, the error logged once
        assert data.count(line.encode()) == 20_000
        assert r.stderr.decode().count("no longer counted") == 1


def _stream(seed: int, p_refused: float) -> list[str]:
    """A node's log as Zenoh writes it: mostly messages let through, cache computations, refusals here
    and there (cached and not), a line of another target now and then; two threads."""
    rng = np.random.default_rng(seed)
    lines: list[str] = []
    keys = [f"{B}/plant/state", f"{B}/zone/east/command", f"{B}/zone/central/plan"]
    for i in range(3000):
        r = rng.random()
        key = keys[int(rng.integers(len(keys)))]
        thread = T2 if rng.random() < 0.8 else "ThreadId(01)"
        if r < 0.6:
            lines.append(_cached(EAST, "Put (ingress)", key, allowed=True))
        elif r < 0.75:
            lines.append(_action(EAST, "zone-east", "Put (ingress)", key, allowed=True, thread=thread))
        elif r < 0.9 and rng.random() > p_refused:
            lines.append(_cached(PLANT, "Put (ingress)", key, allowed=True))
        elif r < 0.8:
            lines += _cache_block(WEST, "zone-west", key, {"Put", "Delete"}, thread=thread)
        elif r < 0.85:
            lines.append(_cached(WEST, "Put (ingress)", key, allowed=False))
        elif r < 0.9:
            lines.append(_action(WEST, "zone-west", "Put (ingress)", key, allowed=False, thread=thread))
        elif r < 0.92:
            if rng.random() < 10 * p_refused:
                lines.append(_line(f"link {i} closed", target="zenoh_transport::unicast", level="WARN"))
        else:
            lines.append(_cached(PLANT, "Put (ingress)", key, allowed=True))
    return lines


@pytest.mark.parametrize(("seed", "p_refused"), [(1, 1.0), (2, 0.05), (3, 0.01)])
def test_batches_count_as_the_lines_one_by_one(seed: int, p_refused: float) -> None:
    """feed_chunk's fast path (batches without a refusal) against feed on every line: the same counts,
    the same lines passed on, for batches cut anywhere between lines (1 to 5 lines, or up to 400)."""
    lines = _stream(seed, p_refused)
    one = DenialCounter()
    passed_one = [ln for ln in lines if not one.feed(ln)]
    rng = np.random.default_rng(100 + seed)
    chunked = DenialCounter()
    fed = 0
    slow = chunked.feed

    def feed(line: str) -> bool:
        nonlocal fed
        fed += 1
        return slow(line)

    chunked.feed = feed  # type: ignore[method-assign]
    passed: list[bytes] = []
    i = 0
    while i < len(lines):
        n = int(rng.integers(1, 6) if rng.random() < 0.5 else rng.integers(1, 400))  # a read: lines or many
        passed.append(chunked.feed_chunk("".join(lines[i : i + n]).encode()))
        i += n
    assert chunked.counts == one.counts
    assert b"".join(passed).decode() == "".join(passed_one)
    assert sum(one.counts["zone-west"].values()) > (100 if p_refused == 1.0 else 0)
    if p_refused < 0.05:
        assert fed < len(lines)  # long batches without a refusal took the fast path


def test_a_cache_computation_split_over_three_reads_is_not_counted() -> None:
    """A read that ends right after ``caching permissions``, one that holds only allowed lines of the
    computation (the fast path), then one with its refusals: still the cache's, not messages (found in
    a router's log: a batch of one allowed line used to forget the computation under way)."""
    key = f"{B}/zone/central/plan"
    block = _cache_block(EAST, "zone-east", key, {"Reply", "Put", "Delete"})
    refused = _cached(WEST, "Put (ingress)", f"{B}/plant/state", allowed=False)
    c = DenialCounter()
    for read in ([refused, block[0]], block[1:2], block[2:]):
        assert c.feed_chunk("".join(read).encode()) == b""
    assert c.counts == {f"zid {WEST}": {f"Put (ingress) {B}/plant/state": 1}}


DATA = Path(__file__).parent / "data"


def _brute_force(lines: list[str]) -> dict[str, dict[str, int]]:
    """The refusals in a whole log, worked out with the whole log in view (not the counter's running
    state): after ``caching permissions`` the next nine lines of the target on that thread are the
    cache's; every other ``is unauthorized to`` line is a refused message, its subject the certificate
    its zid presented anywhere in the log; a TLS accept error is a refused handshake."""
    sep = f" {TARGET}: "
    names = dict(re.findall(r": ([0-9a-f]+) on \S*?CertCommonName\(([^)]*)\)", "".join(lines)))
    counts: dict[str, dict[str, int]] = {}
    in_cache: dict[str, int] = {}  # thread -> lines of its cache computation still to come
    for ln in lines:
        if "zenoh_link_tls::unicast: " in ln and ln.rstrip().endswith(
            "Hint: increase the system open file limit."
        ):
            reason = (
                ln.split("zenoh_link_tls::unicast: ", 1)[1]
                .rstrip()
                .removesuffix(". Hint: increase the system open file limit.")
            )
            per = counts.setdefault("TLS handshake", {})
            per[reason] = per.get(reason, 0) + 1
            continue
        if sep not in ln:
            continue
        head, msg = ln.rstrip("\n").split(sep, 1)
        thread = head.split()[-1]
        if "caching permissions for" in msg:
            in_cache[thread] = 9
            continue
        if in_cache.get(thread, 0) > 0:
            in_cache[thread] -= 1
            continue
        m = re.fullmatch(
            r"(?:Using cached result: )?([0-9a-f]+)(?: on \S+)? is unauthorized to (.+) on (\S+)", msg
        )
        if m is not None:
            per = counts.setdefault(names.get(m[1], f"zid {m[1]}"), {})
            per[f"{m[2]} {m[3]}"] = per.get(f"{m[2]} {m[3]}", 0) + 1
    return counts


@pytest.mark.parametrize(
    "name", ["acl-plant-flood.log.xz", "acl-plant-flood-cached.log.xz", "acl-router.log.xz"]
)
def test_recorded_logs_of_an_attack_are_counted_exactly(name: str) -> None:
    """What a plant and the router of ``tests/integration/test_attacks.py`` read from their pipes
    (``ZONEMPC_ACL_RAW``, a run beside four busy loops; 15,000 lines at the plant; ``-cached``: since
    the plant declares each zone's command key, the flood's refusals are cached verdicts, which name
    only a zid), replayed in reads
    cut anywhere, mid-line too, as ``Audit`` cuts them: the counts of the brute force, which holds the
    flood (5,000 commands for north, sent with BLOCK: ground truth), west's token for east and its
    forged scenario queryable (once each); no line of the target passed on."""
    raw = lzma.decompress((DATA / name).read_bytes())
    lines = raw.decode().splitlines(keepends=True)
    want = _brute_force(lines)
    root = f"{B}"
    west = want["zone-west"]
    assert west[f"Declare Queryable (ingress) {root}/scenario"] == 1
    assert west[f"Liveliness Token (ingress) {root}/alive/zone/east"] == 1
    if "plant" in name:
        assert west[f"Put (ingress) {root}/zone/north/command"] == 5000
        assert set(want) == {"zone-west"}
    else:
        assert sum(want["TLS handshake"].values()) >= 3
    rng = np.random.default_rng(7)
    for cuts in ("small reads", "large reads"):
        c = DenialCounter()
        passed, tail, i = b"", b"", 0
        while i < len(raw):
            n = int(rng.integers(1, 4000) if cuts == "small reads" else rng.integers(1, 200_000))
            buf = tail + raw[i : i + n]
            i += n
            cut = buf.rfind(b"\n") + 1
            whole, tail = buf[:cut], buf[cut:]
            if whole:
                passed += c.feed_chunk(whole)
        assert tail == b""
        assert c.counts == want, cuts
        assert TARGET.encode() not in passed


def test_a_flood_right_after_a_cache_computation_of_its_key_is_counted() -> None:
    """Refused messages on a key whose computation just reached their kind, on the same thread and with
    the same certificate: a kind of the computation repeats only with another subject, so the flood is
    counted (it used to be taken for the computation, line after line, until another line came)."""
    key = f"{B}/zone/north/command"
    block = _cache_block(WEST, "zone-west", key, {"Reply", "Put", "Delete"})
    flood = [_action(WEST, "zone-west", "Put (ingress)", key, allowed=False)] * 100
    for cut in (2, 3, 4):  # the block cut short after Query, Reply or Put: then the flood
        c = DenialCounter()
        for ln in [*block[:cut], *flood]:
            c.feed(ln)
        # after Reply, the first Put could be the computation's next kind: at most that one is not counted
        assert c.counts["zone-west"][f"Put (ingress) {key}"] == (99 if cut == 3 else 100), cut
    # a computation on a link with two subjects: each kind twice, the first refused, none counted
    c = DenialCounter()
    lines = [_line(f"ACL (ingress): caching permissions for `{key}` ...")]
    for k in ("Query", "Reply", "Put"):
        lines.append(_action(WEST, "zone-west", f"{k} (ingress)", key, allowed=False))
        lines.append(_action(WEST, "other", f"{k} (ingress)", key, allowed=True))
    for ln in lines:
        c.feed(ln)
    assert c.counts == {}
