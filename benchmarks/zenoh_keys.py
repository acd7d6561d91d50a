"""Two Zenoh costs that grow with a campus (printed, never asserted): routing on undeclared keys, and
express puts in bursts. Two Python processes, peers over loopback TCP, zenoh-python as installed.

1. **Routes.** A receiver subscribes to ``b/zone/*/command`` (as the plant does) among ``--keys``
   other key expressions (exact subscribers to ``b/zone/<z>/plan``, as a building's zone hosts
   declare them); a sender publishes on ``--keys`` command keys. Zenoh caches a route per key it
   knows (declared by someone); a sample on a key nobody declared is matched against every key
   expression it knows, each time. Variants: ``undeclared``, ``declared`` (the receiver declares
   every command key with ``declare_keyexpr``), ``exact`` (one exact subscriber per key instead of
   the wildcard; ``plant_sim.node`` keeps the wildcard and adds an exact subscriber without a
   callback on each key, ``Bus.subscribe(exact=...)``: the same effect). Printed: the receiver's CPU
   per message.
2. **Bursts.** The sender publishes bursts of ``--keys`` puts on declared publishers, ``express``
   (each put its own write) or batched (``express=False``: what a zone host does). Printed: the
   sender's CPU per put, the receiver's per message, and the round trip of a message alone.

CPU is process CPU (every thread). The machine is shared: compare the variants of one run.

    python benchmarks/zenoh_keys.py [--keys 1000] [--rounds 20]
"""

from __future__ import annotations

import argparse
import json
import queue
import subprocess
import sys
import threading
import time

import zenoh

from building.transport.bus import free_tcp_port

PAYLOAD = b"x" * 150  # about a Command's size


def _cfg(listen: list[str], connect: list[str]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(connect))
    return c


def _wait_token(s: zenoh.Session, key: str, timeout_s: float = 30.0) -> None:
    ev = threading.Event()
    sub = s.liveliness().declare_subscriber(key, lambda _: ev.set(), history=True)
    if not ev.wait(timeout_s):
        raise SystemExit(f"no token {key} after {timeout_s:g} s")
    sub.undeclare()  # type: ignore[no-untyped-call]


def receiver(port: int, variant: str, n_keys: int, total: int) -> None:
    """Count ``total`` samples; print the CPU per sample from the first to the last (JSON)."""
    with zenoh.open(_cfg([f"tcp/127.0.0.1:{port}"], [])) as s:
        got = [0]
        done = threading.Event()
        t: dict[str, float] = {}

        def on_sample(_: zenoh.Sample) -> None:
            got[0] += 1
            if got[0] == 1:
                t["c0"] = time.process_time()
            if got[0] == total:
                t["c1"] = time.process_time()
                done.set()

        cb = zenoh.handlers.Callback(on_sample, indirect=False)
        keep: list[object] = []
        if variant == "exact":
            keep += [s.declare_subscriber(f"b/zone/z{i}/command", cb) for i in range(n_keys)]
        else:
            keep.append(s.declare_subscriber("b/zone/*/command", cb))
        if variant in ("declared", "burst"):
            keep += [s.declare_keyexpr(f"b/zone/z{i}/command") for i in range(n_keys)]
        keep += [s.declare_subscriber(f"b/zone/z{i}/plan", lambda _: None) for i in range(n_keys)]
        # the round trip: echo "ping" on "pong"
        pong = s.declare_publisher("pong", congestion_control=zenoh.CongestionControl.BLOCK)
        keep.append(
            s.declare_subscriber("ping", zenoh.handlers.Callback(lambda m: pong.put(m.payload.to_bytes())))
        )
        ready = s.liveliness().declare_token("b/alive/receiver")
        ok = done.wait(300.0)
        n = got[0] - 1
        us = 1e6 * (t.get("c1", time.process_time()) - t.get("c0", 0.0)) / max(n, 1)
        print(json.dumps({"received": got[0], "complete": ok, "us_per_msg": us}), flush=True)
        finished = s.liveliness().declare_token("b/alive/receiver-done")
        time.sleep(1.0)  # the sender sees the token, then both close
        del ready, finished, keep


def _rtt(s: zenoh.Session, express: bool, n: int = 500) -> float:
    q: queue.SimpleQueue[int] = queue.SimpleQueue()
    sub = s.declare_subscriber("pong", zenoh.handlers.Callback(lambda _: q.put(1), indirect=False))
    ping = s.declare_publisher("ping", congestion_control=zenoh.CongestionControl.BLOCK, express=express)
    time.sleep(0.2)
    rt = []
    for _ in range(n):
        t0 = time.perf_counter()
        ping.put(b"x" * 100)
        q.get(timeout=5.0)
        rt.append(time.perf_counter() - t0)
    sub.undeclare()  # type: ignore[no-untyped-call]
    ping.undeclare()  # type: ignore[no-untyped-call]
    rt.sort()
    return 1e6 * rt[n // 2]


def run(variant: str, n_keys: int, rounds: int, express: bool = True) -> dict[str, float]:
    port = free_tcp_port()
    total = n_keys * rounds
    rx = subprocess.Popen(
        [sys.executable, __file__, "--receiver", variant, str(port), str(n_keys), str(total)],
        stdout=subprocess.PIPE,
        text=True,
    )
    out: dict[str, float] = {}
    try:
        time.sleep(0.5)
        with zenoh.open(_cfg([], [f"tcp/127.0.0.1:{port}"])) as s:
            block = zenoh.CongestionControl.BLOCK
            pubs = [
                s.declare_publisher(f"b/zone/z{i}/command", congestion_control=block, express=express)
                for i in range(n_keys)
            ]
            _wait_token(s, "b/alive/receiver")
            time.sleep(1.0)  # the receiver's subscribers reach this session
            if variant == "burst":
                out["rtt_us"] = _rtt(s, express)
            cpu = 0.0
            for _ in range(rounds):
                c0 = time.process_time()
                for p in pubs:
                    p.put(PAYLOAD)
                cpu += time.process_time() - c0
                time.sleep(0.02)
            out["send_us_per_put"] = 1e6 * cpu / total
            _wait_token(s, "b/alive/receiver-done", timeout_s=300.0)
        line = rx.communicate(timeout=60)[0].strip().splitlines()[-1]
        got = json.loads(line)
        out["recv_us_per_msg"] = got["us_per_msg"]
        out["received"] = got["received"]
    finally:
        if rx.poll() is None:
            rx.kill()
            rx.wait()
    return out


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--receiver":
        receiver(int(sys.argv[3]), sys.argv[2], int(sys.argv[4]), int(sys.argv[5]))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keys", type=int, default=1000, help="command keys (zones), default 1000")
    ap.add_argument("--rounds", type=int, default=20, help="bursts of --keys puts, default 20")
    args = ap.parse_args()
    n, r = args.keys, args.rounds
    print(f"routes: a wildcard subscriber among {n} other key expressions, {n} keys x {r} rounds")
    for v in ("undeclared", "declared", "exact"):
        o = run(v, n, r)
        print(
            f"  {v:10s} receiver {o['recv_us_per_msg']:7.1f} us/msg  ({o['received']:.0f} received)",
            flush=True,
        )
    print(f"bursts of {n} puts on declared keys, {r} rounds")
    for express in (True, False):
        o = run("burst", n, r, express=express)
        print(
            f"  {'express' if express else 'batched':10s} sender {o['send_us_per_put']:6.1f} us/put,"
            f" receiver {o['recv_us_per_msg']:6.1f} us/msg, lone round trip {o['rtt_us']:.0f} us",
            flush=True,
        )


if __name__ == "__main__":
    main()
