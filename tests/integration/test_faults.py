"""Faults during a run, with the router in the test process and real node processes:

* a zone killed with SIGKILL mid-run is marked failsafe by the plant, which goes on; the same
  command restarted resyncs from the plant's history and is back in GPC within two steps;
* malformed and foreign messages published on the project's keys during a lockstep run change
  nothing (trajectory equal to `simulate` within 1e-9) and are counted in drops.json.
"""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from integration_helpers import assert_healthy, print_logs, wait_for_state

from building.scenario import DEFAULT_SCENARIO, builtin_text, parse_scenario
from building.transport.bus import QueueItem, declare_pub, subscribe_queue, wait_for_liveliness
from building.wire import keys
from building.wire.messages import SCHEMA_VERSION, Command, MessageError, Plan, State
from orchestrator.launch import stop_group
from orchestrator.simulate import simulate
from plant_sim.timeseries import read_csv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

ZONES = ("central", "west", "east", "north", "above", "below")


def test_killed_zone_goes_failsafe_and_restarted_zone_resumes(
    spawn_node, router: zenoh.Session, endpoint: str, tmp_path: Path
) -> None:
    b = "killtest"
    out = tmp_path / "out"
    common = ["--connect", endpoint, "--building", b]
    # the lightest built-in (no shift search): a 20 ms deadline on a loaded 2-core machine is what this
    # test is tuned to (the default scenario's shift search once made a healthy zone miss it under load)
    light = "paper-six-offices"
    plant = spawn_node(
        "plant", "plant_sim", light, *common, "--out", str(out), "--realtime", "--speed", "5000"
    )  # 100 ms per step, 173 steps (50 ms saw whole-machine stalls on a loaded 2-core VM: every zone late)
    zone_args = {z: [z, light, *common, "--deadline-s", "0.02"] for z in ZONES}
    zones = {z: spawn_node(f"zone {z}", "zone_controller", *zone_args[z]) for z in ZONES}
    wait_for_liveliness(router, keys.all_alive(b), 7, timeout_s=30)
    k_kill = wait_for_state(router, b, 20, timeout_s=30)
    stop_group(zones["west"].proc, first=signal.SIGKILL, grace_s=1.0)
    wait_for_state(router, b, k_kill + 3, timeout_s=10)  # a few steps without west
    west2 = spawn_node("zone west restarted", "zone_controller", *zone_args["west"])
    rc = plant.proc.wait(timeout=60)
    assert rc == 0
    assert west2.proc.poll() is None, "the restarted zone died"

    _, _, _, num, txt = read_csv(out / "timeseries.csv")
    wi = ZONES.index("west")
    fs = num["failsafe"][:, wi].astype(bool)
    assert_healthy(fs[: k_kill - 1], "west before the kill")
    down = k_kill - 1 + int(np.argmax(fs[k_kill - 1 :]))  # the first step held after the kill
    assert fs[down], "the plant never marked west failsafe"
    assert not fs[down:].all(), "west never came back"
    k_back = down + int(np.argmax(~fs[down:]))  # first step with a command from the restarted zone
    assert k_back - down >= 3, (down, k_back)  # held while it was gone
    assert k_back < len(fs) - 5, "west came back too late to tell"
    assert_healthy(fs[k_back:], "west restarted")
    for k in range(k_back, len(fs)):
        if not fs[k]:
            assert txt["mode"][k][wi].startswith("gpc"), (k, txt["mode"][k][wi])
    for j, z in enumerate(ZONES):  # everyone else went on
        if z != "west":
            assert_healthy(num["failsafe"][:, j], z)
    assert "resynced from the plant's history" in west2.log_path.read_text()


def _junk(b: str, k: int, run: int) -> list[tuple[str, bytes]]:
    """Malformed and foreign payloads for step k of run ``run``, with the key each is published on."""
    rng = np.random.default_rng(k)
    zones = list(ZONES)
    st = State(run=run, k=k, t_s=0.0, zones=tuple(zones), t_room_c=(21.0,) * 6, t_out_forecast_c=(5.0,) * 20)
    doc = msgpack.unpackb(st.to_bytes())  # [tag, run, k, t_s, zones, t_room_c, t_out_forecast_c]
    nan_state = [*doc[:5], [float("nan")] * 6, doc[6]]
    # five names, six temperatures: malformed. (Five and five would be a well-formed State for the
    # zones whose neighbours it names, a forgery that wins whenever it overtakes the real one: CI saw
    # four zones take it at step 33. Forgeries are issue 14's, refused in secure mode.)
    short_state = [*doc[:4], zones[:5], [21.0] * 6, doc[6]]
    other_zones = [*doc[:4], ["a", "b", "c", "d", "e", "f"], *doc[5:]]
    plan = Plan(run=run, zone="west", k=k, t_room_c=21.0, t_pred_c=(21.0,) * 20)
    pdoc = msgpack.unpackb(plan.to_bytes())  # [tag, run, zone, k, t_room_c, t_pred_c]
    plan19 = [*pdoc[:5], [21.0] * 19]
    cmd = Command(run, "west", k, 35.0, 35.0, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0)
    cdoc = msgpack.unpackb(cmd.to_bytes())  # [tag, run, zone, k, t_supply_c, ...]
    nan_cmd = [*cdoc[:2], "central", cdoc[3], float("nan"), *cdoc[5:]]
    v99 = [99, *cdoc[1:]]
    pk = msgpack.packb
    return [
        (keys.plant_state(b), rng.bytes(40)),
        (keys.plant_state(b), pk([SCHEMA_VERSION + 1, *doc[1:]])),
        (keys.plant_state(b), pk({"v": SCHEMA_VERSION, "type": "state"})),  # the old map envelope
        (keys.plant_state(b), pk(nan_state)),
        (keys.plant_state(b), pk(short_state)),
        (keys.plant_state(b), pk(other_zones)),
        (keys.zone_plan(b, "central"), rng.bytes(17)),
        (keys.zone_plan(b, "central"), pk(plan19)),
        (keys.zone_plan(b, "east"), plan.to_bytes()),  # west's plan on east's key: foreign
        (keys.zone_plan(b, "central"), pk([f"command/{SCHEMA_VERSION}", *pdoc[1:]])),
        (keys.zone_command(b, "east"), cmd.to_bytes()),  # west's command on east's key: foreign
        (keys.zone_command(b, "central"), pk(nan_cmd)),
        (keys.zone_command(b, "central"), pk(v99)),
        (keys.zone_command(b, "north"), rng.bytes(64)),
        (keys.zone_command(b, "north"), b""),
    ]


def test_malformed_and_foreign_messages_change_nothing(
    router: zenoh.Session, endpoint: str, tmp_path: Path
) -> None:
    b = "junktest"
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", "duration_s = 172800.0", builtin_text(DEFAULT_SCENARIO)
    )  # 2 days
    scn_file = tmp_path / "two-days.toml"
    scn_file.write_text(text)
    out = tmp_path / "out"
    log = tmp_path / "orchestrator.log"
    states: queue.Queue[QueueItem] = queue.Queue()
    subscribe_queue(router, keys.plant_state(b), states, "state")
    pubs: dict[str, zenoh.Publisher] = {}
    argv = [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--out", str(out)]
    argv += ["--connect", endpoint, "--building", b, "--insecure"]
    with log.open("wb") as fh:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    sent = 0
    try:
        while p.poll() is None:  # inject a batch after every State, for the whole run
            try:
                _, _, payload = states.get(timeout=0.2)
            except queue.Empty:
                continue
            try:  # our own junk comes back on this subscriber too
                st = State.from_bytes(payload, n_zones=len(ZONES))
            except MessageError:
                continue
            if st.zones != ZONES or st.k % 3:
                continue
            k = st.k
            for key, data in _junk(b, k, st.run):
                pub = pubs.get(key) or pubs.setdefault(key, declare_pub(router, key))
                pub.put(data)
                sent += 1
        rc = p.wait(timeout=60)
    finally:
        stop_group(p, grace_s=2.0)
    if rc != 0:
        print_logs([log, *sorted((out / "logs").glob("*.log"))])
    assert rc == 0
    assert sent > 500

    ref = simulate(parse_scenario(text, "two-days")).recorder
    _, _, _, num, txt = read_csv(out / "timeseries.csv")
    for f in ("t_room_c", "t_supply_c", "v"):
        np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    assert txt["mode"] == ref.text["mode"]
    assert not num["failsafe"].any()

    drops = json.loads((out / "drops.json").read_text())
    plant, zones = drops["plant"], drops["zones"]
    assert plant.get("bad command", 0) > 0
    assert plant.get("foreign", 0) > 0
    for z in ZONES:
        assert zones[z].get("bad state", 0) > 0, (z, zones[z])
        assert zones[z].get("foreign", 0) > 0, (z, zones[z])
    assert zones["west"].get("bad plan", 0) > 0  # west listens to central's plan
    assert zones["central"].get("foreign", 0) > 0


def test_zones_serve_a_second_plant_run_from_scratch(
    spawn_node, router: zenoh.Session, endpoint: str, tmp_path: Path
) -> None:
    """The zones keep running after a plant run ends; a second plant run resets them (the main
    thread's reset path) and gives the same trajectory as the first, equal to ``simulate``."""
    b = "tworuns"
    common = ["--connect", endpoint, "--building", b]
    zones = {z: spawn_node(f"zone {z}", "zone_controller", z, DEFAULT_SCENARIO, *common) for z in ZONES}
    outs = []
    for run in range(2):
        out = tmp_path / f"out{run}"
        plant = spawn_node(f"plant {run}", "plant_sim", DEFAULT_SCENARIO, *common, "--out", str(out))
        if run == 0:
            wait_for_liveliness(router, keys.all_alive(b), 7, timeout_s=30)
        assert plant.proc.wait(timeout=60) == 0
        outs.append(out)
    assert all(z.proc.poll() is None for z in zones.values()), "a zone died between the runs"
    ref = simulate(parse_scenario(builtin_text(DEFAULT_SCENARIO), "test")).recorder
    runs = [read_csv(o / "timeseries.csv")[3] for o in outs]
    for f in ("t_room_c", "t_supply_c"):
        np.testing.assert_allclose(runs[1][f], runs[0][f], rtol=0, atol=1e-9, err_msg=f)
        np.testing.assert_allclose(runs[1][f], ref.num[f][: len(runs[1][f])], rtol=0, atol=1e-9, err_msg=f)
    assert len(runs[1]["t_room_c"]) == ref.n_done
    for z in ZONES:
        assert "resetting" in zones[z].log_path.read_text(), z
