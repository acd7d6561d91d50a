"""docker-compose.yml against the CLI (no Docker here, so the file is never run): every service's
command parses as the `zonempc` command it names (click parses it, nothing is run), mounts the
credentials of the node it runs as, connects to the router the router service listens on; the
per-zone profile and the zone-host profile each run every zone of the scenario exactly once; and the
`keys init` line of the file's header makes exactly the certificates the services mount."""

from __future__ import annotations

import re
import shlex
from pathlib import Path
from typing import Any

import pytest
import typer
import yaml
from typer.testing import CliRunner

from building.scenario import load_scenario
from building.transport.credentials import Credentials
from orchestrator.cli import app
from zone_controller.host import part_of

COMPOSE = Path(__file__).resolve().parents[2] / "docker-compose.yml"


def _services() -> dict[str, dict[str, Any]]:
    doc = yaml.safe_load(COMPOSE.read_text())
    services: dict[str, dict[str, Any]] = doc["services"]
    return services


def _argv(svc: dict[str, Any]) -> list[str]:
    """The command a service runs: its list, or what its ``sh -c "exec …"`` executes (compose's ``$$``
    is a literal ``$``; a ``$(...)`` substitution stands for one word)."""
    cmd = list(svc["command"])
    if cmd[:2] == ["sh", "-c"]:
        script = re.sub(r"\$\$\([^)]*\)", "SUBST", cmd[2])
        words = shlex.split(script)
        assert words[0] == "exec", script
        return words[1:]
    return cmd


def _parse(argv: list[str]) -> tuple[str, dict[str, Any]]:
    """Parse ``zonempc …`` with the real CLI (click), without running it: (subcommand, its params)."""
    assert argv[0] == "zonempc", argv
    group: Any = typer.main.get_command(app)  # typer's own click group
    with group.make_context("zonempc", argv[1:], resilient_parsing=True) as ctx:
        name = argv[1]
        cmd = group.get_command(ctx, name)
        assert cmd is not None, f"no command {name!r}"
        with cmd.make_context(name, argv[2:], parent=ctx) as sub:  # raises on an unknown option
            return name, dict(sub.params)


def _node_of(name: str, params: dict[str, Any]) -> str:
    if name == "zone":
        return f"zone-{params['zone']}"
    if name == "zones":
        return f"zones-{params['host']}"
    return name  # plant, router


def test_every_service_command_parses_and_mounts_its_own_credentials() -> None:
    services = _services()
    router_name, router = _parse(_argv(services["router"]))
    assert router_name == "router"
    assert router["listen"] == ["tls/0.0.0.0:7447"]
    assert "7447:7447/tcp" in services["router"]["ports"]
    for sname, svc in services.items():
        name, params = _parse(_argv(svc))
        node = _node_of(name, params)
        assert f"./keys/office/{node}:/keys:ro" in svc["volumes"], sname
        if sname != "router":
            env = svc["environment"]
            assert env["ZONEMPC_CONNECT"] == "tls/router:7447", sname
            assert env["ZONEMPC_KEYS"] == "/keys"
            assert env["ZONEMPC_BUILDING"] == "office"
            assert svc["depends_on"] == ["router"]
    _, plant = _parse(_argv(services["plant"]))
    assert plant["scenario"] == "paper-six-offices"
    assert plant["wait_zones_s"] == 120
    with pytest.raises(Exception, match="No such option"):  # the parse is real: a wrong option fails
        _parse(["zonempc", "zones", "--part", "1/2", "--no-such-option"])


def test_each_profile_runs_every_zone_once() -> None:
    zones = list(load_scenario("paper-six-offices", weather=False).zone_names)
    services = _services()
    by_profile: dict[str, list[str]] = {}
    for svc in services.values():
        name, params = _parse(_argv(svc))
        if name == "zone":
            got = [params["zone"]]
        elif name == "zones":
            assert params["part"] is not None
            assert not params["zones"]
            assert not params["all_zones"]
            got = part_of(zones, params["part"])
        else:
            assert "profiles" not in svc  # the router and the plant run in every profile
            continue
        (profile,) = svc["profiles"]
        by_profile.setdefault(profile, []).extend(got)
    assert set(by_profile) == {"zones", "hosts"}
    for profile, got in by_profile.items():
        assert sorted(got) == sorted(zones), profile


def test_the_header_keys_init_makes_the_certificates_the_services_mount(tmp_path: Path) -> None:
    header = [ln.lstrip("# ").strip() for ln in COMPOSE.read_text().splitlines() if ln.startswith("#")]
    (init,) = [ln for ln in header if ln.startswith("zonempc keys init")]
    argv = shlex.split(init)
    i = argv.index("--out")
    argv[i + 1] = str(tmp_path / "all")
    r = CliRunner().invoke(app, argv[1:])
    assert r.exit_code == 0, r.output
    creds = Credentials.load(tmp_path / "all")
    services = _services()
    mounted = set()
    hosts: dict[str, tuple[str, ...]] = {}
    for svc in services.values():
        name, params = _parse(_argv(svc))
        node = _node_of(name, params)
        mounted.add(node)
        creds.check(node, "office")  # its certificate and private key exist
        if name == "zones":
            hosts[params["host"]] = tuple(part_of(list(creds.zones), params["part"]))
    assert creds.zone_hosts == hosts  # each host's certificate speaks for the zones it runs
    (loop,) = [ln for ln in header if ln.startswith("for n in")]
    assert set(loop.split(" in ", 1)[1].split(";", 1)[0].split()) == mounted
