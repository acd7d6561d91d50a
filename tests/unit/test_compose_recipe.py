"""docker-compose.yml against the code, beyond test_compose.py (Docker cannot run here): its credentials
recipe, run as written, gives every service exactly its node's files; every service's command, with the
service's environment and mount, makes the node's secure configuration (no session opened); and every
concrete ``zonempc`` command of docs/deployment.md parses."""

from __future__ import annotations

import os
import re
import shlex
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import typer
from cryptography import x509

from building.scenario import load_scenario
from building.transport import bus
from building.transport.credentials import Credentials, host_node, node_names, zone_node
from orchestrator.cli import app
from orchestrator.router import router_config

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"


def _compose() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load(COMPOSE.read_text())
    return doc


def _argv(service: dict[str, Any]) -> list[str]:
    """The zonempc command line of a service (through ``sh -c "exec ..."`` and compose's ``$$``)."""
    cmd = list(service["command"])
    if cmd[:2] == ["sh", "-c"]:
        text = re.sub(r"\$\$\([^)]*\)", "20261218-120000", cmd[2])  # $$(date ...): compose's $
        assert text.startswith("exec zonempc "), text
        cmd = shlex.split(text.removeprefix("exec "))
    assert cmd[0] == "zonempc", cmd
    return cmd[1:]


def _recipe() -> str:
    """The shell lines of the header's "Credentials first" recipe (indented under ``#``), as written."""
    lines = COMPOSE.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if "Credentials first" in ln)
    body = []
    for ln in lines[start + 1 :]:
        if not ln.startswith("#") or "docker compose" in ln:
            break
        if ln.startswith("#   "):
            body.append(ln[4:])
    return "\n".join(body)


@pytest.fixture(scope="module")
def keys_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The recipe run in a fresh directory with this checkout's zonempc."""
    work = tmp_path_factory.mktemp("compose")
    script = _recipe()
    assert "zonempc keys init" in script, script
    assert "for n in" in script, script
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=work, env=env, capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    return work


def test_the_recipe_gives_each_service_its_own_files_only(keys_root: Path) -> None:
    services = _compose()["services"]
    scn = load_scenario("paper-six-offices")
    all_dir = keys_root / "keys" / "office" / "all"
    creds = Credentials.load(all_dir)
    assert creds.building == "office"
    assert list(creds.zones) == list(scn.zone_names)
    # a service per node that runs (the orchestrator does not: the plant steps on its own)
    nodes = [n for n in node_names(creds.zones, creds.zone_hosts) if n != "orchestrator"]
    assert sorted(services) == sorted(nodes)
    for name, svc in services.items():
        mounts = [v for v in svc["volumes"] if v.endswith(":/keys:ro")]
        assert mounts == [f"./keys/office/{name}:/keys:ro"], (name, svc["volumes"])
        mounted = keys_root / mounts[0].split(":")[0]
        assert sorted(p.name for p in mounted.iterdir()) == sorted(
            ["keys.json", "ca.pem", f"{name}.pem", f"{name}.key"]
        ), name
        assert stat.S_IMODE(mounted.stat().st_mode) == 0o700, name
        Credentials.load(mounted).check(name, "office")  # the key still 0600, the building right


def test_every_service_command_parses_and_configures_its_node(
    keys_root: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    doc = _compose()
    services = doc["services"]
    command: Any = typer.main.get_command(app)  # a click group (typer's own click)
    for name, svc in services.items():
        env = svc["environment"]
        assert env["ZONEMPC_KEYS"] == "/keys", name
        args = _argv(svc)
        sub = command.commands[args[0]]
        ctx = sub.make_context(args[0], args[1:], resilient_parsing=False)  # unknown options raise
        keys_dir = keys_root / f"keys/office/{name}"
        creds = Credentials.load(keys_dir)
        if name == "router":
            assert args[0] == "router"
            cfg = router_config(ctx.params["listen"], creds=creds)  # beyond loopback: allowed with creds
            assert "tls/0.0.0.0:7447" in cfg.get_json("listen/endpoints")
            continue
        assert env["ZONEMPC_BUILDING"] == creds.building
        endpoint = env["ZONEMPC_CONNECT"]
        assert endpoint == "tls/router:7447"
        assert svc["depends_on"] == ["router"]
        if name == "plant":
            node = "plant"
        elif args[0] == "zones":
            node = host_node(ctx.params["host"])
        else:
            node = zone_node(ctx.params["zone"])
        assert node == name
        monkeypatch.setenv(bus.ENV_CONNECT, endpoint)
        cfg = bus.node_config(None, None, None, require_endpoint=node != "plant")
        bus.apply_security(cfg, creds, node, creds.building, insecure=False)
        assert '"client"' in cfg.get_json("mode")
        if name == "plant":
            assert list(load_scenario(ctx.params["scenario"]).zone_names) == list(creds.zones)
        elif args[0] == "zone":
            assert ctx.params["zone"] in creds.zones
    # the host name the nodes dial is in the router's certificate (they check it)
    cert = x509.load_pem_x509_certificate((keys_root / "keys/office/router/router.pem").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "router" in san.get_values_for_type(x509.DNSName)


def test_every_concrete_command_of_deployment_md_parses() -> None:
    """The commands docs/deployment.md gives to copy (its code blocks, not the synopses in brackets)
    are accepted by the CLI as written: subcommand, options, arguments."""
    text = (ROOT / "docs" / "deployment.md").read_text()
    blocks = re.findall(r"(?ms)^ *```[^\n]*\n(.*?)^ *```", text)
    cmds = [ln.split("  #")[0].strip() for b in blocks for ln in b.splitlines()]
    cmds = [c for c in cmds if c.startswith("zonempc ") and not any(ch in c for ch in "[$\\<")]
    assert len(cmds) >= 5, cmds
    command: Any = typer.main.get_command(app)
    seen = set()
    for c in cmds:
        args = shlex.split(c)[1:]
        sub = command.commands[args[0]]
        if args[0] == "keys":
            sub, args = sub.commands[args[1]], args[1:]
        sub.make_context(args[0], args[1:], resilient_parsing=False)  # an unknown option raises
        seen.add(args[0])
    assert {"init", "router", "plant", "zone"} <= seen
