"""The floor of the distributed lockstep: the same Zenoh exchange as the real nodes, no math.

One plant process and six zone processes (the default building's star: ``central`` is the
neighbour of the five others) run the lockstep of docs/protocol.md with pre-encoded payloads of the
real sizes (State 346 B, Plan 248 B, Command 200 B), the real key expressions and QoS (BLOCK,
express; commands REAL_TIME), liveliness tokens, but no decoding, validation or control. Only the
step index (8 bytes at the start of each payload) is read. What is left is the cost of Zenoh, the
Python binding and the receive path, i.e. the best steps/s the nodes could reach on this machine.

Topologies (``--topo``):

``router``        a router in this process; plant and zones are peers listening on an ephemeral port
                  and connecting to it (what ``zonempc run`` does: the gossip meshes them)
``plant-router``  the plant session is the router; the zones are its clients (everything via it)
``plant-router-peers``  the plant session is the router; the zones are peers (meshed)

Receive paths (``--variant``):

``a-ind``   ``Callback(indirect=True)`` (a Python thread per subscriber) -> ``SimpleQueue`` -> main
``a``       ``Callback(indirect=False)`` (zenoh's rx thread) -> ``SimpleQueue`` -> main (the nodes now)
``b``       ``FifoChannel`` + ``recv()`` on the main thread: the plant has one wildcard subscriber
            (``zone/*/command``); a zone has one per key (state, each neighbour's plan) and receives
            them in protocol order (the key set cannot be covered by one key expression without
            pulling in every other zone's traffic)
``b-wild``  ``FifoChannel`` + ``recv()``, one subscriber per zone on ``<building>/**`` (local
            origin excluded): a single channel, at the price of receiving every plan and command
``c``       ``Callback(indirect=False)`` doing the step inside the callback (publish from zenoh's
            rx thread; only ``put``, never a blocking query), the main thread only waits

``--runtime node`` (the default) runs the plant and zones with the nodes' ``ZENOH_RUNTIME`` (every
Zenoh pool on one worker thread, ``building.transport.bus.NODE_RUNTIME``), ``--runtime default`` with Zenoh's
own pools. The nodes use variant ``c`` with the one-worker runtime: 2,300-2,900 steps/s here against
about 1,150 with Zenoh's pools and 900-1,400 for the queue-based paths (2 cores).

Usage: ``python benchmarks/zenoh_lockstep_floor.py [--steps 3000] [--variant a b c] [--topo router]
[--runtime node]`` (defaults: every variant, every topology). Prints steps/s, CPU and context switches
per step.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import resource
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import contextlib

import zenoh

from building.transport import bus

B = "floor"
ZONES = ("central", "west", "east", "north", "above", "below")
NEIGHBOURS = {"central": ZONES[1:], **{z: ("central",) for z in ZONES[1:]}}
SIZES = {"state": 346, "plan": 248, "cmd": 200}
VARIANTS = ("a-ind", "a", "b", "b-wild", "c")
TOPOS = ("router", "plant-router", "plant-router-peers")
K = struct.Struct("<q")
STATE_KEY = f"zonempc/{B}/plant/state"


def plan_key(z: str) -> str:
    return f"zonempc/{B}/zone/{z}/plan"


def cmd_key(z: str) -> str:
    return f"zonempc/{B}/zone/{z}/command"


def payload(kind: str, k: int) -> bytes:
    return K.pack(k) + b"\x00" * (SIZES[kind] - K.size)


def step_of(sample: zenoh.Sample) -> int:
    return K.unpack_from(sample.payload.to_bytes())[0]


def usage() -> tuple[float, int]:
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime, ru.ru_nvcsw + ru.ru_nivcsw


class Meter:
    """CPU and context switches between step ``k0`` and step ``k1`` (both known to every node)."""

    def __init__(self, k0: int, k1: int) -> None:
        self.k0, self.k1 = k0, k1
        self.a: tuple[float, int, float] | None = None
        self.res: dict[str, float] = {}

    def at(self, k: int) -> None:
        if k == self.k0:
            self.a = (*usage(), time.perf_counter())
        elif k == self.k1 and self.a is not None:
            cpu, cs = usage()
            n = self.k1 - self.k0
            self.res = {
                "cpu_us_per_step": (cpu - self.a[0]) / n * 1e6,
                "ctx_per_step": (cs - self.a[1]) / n,
                "wall_s": time.perf_counter() - self.a[2],
                "steps": n,
            }


def pubs(s: zenoh.Session, key: str, real_time: bool = False) -> zenoh.Publisher:
    return bus.declare_pub(s, key, priority="real_time" if real_time else "data")


def sigterm() -> None:
    def h(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, h)
    signal.signal(signal.SIGINT, signal.default_int_handler)


# --------------------------------------------------------------------------------------- plant
def plant(args: argparse.Namespace) -> None:
    total = args.warmup + args.steps
    meter = Meter(args.warmup, total - 1)
    if args.topo == "router":
        cfg = bus.make_config(mode="peer", connect=[args.endpoint], listen=["tcp/127.0.0.1:0"])
    else:
        cfg = bus.make_config(mode="router", listen=[args.endpoint])
        if os.environ.get(bus.ENV_RUNTIME) == bus.NODE_RUNTIME:
            del os.environ[bus.ENV_RUNTIME]  # as the plant node: a router keeps Zenoh's pools
    with bus.open_session(cfg) as s:
        alive: set[str] = set()
        ev = threading.Event()

        def on_alive(smp: zenoh.Sample) -> None:
            (alive.add if smp.kind == zenoh.SampleKind.PUT else alive.discard)(str(smp.key_expr))
            if len(alive) >= len(ZONES):
                ev.set()

        s.liveliness().declare_subscriber(f"zonempc/{B}/alive/zone/*", on_alive, history=True)
        state_pub = pubs(s, STATE_KEY)
        v = args.variant
        all_cmds = f"zonempc/{B}/zone/*/command"
        n = len(ZONES)
        done = threading.Event()
        if v in ("a", "a-ind"):
            q: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()
            put = q.put_nowait

            def on_cmd(smp: zenoh.Sample) -> None:
                if smp.kind == zenoh.SampleKind.PUT:
                    put(("cmd", str(smp.key_expr), smp.payload.to_bytes()))

            s.declare_subscriber(all_cmds, zenoh.handlers.Callback(on_cmd, indirect=(v == "a-ind")))
        elif v in ("b", "b-wild"):
            ch = s.declare_subscriber(all_cmds, zenoh.handlers.FifoChannel(256))
        else:
            lock = threading.Lock()
            box = {"k": 0, "got": 0}

            def on_cmd_c(smp: zenoh.Sample) -> None:
                k = step_of(smp)
                with lock:
                    if k != box["k"]:
                        return
                    box["got"] += 1
                    if box["got"] < n:
                        return
                    meter.at(k)
                    if k + 1 >= total:
                        done.set()
                        return
                    box["k"], box["got"] = k + 1, 0
                state_pub.put(payload("state", k + 1))

            s.declare_subscriber(all_cmds, zenoh.handlers.Callback(on_cmd_c, indirect=False))
        token = s.liveliness().declare_token(f"zonempc/{B}/alive/plant/sim")  # noqa: F841 (keep it)
        if not ev.wait(30):
            raise SystemExit(f"zones not alive: {sorted(alive)}")
        time.sleep(1.0)  # let every declaration propagate (no deadlines in the floor)
        if v == "c":
            state_pub.put(payload("state", 0))
            while not done.wait(0.2):
                pass
        else:
            for k in range(total):
                state_pub.put(payload("state", k))
                got = 0
                while got < n:
                    if v in ("a", "a-ind"):
                        _, _, data = q.get(timeout=5.0)
                        kk = K.unpack_from(data)[0]
                    else:
                        kk = step_of(ch.recv())
                    if kk == k:
                        got += 1
                meter.at(k)
        Path(args.result).write_text(json.dumps(meter.res))


# ---------------------------------------------------------------------------------------- zone
def zone(args: argparse.Namespace) -> None:
    z = args.zone
    total = args.warmup + args.steps
    meter = Meter(args.warmup, total - 1)
    nbs = NEIGHBOURS[z]
    if args.topo == "plant-router":
        cfg = bus.make_config(mode="client", connect=[args.endpoint])
    else:
        cfg = bus.make_config(mode="peer", connect=[args.endpoint], listen=["tcp/127.0.0.1:0"])
    with bus.open_session(cfg) as s:
        s.liveliness().declare_subscriber(f"zonempc/{B}/alive/zone/*", lambda smp: None, history=True)
        s.liveliness().declare_subscriber(f"zonempc/{B}/alive/plant/*", lambda smp: None, history=True)
        plan_pub = pubs(s, plan_key(z))
        cmd_pub = pubs(s, cmd_key(z), real_time=True)
        v = args.variant
        done = threading.Event()
        if v in ("a", "a-ind"):
            q: queue.SimpleQueue[tuple[str, str, bytes]] = queue.SimpleQueue()
            put = q.put_nowait

            def make(tag: str):  # type: ignore[no-untyped-def]
                def on(smp: zenoh.Sample) -> None:
                    if smp.kind == zenoh.SampleKind.PUT:
                        put((tag, str(smp.key_expr), smp.payload.to_bytes()))

                return on

            ind = v == "a-ind"
            s.declare_subscriber(STATE_KEY, zenoh.handlers.Callback(make("state"), indirect=ind))
            for n in nbs:
                s.declare_subscriber(plan_key(n), zenoh.handlers.Callback(make("plan"), indirect=ind))
        elif v == "b":
            st_ch = s.declare_subscriber(STATE_KEY, zenoh.handlers.FifoChannel(256))
            nb_ch = [s.declare_subscriber(plan_key(n), zenoh.handlers.FifoChannel(256)) for n in nbs]
        elif v == "b-wild":
            ch = s.declare_subscriber(
                f"zonempc/{B}/**", zenoh.handlers.FifoChannel(256), allowed_origin=zenoh.Locality.REMOTE
            )
            nb_keys = {plan_key(n) for n in nbs}
        else:
            lock = threading.Lock()
            box: dict[str, int] = {"k": -1, "got": 0}
            early: dict[int, int] = {}
            need = len(nbs)

            def finish(k: int) -> None:  # under the lock
                cmd_pub.put(payload("cmd", k))
                meter.at(k)
                if k + 1 >= total:
                    done.set()

            def on_state(smp: zenoh.Sample) -> None:
                k = step_of(smp)
                with lock:
                    box["k"], box["got"] = k, early.pop(k, 0)
                    plan_pub.put(payload("plan", k))
                    if box["got"] >= need:
                        finish(k)

            def on_plan(smp: zenoh.Sample) -> None:
                k = step_of(smp)
                with lock:
                    if k != box["k"]:  # a neighbour's plan before our state
                        early[k] = early.get(k, 0) + 1
                        return
                    box["got"] += 1
                    if box["got"] == need:
                        finish(k)

            s.declare_subscriber(STATE_KEY, zenoh.handlers.Callback(on_state, indirect=False))
            for n in nbs:
                s.declare_subscriber(plan_key(n), zenoh.handlers.Callback(on_plan, indirect=False))
        token = s.liveliness().declare_token(f"zonempc/{B}/alive/zone/{z}")  # noqa: F841 (keep it)
        if v == "c":
            while not done.wait(0.2):
                pass
        else:
            early_plans: dict[int, int] = {}
            for k in range(total):
                # wait for State(k)
                if v in ("a", "a-ind"):
                    while True:
                        tag, _, data = q.get(timeout=10.0)
                        kk = K.unpack_from(data)[0]
                        if tag == "state":
                            break
                        early_plans[kk] = early_plans.get(kk, 0) + 1
                elif v == "b":
                    kk = step_of(st_ch.recv())
                else:
                    while True:
                        smp = ch.recv()
                        key = str(smp.key_expr)
                        if key == STATE_KEY:
                            kk = step_of(smp)
                            break
                        if key in nb_keys:
                            kp = step_of(smp)
                            early_plans[kp] = early_plans.get(kp, 0) + 1
                assert kk == k, (kk, k)
                plan_pub.put(payload("plan", k))
                got = early_plans.pop(k, 0)
                if v == "b":
                    for c in nb_ch:
                        while step_of(c.recv()) != k:
                            pass
                    got = len(nbs)
                while got < len(nbs):
                    if v in ("a", "a-ind"):
                        tag, _, data = q.get(timeout=10.0)
                        kp = K.unpack_from(data)[0]
                    else:
                        smp = ch.recv()
                        if str(smp.key_expr) not in nb_keys:
                            continue
                        kp = step_of(smp)
                    if kp == k:
                        got += 1
                    else:
                        early_plans[kp] = early_plans.get(kp, 0) + 1
                cmd_pub.put(payload("cmd", k))
                meter.at(k)
        Path(args.result).write_text(json.dumps(meter.res))


# -------------------------------------------------------------------------------- orchestrator
def spawn(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as f:
        return subprocess.Popen(
            argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )


def stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGINT)
    for p in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=5)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)  # the group this script started
        p.wait()


def one_run(topo: str, variant: str, steps: int, warmup: int, tmp: Path) -> dict[str, object]:
    port = bus.free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    d = tmp / f"{topo}-{variant}"
    d.mkdir(parents=True, exist_ok=True)
    common = ["--topo", topo, "--variant", variant, "--steps", str(steps), "--warmup", str(warmup)]
    common += ["--endpoint", ep]
    me = [sys.executable, str(Path(__file__).resolve())]
    router = None
    procs: list[subprocess.Popen[bytes]] = []
    try:
        if topo == "router":
            router = bus.open_session(bus.make_config(mode="router", listen=[ep]))
        procs.append(
            spawn([*me, "--role", "plant", *common, "--result", str(d / "plant.json")], d / "plant.log")
        )
        if topo != "router":
            time.sleep(0.5)  # the plant's router must listen before the clients connect
        for z in ZONES:
            argv = [*me, "--role", "zone", "--zone", z, *common, "--result", str(d / f"{z}.json")]
            procs.append(spawn(argv, d / f"zone-{z}.log"))
        t_end = time.monotonic() + 60 + steps / 100
        while procs[0].poll() is None and time.monotonic() < t_end:
            time.sleep(0.05)
        if procs[0].poll() is None:
            return {"error": "timeout"}
        for p in procs[1:]:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        res: dict[str, object] = {}
        try:
            res["plant"] = json.loads((d / "plant.json").read_text())
            res["zones"] = {z: json.loads((d / f"{z}.json").read_text()) for z in ZONES}
        except (OSError, ValueError) as exc:
            tail = (d / "plant.log").read_text(errors="replace")[-800:]
            return {"error": f"{exc}: {tail}"}
        return res
    finally:
        stop(procs)
        if router is not None:
            router.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("orchestrator", "plant", "zone"), default="orchestrator")
    ap.add_argument("--topo", nargs="*", default=list(TOPOS))
    ap.add_argument("--variant", nargs="*", default=list(VARIANTS))
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--zone")
    ap.add_argument("--endpoint")
    ap.add_argument("--result")
    ap.add_argument(
        "--runtime",
        choices=("node", "default"),
        default="node",
        help="Zenoh threads of the plant and zones: one worker (bus.NODE_RUNTIME) or Zenoh's pools",
    )
    args = ap.parse_args()
    if args.role == "orchestrator" and args.runtime == "node":
        os.environ.setdefault(bus.ENV_RUNTIME, bus.NODE_RUNTIME)  # the children inherit it
    elif args.role == "orchestrator":
        os.environ.pop(bus.ENV_RUNTIME, None)
    if args.role != "orchestrator":
        args.topo, args.variant = args.topo[0], args.variant[0]
        sigterm()
        with contextlib.suppress(KeyboardInterrupt):
            (plant if args.role == "plant" else zone)(args)
        return
    print(
        f"{os.cpu_count()} CPUs; {args.steps} timed steps after {args.warmup} warm-up; 1 plant + 6 zones;"
        f" Zenoh runtime: {os.environ.get(bus.ENV_RUNTIME, 'default pools')}"
    )
    print(
        f"{'topology':20s} {'variant':8s} {'steps/s':>9s} {'plant CPU':>10s} {'zones CPU':>10s}"
        f" {'ctx/step':>9s}"
    )
    with tempfile.TemporaryDirectory(prefix="zonempc-floor-") as tmp:
        for topo in args.topo:
            for v in args.variant:
                for _ in range(args.repeat):
                    r = one_run(topo, v, args.steps, args.warmup, Path(tmp))
                    if "error" in r:
                        print(f"{topo:20s} {v:8s} FAILED {str(r['error'])[:300]}")
                        continue
                    p = r["plant"]
                    zs = r["zones"]
                    zcpu = sum(zz["cpu_us_per_step"] for zz in zs.values())  # type: ignore[union-attr]
                    ctx = p["ctx_per_step"] + sum(zz["ctx_per_step"] for zz in zs.values())  # type: ignore[index,union-attr]
                    print(
                        f"{topo:20s} {v:8s} {p['steps'] / p['wall_s']:9.0f} "  # type: ignore[index]
                        f"{p['cpu_us_per_step']:8.0f}us {zcpu:8.0f}us {ctx:9.1f}",  # type: ignore[index]
                        flush=True,
                    )


if __name__ == "__main__":
    main()
