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


def _denied(acl: dict, subject: str, message: str, key: str) -> bool:
    """Whether ``subject``'s policies deny ``message`` on the concrete ``key`` (ingress): a small
    evaluator of the rules' key expressions (``*`` one chunk, ``**`` any number)."""

    def match(expr: str, k: str) -> bool:
        e, c = expr.split("/"), k.split("/")

        def m(i: int, j: int) -> bool:
            if i == len(e):
                return j == len(c)
            if e[i] == "**":
                return any(m(i + 1, jj) for jj in range(j, len(c) + 1))
            return j < len(c) and (e[i] in ("*", c[j])) and m(i + 1, j + 1)

        return m(0, 0)

    rules = {r["id"]: r for r in acl["rules"]}
    for pol in acl["policies"]:
        if subject in pol["subjects"]:
            for rid in pol["rules"]:
                r = rules[rid]
                if message in r["messages"] and any(match(x, key) for x in r["key_exprs"]):
                    assert r["permission"] == "deny"
                    assert r["flows"] == ["ingress"]
                    return True
    return False


def test_access_control_lets_each_node_speak_only_for_itself() -> None:
    zones = ["west", "east", "north"]
    acl = access_control("hq", zones)
    assert acl["default_permission"] == "allow"
    r = "zonempc/hq"
    plant_says = [("put", f"{r}/plant/state"), ("declare_queryable", f"{r}/plant/history"),
                  ("reply", f"{r}/scenario"), ("liveliness_token", f"{r}/alive/plant/sim")]  # fmt: skip
    for msg, key in plant_says:
        assert not _denied(acl, "plant", msg, key)
        for other in ("orchestrator", "zone-west"):
            assert _denied(acl, other, msg, key), (other, msg, key)
    for z in zones:
        for kind in ("plan", "command", "telemetry"):
            key = f"{r}/zone/{z}/{kind}"
            for subject in ["plant", "orchestrator", *(f"zone-{y}" for y in zones)]:
                assert _denied(acl, subject, "put", key) == (subject != f"zone-{z}"), (subject, key)
        token = f"{r}/alive/zone/{z}"
        for subject in ["plant", "orchestrator", *(f"zone-{y}" for y in zones)]:
            assert _denied(acl, subject, "liveliness_token", token) == (subject != f"zone-{z}")
    assert not _denied(acl, "orchestrator", "liveliness_token", f"{r}/alive/orchestrator/run")
    assert _denied(acl, "zone-west", "liveliness_token", f"{r}/alive/orchestrator/run")
    assert all("router" not in p["subjects"] for p in acl["policies"])  # it relays what was checked


def test_a_zone_host_speaks_for_its_own_zones_only(tmp_path: Path) -> None:
    """A zone host's certificate (zones-<host>) and its access-control rules: puts and tokens of the
    other zones denied, its own zones' allowed, the plant's keys denied (read from the rules the
    nodes load, independently of how they are built)."""
    from building.transport.credentials import Credentials, access_control, init_keys

    zones = ["central", "west", "east", "north"]
    creds = init_keys(tmp_path / "k", "b", zones, zone_hosts={"a": ["central", "west"]})
    again = Credentials.load(tmp_path / "k")
    assert again.zone_hosts == {"a": ("central", "west")}
    again.check("zones-a", "b")  # its files exist, its key is private
    acl = access_control("b", zones, again.zone_hosts)
    (policy,) = [p for p in acl["policies"] if p["subjects"] == ["zones-a"]]
    rules = {r["id"]: r for r in acl["rules"]}
    denied_put = {
        k for rid in policy["rules"] for k in rules[rid]["key_exprs"] if "put" in rules[rid]["messages"]
    }
    denied_tok = {
        k
        for rid in policy["rules"]
        for k in rules[rid]["key_exprs"]
        if "liveliness_token" in rules[rid]["messages"]
    }
    assert {"zonempc/b/zone/east/**", "zonempc/b/zone/north/**", "zonempc/b/plant/**"} <= denied_put
    assert not {k for k in denied_put if k.startswith(("zonempc/b/zone/central", "zonempc/b/zone/west"))}
    assert {"zonempc/b/alive/zone/east", "zonempc/b/alive/zone/north"} <= denied_tok
    assert not {k for k in denied_tok if k in ("zonempc/b/alive/zone/central", "zonempc/b/alive/zone/west")}
    assert any(s["cert_common_names"] == ["zones-a"] for s in acl["subjects"])
    assert creds.zone_hosts == again.zone_hosts
