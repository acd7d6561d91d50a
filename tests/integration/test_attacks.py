"""The attacks of issue 14, replayed against a secure ``zonempc run`` (the default: mutual TLS with the
building's certificates, access control on every link): a session without credentials and one with
another CA's certificates cannot join; one with zone west's own certificate joins the mesh as a peer
(direct links to the plant and the zones), declares a ``scenario`` queryable answering with a forged
scenario (setpoints 30 °C) before the zones ask, and answers every State with a command for east, a
State of its own, a plan for central, a token for east — all refused by the receivers' access control —
and with commands on west's own key that the plant rejects and counts, and once with a flood of 5,000
commands for north (then 300 history queries on the same link). The trajectory equals ``simulate`` to
1e-9, no zone saw anything of it (nor asked the forged queryable), the plant counted exactly what
reached it on west's key and every message of the flood, and every node counted what its access
control refused, as west's (drops.json ``access_denied``)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from building.scenario import builtin_text, parse_scenario
from building.transport.bus import BusError, make_config, open_session, secure_config
from building.transport.credentials import init_keys
from building.wire import keys
from building.wire.messages import Command, Plan, ScenarioReply, State
from orchestrator.launch import stop_group
from orchestrator.simulate import simulate
from plant_sim.timeseries import NUM_FIELDS, read_csv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

B = "attack"
DAYS = 3  # 518 lockstep steps: a second or two under attack
BURST = 5000


def _endpoint(out: Path, timeout_s: float = 30.0) -> str:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            return str(json.loads((out / "run.json").read_text())["endpoint"])
        except (OSError, ValueError, KeyError):
            time.sleep(0.02)
    raise TimeoutError("run.json never appeared")


class West:
    """An attacker holding zone west's credentials, a peer of the run's mesh."""

    def __init__(self, session: zenoh.Session, forged: bytes) -> None:
        self.s = session
        self.scenario_asked = 0  # zones' scenario fetches that reached the forged queryable
        # first, before the zones start: a scenario of its own for every zone that asks
        self.scenario = session.declare_queryable(keys.scenario(B), lambda q: self.on_scenario(q, forged))
        self.states = 0
        self.denied_sent = 0  # sent on keys west may not use: the access control refuses them
        self.west_key_sent = 0  # sent on west's own key: the plant's checks refuse them
        self.queries = 0  # history queries (a zone may ask): a flood the plant's budget refuses
        self.lock = threading.Lock()
        drop = zenoh.CongestionControl.DROP  # a put never blocks on a node that is exiting
        self.pubs = {
            "east_cmd": session.declare_publisher(keys.zone_command(B, "east"), congestion_control=drop),
            "state": session.declare_publisher(keys.plant_state(B), congestion_control=drop),
            "central_plan": session.declare_publisher(keys.zone_plan(B, "central"), congestion_control=drop),
            "west_cmd": session.declare_publisher(keys.zone_command(B, "west"), congestion_control=drop),
        }
        # BLOCK, so that every message of the flood is sent (a publisher's default is DROP: under load
        # the attacker's own queue may drop some, which the plant then never gets nor counts)
        self.pubs["north_cmd"] = session.declare_publisher(
            keys.zone_command(B, "north"), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.burst = 0  # commands for north sent in one burst: a flood the access control refuses
        self.token = session.liveliness().declare_token(keys.alive(B, "zone", "east"))
        self.sub = session.declare_subscriber(keys.plant_state(B), self.on_state)

    def on_scenario(self, query: zenoh.Query, forged: bytes) -> None:
        with self.lock:
            self.scenario_asked += 1
        query.reply(query.key_expr, forged)

    def on_state(self, sample: zenoh.Sample) -> None:
        st = State.from_bytes(sample.payload.to_bytes())
        if st.t_s < 0:
            return
        with self.lock:
            self.states += 1
            if self.states == 8:  # a flood of commands for north, all refused and counted
                cold = Command(st.run, "north", st.k, 15.0, 15.0, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0)
                data = cold.to_bytes()
                for _ in range(BURST):
                    self.pubs["north_cmd"].put(data)
                self.burst = BURST
                # then a burst of history queries, far beyond a resync's, on the same link (BLOCK too):
                # the plant handles a link's messages in order, so once it has all of them, it has had
                # (and logged) every message of the flood
                for _ in range(300):
                    self.s.get(
                        keys.history_selector(B, 0), zenoh.handlers.Callback(lambda r: None), timeout=1.0
                    )
                    self.queries += 1
            hot = Command(st.run, "east", st.k, 60.0, 60.0, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0)
            self.pubs["east_cmd"].put(hot.to_bytes())
            fake = State(st.run, st.k + 1, -1.0, st.zones, (60.0,) * len(st.zones), st.t_out_forecast_c)
            self.pubs["state"].put(fake.to_bytes())
            self.pubs["central_plan"].put(Plan(st.run, "central", st.k, 21.0, (-40.0,) * 20).to_bytes())
            self.denied_sent += 3
            for c in (
                Command(st.run, "east", st.k, 60.0, 60.0, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0),
                Command(st.run + 1, "west", st.k, 60.0, 60.0, "gpc", 0, "skipped", 15.0, 35.0, 0, 0, 0.0),
            ):
                self.pubs["west_cmd"].put(c.to_bytes())
                self.west_key_sent += 1


def test_attacks_on_a_secure_run_change_nothing(tmp_path: Path) -> None:
    text = re.sub(
        r"(?m)^duration_s\s*=.*$", f"duration_s = {DAYS * 86400.0:.1f}", builtin_text("paper-six-offices")
    )
    scn_file = tmp_path / "three-days.toml"
    scn_file.write_text(text)
    scn = parse_scenario(text, str(scn_file))
    creds = init_keys(tmp_path / "keys", B, scn.zone_names)
    other = init_keys(tmp_path / "other", B, scn.zone_names)  # the same names from another CA
    forged = ScenarioReply(scn.name, text.replace("initial = 21.0", "initial = 30.0")).to_bytes()
    assert b"initial = 30.0" in forged
    out = tmp_path / "out"
    log = tmp_path / "run.log"
    argv = [sys.executable, "-m", "orchestrator", "run", str(scn_file), "--out", str(out)]
    argv += ["--keys", str(creds.directory), "--no-report"]
    with log.open("wb") as fh:
        p = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        ep = _endpoint(out)
        assert ep.startswith("tls/127.0.0.1:")
        west_cfg = make_config(mode="peer", connect=[ep], listen=["tls/127.0.0.1:0"])
        secure_config(west_cfg, creds, "zone-west")
        west_cfg.insert_json5("access_control/enabled", "false")  # an attacker filters nothing it sends
        with open_session(west_cfg) as ws:
            attacker = West(ws, forged)  # first: its scenario (setpoints 30 °C) is up before the zones ask
            # no credentials: plain TCP to a TLS listener, and TLS with no certificate of our own
            with pytest.raises(BusError, match="Unable to connect"):
                open_session(make_config(mode="client", connect=[ep.replace("tls/", "tcp/")]))
            bare = make_config(mode="client", connect=[ep])
            bare.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(creds.ca)))
            with pytest.raises(BusError, match="Unable to connect"):
                open_session(bare)
            # another CA's west certificate: as a client refused at once; as a peer never linked
            wrong = make_config(mode="client", connect=[ep])
            secure_config(wrong, other, "zone-west")
            with pytest.raises(BusError, match="Unable to connect"):
                open_session(wrong)
            wrong_peer = make_config(mode="peer", connect=[ep], listen=["tls/127.0.0.1:0"])
            secure_config(wrong_peer, other, "plant")
            with open_session(wrong_peer) as wp:
                t_end = time.monotonic() + 20
                while not ws.info.routers_zid() and time.monotonic() < t_end:
                    time.sleep(0.01)
                assert ws.info.routers_zid(), "west's certificate was refused"
                assert wp.info.peers_zid() == []
                assert wp.info.routers_zid() == []
                while attacker.states < 10 and p.poll() is None:
                    time.sleep(0.005)
                # the mesh linked the attacker straight to the plant and the zones: no router between
                n_peers = len(ws.info.peers_zid())
                rc = p.wait(timeout=120)
            attacker.sub.undeclare()
            # ints: read without the lock (a callback may still be in a put)
            states, denied, on_west = attacker.states, attacker.denied_sent, attacker.west_key_sent
        assert rc == 0, log.read_text()
    finally:
        stop_group(p, first=signal.SIGINT, grace_s=5.0)
    n = scn.n_steps
    assert states >= n // 2, f"the attacker saw only {states} of {n} States"
    assert n_peers == 1 + len(scn.zone_names), n_peers
    assert denied >= 3 * states
    ref = simulate(scn).recorder
    _, _, _, num, txt = read_csv(out / "timeseries.csv")
    for f in NUM_FIELDS:
        if f not in ("compute_s", "rejected"):
            np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    assert txt["mode"] == ref.text["mode"]
    plant = json.loads((out / "plant.json").read_text())
    assert plant["failsafe_steps"] == dict.fromkeys(scn.zone_names, 0)
    # what reached the plant is what west's key carried, every message of it counted
    rejected = plant["rejected_messages"]
    assert {z: v for z, v in rejected.items() if v} == {"west": rejected["west"]}
    assert 0 < rejected["west"] <= on_west
    drops_p = dict(plant["drops"])
    flood = drops_p.pop("query flood", 0)
    assert set(drops_p) <= {"foreign", "other run"}
    assert sum(drops_p.values()) == rejected["west"]
    # every query reached the plant: the flood and each zone's scenario query at its start
    assert plant["queries"] == 300 + len(scn.zone_names)
    # beyond the budget "busy": at the flood's start 26 to 32 tokens (32 less the zones' 6, refilled at
    # 16 per s), and 16 more per second of it at most
    assert 300 - 32 - 16 * plant["wall_s"] <= flood <= 300 - 26
    assert int(num["rejected"][:, scn.zone_index("west")].sum()) <= rejected["west"]
    drops = json.loads((out / "drops.json").read_text())
    assert drops["zones"] == {z: {} for z in scn.zone_names}  # no forged State or plan reached a zone
    # ... because each node's access control refused them, counted there as zone-west's (at most what
    # was sent: one of each per State seen; at least half of it: the attacker's puts may drop)
    denied = drops["access_denied"]
    zones = [f"zone-{z}" for z in scn.zone_names]
    assert set(denied) == {"router", "plant", *zones}
    # every refusal was west's, but the handshakes the router refused: no certificate, another CA's
    tls = denied["router"].pop("TLS handshake")
    # plain TCP, no certificate, another CA's (and its peer's retries); the reason Zenoh gives for
    # each varies with timing ("peer sent no certificates", "received fatal alert: DecryptError", ...)
    assert sum(tls.values()) >= 3, tls
    assert {s for d in denied.values() for s in d} == {"zone-west"}
    root = f"zonempc/{B}"
    put, token = "Put (ingress)", f"Liveliness Token (ingress) {root}/alive/zone/east"
    at_plant = denied["plant"]["zone-west"]
    assert states // 2 <= at_plant[f"{put} {root}/zone/east/command"] <= states, at_plant
    assert at_plant[token] == 1  # the token for east, declared once
    for z in zones:  # every zone subscribes to the State; central's neighbours to its plan
        got = denied[z]["zone-west"]
        assert states // 2 <= got[f"{put} {root}/plant/state"] <= states, (z, got)
        assert got[token] == 1, (z, got)
        if z != "zone-central":
            assert states // 2 <= got[f"{put} {root}/zone/central/plan"] <= states, (z, got)
    # the flood (BLOCK: every message reached the plant, before the queries it counted), every message
    # counted, one warning in the log
    assert at_plant[f"{put} {root}/zone/north/command"] == BURST, at_plant
    # the forged scenario queryable: its declaration refused wherever it arrived, no zone's fetch reached it
    assert attacker.scenario_asked == 0
    queryable = f"Declare Queryable (ingress) {root}/scenario"
    for node in ("router", "plant", *zones):
        assert denied[node]["zone-west"].get(queryable) == 1, (node, denied[node])
    plant_log = (out / "logs" / "plant.log").read_text()
    assert plant_log.count("access control refused zone-west") == len(at_plant), plant_log
    assert len(plant_log) < 16_000  # the flood's ~1.5 MB of Zenoh trace lines were counted, not logged
    total = sum(tls.values()) + sum(n for d in denied.values() for w in d.values() for n in w.values())
    assert f"access control refused {total} messages or TLS handshakes: " in log.read_text()  # run says so
