"""Identity per node (issue 14): a router with the building's credentials (``zonempc keys init``) admits a
zone with its own certificate (its liveliness token arrives) and refuses one with a certificate of
another CA, which ends with a one-line error; a node asked to listen beyond loopback without
credentials refuses, naming ``--insecure``."""

from __future__ import annotations

from pathlib import Path

import pytest
from integration_helpers import run_cli

from building.transport.bus import (
    free_tcp_port,
    make_config,
    open_session,
    secure_config,
    wait_for_liveliness,
)
from building.transport.credentials import init_keys
from building.wire import keys
from orchestrator.launch import spawn, stop_group

pytestmark = pytest.mark.integration


def test_router_admits_the_building_s_certificates_only(tmp_path: Path) -> None:
    creds = init_keys(tmp_path / "keys", "auth", ["west", "east"])
    other = init_keys(tmp_path / "other", "auth", ["west", "east"])  # same names, another CA
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    cfg = make_config(mode="router", listen=[endpoint])
    secure_config(cfg, creds, "router")
    with open_session(cfg) as router:
        args = ["west", "paper-six-offices", "--connect", endpoint, "--keys", str(creds.directory)]
        c = spawn("zone west", "zone_controller", args, tmp_path / "zone-west.log")
        try:  # the building comes from the credentials
            seen = wait_for_liveliness(router, keys.alive("auth", "zone", "west"), 1, timeout_s=20)
            assert keys.alive("auth", "zone", "west") in seen
        finally:
            stop_group(c.proc, grace_s=5.0)
        # another CA's certificate: the router refuses the handshake; the zone retries for its 10 s
        # connect timeout, then ends with one line naming the endpoint (no certificate at all:
        # tests/integration/test_attacks.py, in-process, without the wait)
        r = run_cli(
            "zone_controller",
            "west",
            "paper-six-offices",
            "--connect",
            endpoint,
            "--keys",
            str(other.directory),
        )
        text = r.stdout + r.stderr
        assert r.returncode == 1, text
        assert "Traceback" not in text
        assert endpoint.split("/")[1] in text


def test_no_listening_beyond_loopback_without_credentials(tmp_path: Path) -> None:
    for module, argv in (
        ("orchestrator", ["router", "--listen", "tcp/0.0.0.0:7447"]),
        ("plant_sim", ["paper-six-offices", "--listen", "tcp/0.0.0.0:7447"]),
        ("zone_controller", ["west", "paper-six-offices", "--listen", "tcp/0.0.0.0:0", "--connect",
                             "tcp/127.0.0.1:1"]),
    ):  # fmt: skip
        r = run_cli(module, *argv)
        text = r.stdout + r.stderr
        assert r.returncode == 1, text
        assert "--insecure" in text
        assert "0.0.0.0" in text
        assert "Traceback" not in text
        assert len([line for line in text.splitlines() if "refusing" in line]) == 1
    creds = init_keys(tmp_path / "keys", "auth", ["west"])
    r = run_cli("orchestrator", "router", "--keys", str(creds.directory), "--listen", "tcp/127.0.0.1:1")
    assert r.returncode == 1
    assert "tls/" in r.stdout + r.stderr  # secure mode: TLS endpoints only
    # a secure plant as its zones' router would drop their relayed plans: refused, pointing at the router
    for extra in (["--listen", "tls/127.0.0.1:1"], []):
        r = run_cli("plant_sim", "paper-six-offices", "--keys", str(creds.directory), *extra)
        text = r.stdout + r.stderr
        assert r.returncode == 1, text
        assert "zonempc router" in text
        assert "Traceback" not in text
