"""The nodes' own work per lockstep step, warm and with the CPU caches thrashed (printed, not asserted).

The plant and the six zone nodes of the default building run in this one process with their real
callbacks, codec and logic, the Zenoh publishers replaced by an in-memory queue (no Zenoh, no other
process). Every message is delivered to its subscribers' callbacks as Zenoh would; only the time
inside the callbacks is counted. With ``--thrash-mb M`` a buffer of M MB is written before every
callback, which evicts the caches the way the other processes on a busy two-core machine do: in the
distributed run each callback starts cold, and that, not the warm cost, is what it costs there.

Usage: ``python benchmarks/node_callbacks.py [--steps 300] [--thrash-mb 0 16 64]``.
"""

from __future__ import annotations

import argparse
import collections
import re
import time
from collections.abc import Callable

import numpy as np

from building.scenario import DEFAULT_SCENARIO, builtin_text, parse_scenario
from building.transport import bus
from building.wire import keys
from plant_sim.node import PlantOptions, _Plant
from zone_controller.node import ZoneNode


class _Queue:
    """A publisher stand-in: ``put`` appends ``(key, payload)`` to the shared inbox."""

    def __init__(self, inbox: collections.deque[tuple[str, bytes]], key: str) -> None:
        self.inbox, self.key = inbox, key

    def put(self, data: bytes) -> None:
        self.inbox.append((self.key, data))


def run(steps: int, thrash_mb: float) -> dict[str, tuple[float, float]]:
    """One run; returns {callback kind: (us per call, calls per step)} and the total under "step"."""
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {steps * 500.0:.1f}", builtin_text(DEFAULT_SCENARIO)
    )
    scn = parse_scenario(text, "bench")
    b = "bench"
    inbox: collections.deque[tuple[str, bytes]] = collections.deque()
    plant = _Plant(None, scn, PlantOptions(b))  # type: ignore[arg-type]  # no session: no declare()
    plant.state_pub = _Queue(inbox, keys.plant_state(b))  # type: ignore[assignment]
    zones = {}
    for z in scn.zone_names:
        n = ZoneNode(None, scn, z, b)  # type: ignore[arg-type]
        n.plan_pub = _Queue(inbox, keys.zone_plan(b, z))  # type: ignore[assignment]
        n.cmd_pub = _Queue(inbox, keys.zone_command(b, z))  # type: ignore[assignment]
        n.tel_pub = _Queue(inbox, "telemetry")  # type: ignore[assignment]
        zones[z] = n
    for z, n in zones.items():
        for m in n.neighbours:
            n._cb_zone(keys.alive(b, "zone", m), bus.ALIVE)
        plant._cb_alive(keys.alive(b, "zone", z), bus.ALIVE)
    subs: dict[str, list[tuple[str, Callable[[str, bytes], None]]]] = collections.defaultdict(list)
    for n in zones.values():
        subs[keys.plant_state(b)].append(("zone: state", n._node.guard(n._cb_state)))
        for m in n.neighbours:
            subs[keys.zone_plan(b, m)].append(("zone: plan", n._node.guard(n._cb_plan)))
    for z in scn.zone_names:
        subs[keys.zone_command(b, z)].append(("plant: command", plant._node.guard(plant._cb_command)))
    buf = np.zeros(max(1, int(thrash_mb * 1024 * 1024 / 8)))
    spent: collections.Counter[str] = collections.Counter()
    calls: collections.Counter[str] = collections.Counter()
    plant.t_start = time.perf_counter()
    plant.cpu_start, plant.ctx_start = 0.0, 0
    with plant._node.lock:
        plant._open_step(0)
    while inbox:
        key, data = inbox.popleft()
        for kind, fn in subs.get(key, ()):
            if thrash_mb:
                buf += 1.0
            t0 = time.perf_counter()
            fn(key, data)
            spent[kind] += time.perf_counter() - t0
            calls[kind] += 1
    n_done = plant.rec.n_done
    drops = [plant.drops.total, *(n.drops.total for n in zones.values())]
    if n_done != scn.n_steps or any(drops):
        raise SystemExit(f"the exchange did not complete: {n_done} steps, drops {drops}")
    out = {k: (spent[k] / calls[k] * 1e6, calls[k] / n_done) for k in spent}
    out["step"] = (sum(spent.values()) / n_done * 1e6, 1.0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--thrash-mb", type=float, nargs="+", default=[0.0, 16.0, 64.0])
    args = ap.parse_args()
    run(50, 0.0)  # warm-up: imports, caches of validated names
    print(f"default building, {args.steps} steps; time inside the nodes' callbacks")
    print(f"{'thrash':>8}  {'zone: state':>14}  {'zone: plan':>14}  {'plant: command':>15}  {'per step':>9}")
    for mb in args.thrash_mb:
        r = run(args.steps, mb)
        cells = [f"{r[k][0]:7.1f} us x{r[k][1]:.0f}" for k in ("zone: state", "zone: plan", "plant: command")]
        print(f"{mb:6.0f} MB  {cells[0]:>14}  {cells[1]:>14}  {cells[2]:>15}  {r['step'][0]:6.0f} us")


if __name__ == "__main__":
    main()
