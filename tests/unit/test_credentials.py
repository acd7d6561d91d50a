"""`zonempc keys init`'s credentials (building.transport.credentials): a CA and one certificate per node,
key files readable by their owner only, certificates issued by the building's CA with the node's name as
common name, and access-control rules that bind each node to its own keys."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.x509.oid import NameOID

from building.transport.credentials import (
    Credentials,
    CredentialsError,
    access_control,
    init_keys,
    node_names,
)


def test_init_keys_makes_a_ca_and_one_certificate_per_node(tmp_path: Path) -> None:
    creds = init_keys(tmp_path / "k", "hq", ["west", "east"], hosts=["10.0.0.5", "router.example"])
    d = creds.directory
    assert node_names(creds.zones) == ["plant", "orchestrator", "router", "zone-west", "zone-east"]
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    assert stat.S_IMODE((d / "ca.key").stat().st_mode) == 0o600
    for node in node_names(creds.zones):
        assert stat.S_IMODE(creds.key(node).stat().st_mode) == 0o600, node
        cert = x509.load_pem_x509_certificate(creds.cert(node).read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if not signed by the building's CA
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == node
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert {str(ip) for ip in san.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "10.0.0.5"}
        assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "router.example"}
        creds.check(node, "hq")
    other = init_keys(tmp_path / "k2", "hq", ["west", "east"])
    with pytest.raises(InvalidSignature):  # another building's CA: same names, another key
        x509.load_pem_x509_certificate(other.cert("plant").read_bytes()).verify_directly_issued_by(ca)
    assert json.loads((d / "keys.json").read_text())["zones"] == ["west", "east"]


def test_credentials_refuse_reuse_open_keys_and_other_buildings(tmp_path: Path) -> None:
    creds = init_keys(tmp_path / "k", "hq", ["west"])
    with pytest.raises(CredentialsError, match="holds credentials already"):
        init_keys(tmp_path / "k", "hq", ["west"])
    with pytest.raises(CredentialsError, match="for building 'hq', not 'annex'"):
        creds.check("plant", "annex")
    with pytest.raises(CredentialsError, match="no node 'zone-east'"):
        creds.check("zone-east")
    creds.key("plant").chmod(0o644)
    with pytest.raises(CredentialsError, match="readable by others"):
        creds.check("plant")
    with pytest.raises(CredentialsError, match="keys init"):
        Credentials.load(tmp_path / "nothing")


def _match(expr: str, key: str) -> bool:
    """Whether the key expression ``expr`` (``*`` one chunk, ``**`` any number) matches ``key``."""
    e, c = expr.split("/"), key.split("/")

    def m(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(c)
        if e[i] == "**":
            return any(m(i + 1, jj) for jj in range(j, len(c) + 1))
        return j < len(c) and (e[i] in ("*", c[j])) and m(i + 1, j + 1)

    return m(0, 0)


def _denied(acl: dict, subject: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Whether Zenoh refuses ``message`` on the concrete ``key`` from (ingress) or to (egress) the node
    ``subject``: a small evaluator of Zenoh's rule, written from its documentation — a matching deny
    rule of the subject's policies wins, then a matching allow rule, then the default."""
    rules = {r["id"]: r for r in acl["rules"]}
    found = set()
    for pol in acl["policies"]:
        if subject in pol["subjects"]:
            for rid in pol["rules"]:
                r = rules[rid]
                if (
                    flow in r["flows"]
                    and message in r["messages"]
                    and any(_match(x, key) for x in r["key_exprs"])
                ):
                    found.add(r["permission"])
    if "deny" in found:
        return True
    if "allow" in found:
        return False
    return bool(acl["default_permission"] == "deny")


NODES = ["plant", "orchestrator", "router"]


def test_access_control_lets_each_node_speak_only_for_itself() -> None:
    zones = ["west", "east", "north"]
    acl = access_control("hq", zones)
    r = "zonempc/hq"
    zone_nodes = [f"zone-{y}" for y in zones]
    plant_says = [("put", f"{r}/plant/state"), ("declare_queryable", f"{r}/plant/history"),
                  ("reply", f"{r}/scenario"), ("liveliness_token", f"{r}/alive/plant/sim")]  # fmt: skip
    for msg, key in plant_says:
        assert not _denied(acl, "plant", msg, key)
        for other in ("orchestrator", *zone_nodes):
            assert _denied(acl, other, msg, key), (other, msg, key)
    for z in zones:
        for kind in ("plan", "command", "telemetry"):
            key = f"{r}/zone/{z}/{kind}"
            for subject in ["plant", "orchestrator", *zone_nodes]:
                for msg in ("put", "delete"):
                    assert _denied(acl, subject, msg, key) == (subject != f"zone-{z}"), (subject, key)
        token = f"{r}/alive/zone/{z}"
        for subject in ["plant", "orchestrator", *zone_nodes]:
            assert _denied(acl, subject, "liveliness_token", token) == (subject != f"zone-{z}")
            # nothing of another building, nor a put on a liveliness key, nor a zone's queryable
            assert _denied(acl, subject, "put", f"zonempc/other/zone/{z}/command")
            assert _denied(acl, subject, "put", token)
            assert _denied(acl, subject, "declare_queryable", f"{r}/zone/{z}/plan")
    assert not _denied(acl, "orchestrator", "liveliness_token", f"{r}/alive/orchestrator/run")
    assert _denied(acl, "zone-west", "liveliness_token", f"{r}/alive/orchestrator/run")
    assert _denied(acl, "orchestrator", "put", f"{r}/zone/west/command")
    # everybody reads everything of the building and sends everything (the receiver checks); the
    # router relays what was checked where it entered; an unknown name may do nothing at all
    for subject in [*NODES, *zone_nodes]:
        for msg in ("declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"):
            assert not _denied(acl, subject, msg, f"{r}/zone/east/plan")
        for msg in ("put", "reply", "liveliness_token", "declare_subscriber"):
            assert not _denied(acl, subject, msg, f"{r}/zone/east/plan", flow="egress")
    for msg, key in [
        *plant_says,
        ("put", f"{r}/zone/east/command"),
        ("liveliness_token", f"{r}/alive/zone/east"),
    ]:
        assert not _denied(acl, "router", msg, key)
        assert _denied(acl, "zone-nobody", msg, key)


def test_the_access_control_grows_linearly_with_the_zones() -> None:
    """Key expressions of the rules: two per zone and a few (issue 16: it grew as N²)."""
    for n in (3, 30, 300):
        zs = [f"z{i}" for i in range(n)]
        acl = access_control("b", zs, {"a": zs[: n // 2], "b": zs[n // 2 :]})
        n_keys = sum(len(r["key_exprs"]) for r in acl["rules"])
        assert n_keys == 2 * n + 7, n
        assert len(acl["policies"]) == n + 3 + 2


def test_a_zone_host_speaks_for_its_own_zones_only(tmp_path: Path) -> None:
    """A zone host's certificate (zones-<host>) and its access-control rules: puts and tokens of the
    other zones denied, its own zones' allowed, the plant's keys denied (read from the rules the
    nodes load, through the evaluator above)."""
    from building.transport.credentials import Credentials, access_control, init_keys

    zones = ["central", "west", "east", "north"]
    creds = init_keys(tmp_path / "k", "b", zones, zone_hosts={"a": ["central", "west"]})
    again = Credentials.load(tmp_path / "k")
    assert again.zone_hosts == {"a": ("central", "west")}
    again.check("zones-a", "b")  # its files exist, its key is private
    acl = access_control("b", zones, again.zone_hosts)
    for z in zones:
        mine = z in ("central", "west")
        for kind in ("plan", "command", "telemetry"):
            assert _denied(acl, "zones-a", "put", f"zonempc/b/zone/{z}/{kind}") is not mine, z
        assert _denied(acl, "zones-a", "liveliness_token", f"zonempc/b/alive/zone/{z}") is not mine, z
    assert _denied(acl, "zones-a", "put", "zonempc/b/plant/state")
    assert _denied(acl, "zones-a", "reply", "zonempc/b/plant/history")
    assert any(s["cert_common_names"] == ["zones-a"] for s in acl["subjects"])
    assert creds.zone_hosts == again.zone_hosts
