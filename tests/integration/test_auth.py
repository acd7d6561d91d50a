"""Authentication without code changes: a router that requires user/password (set in a Zenoh config
file) admits a zone node whose --zenoh-config carries the right credentials (its liveliness token
arrives) and rejects one with a wrong password with a one-line error."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh
from integration_helpers import run_cli

from building.transport.bus import free_tcp_port, open_session, wait_for_liveliness
from building.wire import keys
from orchestrator.launch import spawn, stop_group

pytestmark = pytest.mark.integration


def _client_cfg(path: Path, endpoint: str, user: str, password: str) -> Path:
    path.write_text(
        json.dumps(
            {
                "mode": "client",
                "connect": {"endpoints": [endpoint]},
                "scouting": {"multicast": {"enabled": False}},
                "transport": {"auth": {"usrpwd": {"user": user, "password": password}}},
            }
        )
    )
    return path


def test_router_with_user_password(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    (tmp_path / "credentials.txt").write_text("west:westpw\n")
    cfg = zenoh.Config.from_json5(
        json.dumps(
            {
                "mode": "router",
                "listen": {"endpoints": [endpoint]},
                "scouting": {"multicast": {"enabled": False}},
                "transport": {"auth": {"usrpwd": {"dictionary_file": str(tmp_path / "credentials.txt")}}},
            }
        )
    )
    good = _client_cfg(tmp_path / "good.json5", endpoint, "west", "westpw")
    bad = _client_cfg(tmp_path / "bad.json5", endpoint, "west", "nope")
    with open_session(cfg) as router:
        args = ["west", "paper-six-offices", "--building", "auth", "--zenoh-config", str(good)]
        c = spawn("zone west", "zone_controller", args, tmp_path / "zone-west.log")
        try:
            seen = wait_for_liveliness(router, keys.alive("auth", "zone", "west"), 1, timeout_s=20)
            assert keys.alive("auth", "zone", "west") in seen
        finally:
            stop_group(c.proc, grace_s=5.0)
        r = run_cli(
            "zone_controller", "west", "paper-six-offices", "--building", "auth", "--zenoh-config", str(bad)
        )
        assert r.returncode != 0
        assert "Traceback" not in r.stdout + r.stderr
        assert endpoint.split("/")[1] in r.stdout + r.stderr
