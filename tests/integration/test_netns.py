"""The secure multi-host deployment of docs/deployment.md across network namespaces: `zonempc keys init`
with the router's address, a router in a hub namespace (a bridge), the plant and each zone in its own
namespace joined to the hub by a veth pair, each node with only its own certificate and key and the
CA's certificate (a directory of its own, as on a host of its own), all over mutual TLS on real IP
addresses. The run completes and its lockstep trajectory equals `simulate` within 1e-9; the same
router without credentials refuses to listen on that address. Skipped, with the reason, only where
namespaces cannot be made (not root, or `ip netns add` fails)."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pytest
from integration_helpers import print_logs

from building.scenario import DEFAULT_SCENARIO, load_scenario
from building.transport.bus import node_config, open_session, secure_config, wait_for_liveliness
from building.transport.credentials import MANIFEST, init_keys, node_names
from building.wire import keys
from orchestrator.launch import stop_group
from orchestrator.simulate import simulate
from plant_sim.timeseries import read_csv
from zone_controller.host import part_of

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

ZONES = ("central", "west", "east", "north", "above", "below")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def _remove_stale(own_tag: str) -> None:
    """Remove the namespaces and root-side veth of earlier runs killed before their clean-up: those
    of this tag (another process had this pid) or of a tag whose process is gone (tag = pid when the
    pid is below 100000, as here)."""
    lines = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.splitlines()
    names = [ln.split()[0] for ln in lines if ln.strip()]
    hubs = [m.group(1) for n in names if (m := re.fullmatch(r"zmh(\d+)", n))]
    stale = [t for t in hubs if t == own_tag or not os.path.exists(f"/proc/{t}")]
    for t in stale:
        subprocess.run(["ip", "link", "del", f"zmv{t}h"], capture_output=True)
        for n in names:
            if n == f"zmh{t}" or re.fullmatch(rf"zmn{t}\d", n):
                subprocess.run(["ip", "netns", "del", n], capture_output=True)


@contextlib.contextmanager
def _namespaces(roles: Sequence[str]) -> Iterator[dict[str, str]]:
    """Namespaces hub and one per role; yields {role: namespace} plus the router's address."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("network namespaces need root and iproute2")
    tag = f"{os.getpid() % 100000}"
    net = f"10.{200 + os.getpid() % 50}.{os.getpid() % 250}"
    hub = f"zmh{tag}"
    made: list[str] = []
    host_if = f"zmv{tag}h"
    _remove_stale(tag)
    try:
        _ip("netns", "add", hub)  # fails the test (not a skip) when it cannot
        made.append(hub)
        _ip("-n", hub, "link", "add", "br0", "type", "bridge")
        _ip("-n", hub, "addr", "add", f"{net}.1/24", "dev", "br0")
        _ip("-n", hub, "link", "set", "br0", "up")
        _ip("-n", hub, "link", "set", "lo", "up")
        out = {"router": hub, "router_ip": f"{net}.1"}
        # the test process (root namespace) joins the hub too, to watch liveliness
        _ip("link", "add", host_if, "type", "veth", "peer", "name", "hp", "netns", hub)
        _ip("-n", hub, "link", "set", "hp", "master", "br0", "up")
        _ip("addr", "add", f"{net}.254/24", "dev", host_if)
        _ip("link", "set", host_if, "up")
        for i, role in enumerate(roles):
            ns = f"zmn{tag}{i}"
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", f"p{i}", "netns", hub)
            _ip("-n", hub, "link", "set", f"p{i}", "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{net}.{10 + i}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            out[role] = ns
            out[f"{role}_ip"] = f"{net}.{10 + i}"
        yield out
    finally:
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)
        for ns in reversed(made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def netns() -> Iterator[dict[str, str]]:
    """Namespaces hub, plant and one per zone."""
    with _namespaces(["plant", *ZONES]) as out:
        yield out


@pytest.fixture
def netns_hosts() -> Iterator[dict[str, str]]:
    """Namespaces hub, plant and two zone hosts."""
    with _namespaces(["plant", "h1", "h2"]) as out:
        yield out


def _host_keys(keys_dir: Path, node: str, dest: Path) -> Path:
    """What one host gets: the manifest, the CA's certificate and the node's own certificate and key
    (never the CA's key nor another node's), key mode 0600 kept."""
    dest.mkdir(mode=0o700)
    for name in (MANIFEST, "ca.pem", f"{node}.pem", f"{node}.key"):
        shutil.copy2(keys_dir / name, dest / name)
    return dest


class _Hosts:
    """Processes started in namespaces (``ip netns exec``), output to files, stopped at the end."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp = tmp_path
        self.procs: list[tuple[subprocess.Popen[bytes], Path]] = []

    def start(self, ns: str, name: str, *argv: str) -> subprocess.Popen[bytes]:
        log = self.tmp / f"{name}.log"
        with log.open("wb") as fh:
            p = subprocess.Popen(
                ["ip", "netns", "exec", ns, sys.executable, "-m", *argv],
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.procs.append((p, log))
        return p

    def stop(self, ok: bool) -> None:
        for p, _ in self.procs:
            stop_group(p, first=signal.SIGINT, grace_s=5.0)
        if not ok:
            print_logs([log for _, log in self.procs])


def _assert_equals_simulate(out: Path) -> None:
    ref = simulate(load_scenario(DEFAULT_SCENARIO)).recorder
    _, _, _, num, txt = read_csv(out / "timeseries.csv")
    assert not num["failsafe"].any()
    for f in ("t_room_c", "t_supply_c"):
        np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
    assert txt["mode"] == ref.text["mode"]


@pytest.mark.timeout(240)
def test_plant_and_two_zone_hosts_in_three_namespaces(netns_hosts: dict[str, str], tmp_path: Path) -> None:
    """The plant and two zone hosts (three zones each, `zonempc zones --part i/2 --host h<i>`), each in
    a namespace of its own with only its own credentials: the plant and host 1 clients of the core
    router (hub), host 2 a client of a floor router in its own namespace linked to the core
    (`zonempc router --connect`), so host 1's plans reach host 2's zones over two routers. The run
    equals `simulate`, no step in failsafe."""
    ns = netns_hosts
    ep = f"tls/{ns['router_ip']}:7447"
    floor_ep = f"tls/{ns['h2_ip']}:7447"
    b = "netnshosts"
    groups = {f"h{i}": part_of(list(ZONES), f"{i}/2") for i in (1, 2)}
    creds = init_keys(tmp_path / "keys", b, ZONES, hosts=[ns["router_ip"], ns["h2_ip"]], zone_hosts=groups)
    hosts = {n: _host_keys(creds.directory, n, tmp_path / f"host-{n}") for n in node_names(ZONES, groups)}
    run = _Hosts(tmp_path)
    out = tmp_path / "out"
    ok = False
    try:
        run.start(
            ns["router"], "router", "orchestrator", "router", "--keys", str(hosts["router"]), "--listen", ep
        )
        run.start(
            ns["h2"], "floor-router", "orchestrator", "router", "--keys", str(hosts["router"]),
            "--listen", floor_ep, "--connect", ep,
        )  # fmt: skip
        watch = node_config([ep], None, None, connect_timeout_s=20)
        secure_config(watch, creds, "orchestrator")
        with open_session(watch) as watcher:
            plant = run.start(
                ns["plant"], "plant", "plant_sim", DEFAULT_SCENARIO, "--connect", ep,
                "--keys", str(hosts["plant"]), "--out", str(out),
            )  # fmt: skip
            for h, via in (("h1", ep), ("h2", floor_ep)):  # the scenario from the plant
                run.start(
                    ns[h], f"zones-{h}", "zone_controller.zones", "--part", f"{h[1:]}/2", "--host", h,
                    "--connect", via, "--keys", str(hosts[f"zones-{h}"]),
                )  # fmt: skip
            wait_for_liveliness(watcher, keys.all_alive(b), 7, timeout_s=60)
            assert plant.wait(timeout=90) == 0
        _assert_equals_simulate(out)
        for h, g in groups.items():
            assert f"ready: 3 zones ({' '.join(g)})" in (tmp_path / f"zones-{h}.log").read_text()
        ok = True
    finally:
        run.stop(ok)


def test_run_across_network_namespaces(netns: dict[str, str], tmp_path: Path) -> None:
    ep = f"tls/{netns['router_ip']}:7447"
    b = "netns"
    creds = init_keys(tmp_path / "keys", b, ZONES, hosts=[netns["router_ip"]])
    hosts = {n: _host_keys(creds.directory, n, tmp_path / f"host-{n}") for n in node_names(ZONES)}
    run = _Hosts(tmp_path)
    start = run.start
    out = tmp_path / "out"
    ok = False
    try:
        bare = subprocess.run(
            ["ip", "netns", "exec", netns["router"], sys.executable, "-m", "orchestrator", "router",
             "--listen", f"tcp/{netns['router_ip']}:7447"],
            capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert bare.returncode == 1
        assert "--insecure" in bare.stdout + bare.stderr
        start(
            netns["router"],
            "router",
            "orchestrator",
            "router",
            "--keys",
            str(hosts["router"]),
            "--listen",
            ep,
        )
        watch = node_config([ep], None, None, connect_timeout_s=20)
        secure_config(watch, creds, "orchestrator")  # the test watches as the orchestrator would
        with open_session(watch) as watcher:
            plant = start(
                netns["plant"], "plant", "plant_sim", DEFAULT_SCENARIO, "--connect", ep,
                "--keys", str(hosts["plant"]), "--out", str(out),
            )  # fmt: skip
            for z in ZONES:  # no scenario file, no building name: from the plant and the credentials
                start(
                    netns[z], f"zone-{z}", "zone_controller", z, "--connect", ep,
                    "--keys", str(hosts[f"zone-{z}"]),
                )  # fmt: skip
            wait_for_liveliness(watcher, keys.all_alive(b), 7, timeout_s=40)
            assert plant.wait(timeout=60) == 0
        ref = simulate(load_scenario(DEFAULT_SCENARIO)).recorder
        _, _, _, num, txt = read_csv(out / "timeseries.csv")
        for f in ("t_room_c", "t_supply_c"):
            np.testing.assert_allclose(num[f], ref.num[f], rtol=0, atol=1e-9, err_msg=f)
        assert txt["mode"] == ref.text["mode"]
        ok = True
    finally:
        run.stop(ok)
