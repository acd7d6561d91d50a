"""Node identities and what each may say: a per-building certificate authority, one certificate per node,
and the Zenoh access-control rules that bind each node's certificate to its own keys.

``init_keys(directory, building, zones)`` (``zonempc keys init``) writes::

    keys.json            the building and its zones (what the access-control rules are made from)
    ca.pem               the building's CA certificate (every node trusts it, and only it)
    ca.key               the CA's private key (mode 0600; needed only to issue certificates:
                         keep it off the nodes)
    <node>.pem, .key     one certificate and key (mode 0600) per node: ``plant``, ``orchestrator``,
                         ``router``, ``zone-<zone>`` for every zone; the certificate's common name
                         is the node's name

A node runs with its own ``<node>.pem``/``.key`` and ``ca.pem`` (mutual TLS: it proves who it is to
every peer and accepts only peers with a certificate of the same CA) and with the access-control rules
of ``access_control(building, zones)``, which every node applies to every link, in and out:

* only ``plant`` publishes under ``plant/``, declares the ``scenario`` and ``history`` queryables and
  replies on them, and declares the plant's liveliness token;
* only ``zone-Z`` publishes under ``zone/Z/`` (plan, command, telemetry) and declares zone Z's token,
  and so does a zone host ``zones-H`` for each of its zones;
* ``orchestrator`` publishes nothing; it declares only the orchestrator's token;
* ``router`` forwards the others' traffic (what it forwards was checked where it entered, by the same
  rules), so nothing is denied to it.

The rules are "allow" rules over a default of "deny" (a node may do only what its rules say; a
certificate of another CA, or none, cannot open a link at all): every node may send anything (the
receiver checks), subscribe to and query anything of its building; what it may publish, serve or
declare a token on is its own keys only. Zenoh's rules cannot say "every zone but Z" (a deny rule wins
over any allow rule), so the rules name what each node may do, never what the others may not: two rules
per zone, a zone host's policy naming its zones' rules, so their size grows linearly with the zones.
(A default "deny" filters what a node *sends* too, the trap of zenoh-notes §10: every node is allowed
to send everything, egress.)

Pure Python (``cryptography`` for the X.509 work); no Zenoh here: ``building.transport.bus`` puts the
files and rules into a session's configuration.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from building.wire import keys

__all__ = [
    "MANIFEST",
    "Credentials",
    "CredentialsError",
    "access_control",
    "host_node",
    "init_keys",
    "node_names",
    "zone_node",
]

MANIFEST: Final = "keys.json"
_DEFAULT_HOSTS: Final = ("localhost", "127.0.0.1")
ROLE_NODES: Final = ("plant", "orchestrator", "router")


class CredentialsError(ValueError):
    """Credentials missing, unreadable, too open or inconsistent (one-line message naming the file)."""


def zone_node(zone: str) -> str:
    """The node name (and certificate common name) of zone ``zone``'s controller: ``zone-<zone>``."""
    return f"zone-{keys.check_name(zone, 'zone')}"


def host_node(host: str) -> str:
    """The node name (and certificate common name) of zone host ``host``: ``zones-<host>``."""
    return f"zones-{keys.check_name(host, 'zone host')}"


def node_names(zones: Iterable[str], zone_hosts: Iterable[str] = ()) -> list[str]:
    """Every node of a building: the plant, the orchestrator, the router, one per zone, then one per
    zone host (a process that runs several zones, speaking for exactly those)."""
    return [*ROLE_NODES, *(zone_node(z) for z in zones), *(host_node(h) for h in zone_hosts)]


# --- certificates ------------------------------------------------------------------------------


def _name(cn: str, building: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"zonempc building {building}"),
            x509.NameAttribute(NameOID.COMMON_NAME, cn),
        ]
    )


def _san(hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(names)


def _usage(*, ca: bool) -> x509.KeyUsage:
    """Key usage: signing (TLS handshakes), and for the CA signing certificates and CRLs."""
    no = False
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=no,
        key_encipherment=no,
        data_encipherment=no,
        key_agreement=no,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=no,
        decipher_only=no,
    )


def _write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file readable by its owner only (0600 from its creation)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def init_keys(
    directory: Path,
    building: str,
    zones: Sequence[str],
    *,
    hosts: Sequence[str] = (),
    days: int = 825,
    zone_hosts: Mapping[str, Sequence[str]] | None = None,
) -> Credentials:
    """Make a building's CA and one certificate per node (see the module docstring) in ``directory``.

    Parameters
    ----------
    directory : Path
        Created if missing (mode 0700); must not hold credentials already.
    building : str
        The building name (the second chunk of every key).
    zones : sequence of str
        The building's zones (one certificate each).
    hosts : sequence of str
        Host names or IP addresses the listening nodes (router, a plant that embeds the router) are
        reached at from other hosts; every certificate names them (with ``localhost`` and
        ``127.0.0.1``), since the connecting side checks the name it dialled.
    days : int
        Validity of the certificates.
    zone_hosts : mapping of str to sequence of str, optional
        Zone hosts (``zonempc zones``): host name -> the zones it runs; each gets a certificate
        (``zones-<host>``) whose access-control rules let it speak for exactly those zones.

    Raises
    ------
    CredentialsError
        When the directory holds credentials already or a name is invalid.
    """
    b = keys.check_name(building, "building")
    zs = [keys.check_name(z, "zone") for z in zones]
    if not zs or len(set(zs)) != len(zs):
        raise CredentialsError(f"zones must be a non-empty list of unique names, got {zs}")
    zh = {
        keys.check_name(h, "zone host"): [keys.check_name(z, "zone") for z in g]
        for h, g in (zone_hosts or {}).items()
    }
    for h, g in zh.items():
        if not g or not set(g) <= set(zs):
            raise CredentialsError(f"zone host {h!r}: its zones must be some of the building's, got {g}")
    directory = Path(directory)
    if (directory / MANIFEST).exists() or (directory / "ca.key").exists():
        raise CredentialsError(f"{directory} holds credentials already: choose a new directory")
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    all_hosts = list(dict.fromkeys([*_DEFAULT_HOSTS, *hosts]))
    now = dt.datetime.now(dt.UTC)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=days)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = _name(f"zonempc {b} CA", b)
    ca_ski = x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key())
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_usage(ca=True), critical=True)
        .add_extension(ca_ski, critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    (directory / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    _write_private(directory / "ca.key", _key_pem(ca_key))
    aki = x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski)
    for node in node_names(zs, zh):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(_name(node, b))
            .issuer_name(ca_name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_usage(ca=False), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .add_extension(_san(all_hosts), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .add_extension(aki, critical=False)
            .sign(ca_key, hashes.SHA256())
        )
        (directory / f"{node}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(directory / f"{node}.key", _key_pem(key))
    manifest = {"building": b, "zones": zs, "hosts": all_hosts, "nodes": node_names(zs, zh), "zone_hosts": zh}
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return Credentials.load(directory)


# --- a node's view -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Credentials:
    """A building's credentials directory (see the module docstring): its building and zones, and the
    files of each node."""

    directory: Path
    building: str
    zones: tuple[str, ...]
    zone_hosts: dict[str, tuple[str, ...]] = field(default_factory=dict)  # host -> its zones

    @classmethod
    def load(cls, directory: Path) -> Credentials:
        """Read ``directory/keys.json``; ``CredentialsError`` with the file's name when it is unusable."""
        directory = Path(directory)
        path = directory / MANIFEST
        try:
            doc = json.loads(path.read_text())
            b = keys.check_name(doc["building"], "building")
            zones = tuple(keys.check_name(z, "zone") for z in doc["zones"])
            zone_hosts = {
                keys.check_name(h, "zone host"): tuple(keys.check_name(z, "zone") for z in g)
                for h, g in doc.get("zone_hosts", {}).items()
            }
        except FileNotFoundError:
            raise CredentialsError(
                f"{path} not found: make the building's credentials with `zonempc keys init BUILDING`"
            ) from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CredentialsError(f"{path}: not a zonempc credentials manifest ({exc})") from None
        return cls(directory, b, zones, zone_hosts)

    @property
    def ca(self) -> Path:
        return self.directory / "ca.pem"

    def cert(self, node: str) -> Path:
        return self.directory / f"{node}.pem"

    def key(self, node: str) -> Path:
        return self.directory / f"{node}.key"

    def check(self, node: str, building: str | None = None) -> None:
        """The files ``node`` needs exist, its key is its owner's only, and the building matches.

        Raises
        ------
        CredentialsError
        """
        if building is not None and building != self.building:
            raise CredentialsError(
                f"{self.directory / MANIFEST}: the credentials are for building {self.building!r},"
                f" not {building!r}"
            )
        if node not in node_names(self.zones, self.zone_hosts):
            raise CredentialsError(
                f"{self.directory / MANIFEST}: no node {node!r} in building {self.building!r}"
                f" (nodes: {', '.join(node_names(self.zones, self.zone_hosts))})"
            )
        for path in (self.ca, self.cert(node), self.key(node)):
            if not path.is_file():
                raise CredentialsError(f"{path}: missing (the credentials of node {node!r})")
        mode = stat.S_IMODE(self.key(node).stat().st_mode)
        if mode & 0o077:
            raise CredentialsError(
                f"{self.key(node)}: readable by others (mode {mode:04o}); `chmod 600 {self.key(node)}`"
            )


# --- access control ----------------------------------------------------------------------------

_PUT: Final = ["put", "delete"]
_READ: Final = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
_SERVE: Final = ["declare_queryable", "reply"]
_TOKEN: Final = ["liveliness_token"]
MESSAGES: Final = (*_PUT, *_READ, *_SERVE, *_TOKEN)
"""Every message Zenoh's access control filters (1.x)."""


def _rule(
    rid: str, messages: Sequence[str], key_exprs: list[str], *, flow: str = "ingress"
) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": list(messages),
            "key_exprs": key_exprs}  # fmt: skip


def access_control(
    building: str, zones: Sequence[str], zone_hosts: Mapping[str, Sequence[str]] | None = None
) -> dict[str, Any]:
    """The ``access_control`` section of every node's Zenoh configuration (module docstring).

    Default "deny", and "allow" rules per subject: every node may send anything (egress), may
    subscribe and query anything of the building, and may publish, serve and declare tokens only on
    its own keys (ingress: a node refuses, on every link, what the node at the other end may not
    send; a router checks its clients, a peer its peers; what a router relays was checked where it
    entered, so the ``router`` may send everything). Zenoh's access control has no "everything but"
    (a deny rule wins over an allow rule, whatever their keys), so the rules say what each node may
    do: two rules of one key expression per zone (its keys, its token), a zone host's policy naming
    its zones' rules — the size grows as the number of zones, not as its square.
    """
    root = f"{keys.PREFIX}/{keys.check_name(building, 'building')}"
    zs = [keys.check_name(z, "zone") for z in zones]
    zh = {
        keys.check_name(h, "zone host"): [keys.check_name(z, "zone") for z in g]
        for h, g in (zone_hosts or {}).items()
    }
    plant_keys = [f"{root}/plant/**", f"{root}/scenario"]
    rules = [
        _rule("send", MESSAGES, ["**"], flow="egress"),  # each receiver checks what it gets
        _rule("read", _READ, [f"{root}/**"]),
        _rule("relay", MESSAGES, ["**"]),
        _rule("plant", [*_PUT, *_SERVE], plant_keys),
        _rule("plant-token", _TOKEN, [f"{root}/alive/plant/*"]),
        _rule("orchestrator-token", _TOKEN, [f"{root}/alive/orchestrator/*"]),
    ]
    for z in zs:
        rules.append(_rule(f"zone-{z}", _PUT, [f"{root}/zone/{z}/**"]))
        rules.append(_rule(f"zone-{z}-token", _TOKEN, [f"{root}/alive/zone/{z}"]))
    names = ("plant", "orchestrator", "router", *map(zone_node, zs), *map(host_node, zh))
    subjects = [{"id": n, "cert_common_names": [n]} for n in names]

    def policy(subject: str, *own: str) -> dict[str, Any]:
        return {"rules": ["send", "read", *own], "subjects": [subject]}

    policies = [
        policy("plant", "plant", "plant-token"),
        policy("orchestrator", "orchestrator-token"),
        policy("router", "relay"),
    ]
    policies += [policy(zone_node(z), f"zone-{z}", f"zone-{z}-token") for z in zs]
    for h, group in zh.items():
        policies.append(policy(host_node(h), *(r for z in group for r in (f"zone-{z}", f"zone-{z}-token"))))
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
