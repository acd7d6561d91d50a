"""A fuzz of 10,000 messages against an insecure ``zonempc run`` (``--insecure``: anyone on loopback may
publish): a peer of the mesh answers the plant's States with random bytes, truncated messages and
well-formed ones with absurd values (k = 10^6, 1e308, -1e308, NaN, inf, other runs, other zones' names)
on every key the nodes listen to, and floods the queryables. Every process finishes cleanly (0 crashes),
stays under its memory bound, every applied Tu is within its zone's limits, and the plant's books
balance: every command it received was used for a step or rejected and counted."""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from building.scenario import builtin_text, parse_scenario
from building.transport.bus import make_config, open_session
from building.wire import keys
from building.wire.messages import SCHEMA_VERSION, State
from orchestrator.launch import stop_group
from plant_sim.lockstep import CLIP_TOL_C
from plant_sim.timeseries import read_csv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

B = "fuzz"
TOTAL = 10_000
RSS_BOUND_MB = 250.0  # every node (a zone process is 75-95 MB, docs/performance.md)


class Fuzzer:
    """Sends TOTAL messages from a thread of its own as soon as the first State is seen, each built
    on the newest State's run and step (the subscriber's callback only records it)."""

    def __init__(self, session: zenoh.Session, zones: tuple[str, ...]) -> None:
        self.s = session
        self.zones = zones
        self.rng = np.random.default_rng(14)
        self.sent = 0
        self.commands = 0
        self.queries = 0
        self.newest: State | None = None
        self.first = threading.Event()
        self.stop = threading.Event()
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.sub = session.declare_subscriber(keys.plant_state(B), self.on_state)
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def _pub(self, key: str) -> zenoh.Publisher:
        if key not in self.pubs:
            # DROP: a put never blocks (with BLOCK, a put to a node that is exiting stalled)
            self.pubs[key] = self.s.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        return self.pubs[key]

    def on_state(self, sample: zenoh.Sample) -> None:
        try:
            st = State.from_bytes(sample.payload.to_bytes())
        except ValueError:
            return
        if st.t_s == st.k * 500.0:  # the plant's (ours say t_s = 0)
            self.newest = st
            self.first.set()

    def run(self) -> None:
        rng = self.rng
        absurd = [1e308, -1e308, math.nan, math.inf, 1e6, -273.15]
        while not self.first.wait(0.1):
            if self.stop.is_set():
                return
        while self.sent < TOTAL and not self.stop.is_set():
            st = self.newest
            assert st is not None
            z = self.zones[int(rng.integers(len(self.zones)))]
            run = [st.run, st.run + 1, 0][int(rng.integers(3))]
            k = [st.k, st.k + 1, 10**6][int(rng.integers(3))]
            bad = absurd[int(rng.integers(len(absurd)))]
            kind = int(rng.integers(5))
            if kind == 0:
                key = keys.zone_command(B, z)
                other = z if rng.random() < 0.7 else self.zones[int(rng.integers(len(self.zones)))]
                data = msgpack.packb([f"command/{SCHEMA_VERSION}", run, other, k, bad, bad, "gpc", 0,
                                      "skipped", 15.0, 35.0, 0, 0, 0.0])  # fmt: skip
            elif kind == 1:
                key = keys.zone_plan(B, z)
                data = msgpack.packb([f"plan/{SCHEMA_VERSION}", run, z, k, bad, [bad] * 20])
            elif kind == 2:
                key = keys.plant_state(B)
                # every temperature absurd: a State a zone would take on is an attack, not a fuzz
                # (test_attacks.py: refused in secure mode; insecure, anyone may speak for the plant)
                t = [absurd[int(rng.integers(len(absurd)))] for _ in self.zones]
                data = msgpack.packb(
                    [f"state/{SCHEMA_VERSION}", run, k, 0.0, list(self.zones), t, [bad] * 20]
                )
            elif kind == 3:
                key = [keys.plant_state(B), keys.zone_command(B, z), keys.zone_plan(B, z)][
                    int(rng.integers(3))
                ]
                data = rng.bytes(int(rng.integers(0, 120)))
            else:
                sel = (
                    keys.history_selector(B, int(rng.integers(0, 10**6)))
                    if rng.random() < 0.5
                    else keys.scenario(B)
                )
                self.s.get(sel, zenoh.handlers.Callback(lambda r: None), timeout=0.5)
                self.queries += 1
                self.sent += 1
                continue
            if rng.random() < 0.05:
                data = data[: int(rng.integers(len(data) + 1))]
            self._pub(key).put(data)
            self.sent += 1
            if "command" in key:
                self.commands += 1
            if self.sent % 50 == 0:
                time.sleep(0.002)  # spread over the run's first steps rather than all in one


def test_fuzz_of_ten_thousand_messages_against_an_insecure_run(tmp_path: Path) -> None:
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {4 * 86400.0:.1f}", builtin_text("paper-six-offices")
    )
    scn_file = tmp_path / "four-days.toml"
    scn_file.write_text(text)
    scn = parse_scenario(text, str(scn_file))
    out = tmp_path / "out"
    log = tmp_path / "run.log"
    argv = [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--out", str(out), "--building", B]
    # paced (50 ms a step: the 691 steps take 35 s at least), so that the fuzzer's 10,000 messages go out
    # during the run also on a loaded machine (unpaced, the run once ended after 7,323 of them)
    argv += ["--insecure", "--no-report", "--deadline-s", "0.5", "--realtime", "--speed", "10000"]
    with log.open("wb") as fh:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        t_end = time.monotonic() + 30
        while not (out / "run.json").is_file() and time.monotonic() < t_end:
            time.sleep(0.02)
        ep = json.loads((out / "run.json").read_text())["endpoint"]
        with open_session(make_config(mode="peer", connect=[ep], listen=["tcp/127.0.0.1:0"])) as s:
            fz = Fuzzer(s, scn.zone_names)
            rc = p.wait(timeout=150)
            fz.stop.set()
            fz.thread.join(timeout=10)
            sent, commands = fz.sent, fz.commands
        assert rc == 0, log.read_text()[-3000:]
    finally:
        stop_group(p, first=signal.SIGINT, grace_s=5.0)
    assert sent == TOTAL, f"only {sent} messages went out during the run"
    plant = json.loads((out / "plant.json").read_text())
    zones = {z: json.loads((out / "logs" / f"zone-{z}.json").read_text()) for z in scn.zone_names}
    assert plant["steps_done"] == scn.n_steps
    for who, st in [("plant", plant), *zones.items()]:
        assert st["peak_rss_mb"] < RSS_BOUND_MB, who
    _, _, _, num, _ = read_csv(out / "timeseries.csv")
    lo = np.array([z.controller.t_supply_min_c for z in scn.zones])
    hi = np.array([z.controller.t_supply_max_c for z in scn.zones])
    assert np.all(num["t_supply_c"] >= lo - CLIP_TOL_C)
    assert np.all(num["t_supply_c"] <= hi + CLIP_TOL_C)
    assert np.isfinite(num["t_room_c"]).all()
    drops = dict(plant["drops"])
    drops.pop("query flood", None)
    used = scn.n_steps * len(scn.zone_names) - sum(plant["failsafe_steps"].values())
    assert plant["messages_in"] == used + sum(drops.values())  # every command used or rejected
    assert plant["messages_in"] >= used + 1
    assert sum(plant["rejected_messages"].values()) <= sum(drops.values())
    assert plant["queries"] >= 1
    assert commands > 0
    for z, st in zones.items():
        assert sum(st["drops"].values()) > 0, z
    assert "Traceback" not in "".join(f.read_text() for f in (out / "logs").glob("*.log"))
