"""The nodes' own work per lockstep step, warm and with the CPU caches thrashed (printed, not asserted).

The plant and the six zone nodes of the default building run in this one process: their real state
machines (``PlantNode``, ``ZoneNode``), codec and logic, on the in-memory bus
(``building.transport.memory``: no Zenoh, no other process). Every message is delivered to its
subscribers' callbacks as Zenoh would; only the time inside the callbacks is counted. With
``--thrash-mb M`` a buffer of M MB is written before every callback, which evicts the caches the way
the other processes on a busy two-core machine do: in the distributed run each callback starts cold,
and that, not the warm cost, is what it costs there.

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
from building.transport.memory import MemoryBus, MemoryNetwork
from plant_sim.node import PlantNode, PlantOptions
from zone_controller.node import ZoneNode

_KINDS = {"state": "zone: state", "plan": "zone: plan", "command": "plant: command"}


class _TimedBus(MemoryBus):
    """A memory bus whose subscriber callbacks are timed (by the last chunk of their key)."""

    def __init__(self, net: MemoryNetwork, name: str, meter: _Meter) -> None:
        super().__init__(net, name)
        self.meter = meter

    def subscribe(self, key: str, fn: Callable[[str, bytes], None], *, main: bool = False, exact=()):  # type: ignore[no-untyped-def]
        return super().subscribe(key, self.meter.timed(_KINDS[key.rsplit("/", 1)[1]], fn), main=main)


class _Meter:
    def __init__(self, thrash_mb: float) -> None:
        self.thrash_mb = thrash_mb
        self.buf = np.zeros(max(1, int(thrash_mb * 1024 * 1024 / 8)))
        self.spent: collections.defaultdict[str, float] = collections.defaultdict(float)
        self.calls: collections.Counter[str] = collections.Counter()

    def timed(self, kind: str, fn: Callable[[str, bytes], None]) -> Callable[[str, bytes], None]:
        def run(key: str, payload: bytes) -> None:
            if self.thrash_mb:
                self.buf += 1.0
            t0 = time.perf_counter()
            fn(key, payload)
            self.spent[kind] += time.perf_counter() - t0
            self.calls[kind] += 1

        return run


def run(steps: int, thrash_mb: float) -> dict[str, tuple[float, float]]:
    """One run; returns {callback kind: (us per call, calls per step)} and the total under "step"."""
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {steps * 500.0:.1f}", builtin_text(DEFAULT_SCENARIO)
    )
    scn = parse_scenario(text, "bench")
    b = "bench"
    net = MemoryNetwork()
    meter = _Meter(thrash_mb)
    zones = [ZoneNode(_TimedBus(net, z, meter), scn, z, b, clock=net.clock) for z in scn.zone_names]
    plant = PlantNode(_TimedBus(net, "plant", meter), scn, PlantOptions(b), clock=net.clock)
    nodes: list[ZoneNode | PlantNode] = [*zones, plant]
    for n in nodes:
        n.declare()
        n.announce()
    net.pump()  # the tokens
    plant.start()
    net.pump()
    n_done = plant.rec.n_done
    drops = [plant.drops.total, *(n.drops.total for n in zones)]
    if n_done != scn.n_steps or any(drops):
        raise SystemExit(f"the exchange did not complete: {n_done} steps, drops {drops}")
    spent, calls = meter.spent, meter.calls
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
