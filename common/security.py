"""Who may connect and what each may do: mutual TLS by role, access rules from the wiring.

**Authentication.** Every link is TLS with client certificates (mutual TLS). A per-deployment
certificate authority (ECDSA P-256, made with the `cryptography` package) signs one
certificate per process identity, whose common name (CN) names the role and the rover
(`identity`: ``perception.r1``; the router is ``router``; ``<role>.*`` is an identity for any
rover, which only a router carrying any rover accepts: the test suite). Certificates are
short-lived (`CERT_DAYS`, configurable). Only the provisioning step (`ensure_pki`, run as
``python -m deploy.pki init``) reads the CA key; `check_pki` says what it would do without
reading it. A process reads only its own identity directory (`credentials_at`) and refuses to
start without it. Layout of a PKI directory::

    ca.pem                    CA certificate (every process trusts it)
    ca/ca.key                 CA private key (directory 0700, key 0600; only to issue
                              certificates: keep it off rovers)
    ids/<role>.<rover>/       one identity, 0700: ca.pem, cert.pem (CN = <role>.<rover>),
                              key.pem (0600)
    ids/router/               the router's (a server certificate naming its hosts)

**Authorisation.** The router enforces Zenoh's ``access_control`` with ``default_permission:
deny``. Its rules are generated (`acl_config`) from the roles of `common.wiring` and nothing
else: a role may put only where it publishes, declare a subscriber and receive only where it
subscribes, declare a queryable, receive queries and reply only where it serves, query and
receive replies only where it calls, hold only its own liveliness token (the ROS 2 bridge also
its node's and publishers' tokens in the ROS graph), and watch tokens only if it waits for
services (a ROS 2 viewer: the ROS graph). Replies on a key come only from its one server:
nobody can answer in a service's place. Ground truth is the evaluator's alone; the observer
reads every other published key and the read-only queries, and commands nothing.

Pure module: it writes files and builds configuration dicts; `common.bus` applies them.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import ipaddress
import json
import os
import shutil
import socket
import ssl
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.keys import RoverKeys
from common.wiring import KEYS, Port, Role, chunks_intersect, roles, server_of

ROUTER_ROLE = "router"
#: The rover of an identity valid on every rover (CN ``<role>.*``): only a router carrying any
#: rover (``rover_ids=["*"]``, the test suite) lists such subjects.
ANY_ROVER = "*"
#: The rover a process without one configured authenticates for.
DEFAULT_ROVER = "r1"
#: Hosts the router's certificate names by default (clients verify the name they dial).
LOCAL_HOSTS: tuple[str, ...] = ("127.0.0.1", "localhost")
#: Validity of an identity's certificate [days]: short, so a leaked key (or a certificate
#: minted with a stolen CA key for one mission) stops working on its own; `ensure_pki` re-issues
#: one that has less than `RENEW_FRACTION` of its life left.
CERT_DAYS = 7
RENEW_FRACTION = 0.3
CA_DAYS = 3650
#: Only the router proves itself as a server: its certificate alone is for serverAuth and names
#: the hosts clients dial; a role certificate is for clientAuth only and names no host, so a
#: process holding a role's key cannot pose as the router (a client's TLS refuses a server
#: certificate without serverAuth, and checks the dialled name).
SERVER_ROLES: tuple[str, ...] = (ROUTER_ROLE,)
_SERVER_EKU = (ExtendedKeyUsageOID.SERVER_AUTH,)
_CLIENT_EKU = (ExtendedKeyUsageOID.CLIENT_AUTH,)


class SecurityError(Exception):
    """Credentials missing, unreadable, expired or refused; the text says what to do."""


@dataclass(frozen=True)
class Credentials:
    """File paths of one identity's credentials (``role`` is its CN, e.g. ``perception.r1``)."""

    role: str
    ca: Path
    cert: Path
    key: Path


def identity(role: str, rover: str) -> str:
    """The CN of ``role`` on ``rover``: ``perception.r1``; the router's is ``router``."""
    return ROUTER_ROLE if role == ROUTER_ROLE else f"{role}.{rover}"


def identity_dir(pki: str | Path, role: str, rover: str = DEFAULT_ROVER) -> Path:
    """The directory of ``role``'s identity on ``rover``: the only path its process is given."""
    return Path(pki) / "ids" / identity(role, rover)


def ca_key_path(pki: str | Path) -> Path:
    """Where the CA's private key lives: read by `ensure_pki` (provisioning) alone. A PKI made
    before issue 28 keeps it beside ca.pem; it is used there, not moved (processes of older
    code may share the directory)."""
    key, legacy = Path(pki) / "ca" / "ca.key", Path(pki) / "ca.key"
    return legacy if legacy.exists() and not key.exists() else key


# ------------------------------------------------------------------------------------------
# the certificate authority


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_private(path: Path, key: ec.EllipticCurvePrivateKey) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )
    tmp = path.with_suffix(".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    tmp.replace(path)


def _write_public(path: Path, cert: x509.Certificate) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    tmp.replace(path)


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(names)


def _issue_ca(pki: Path, name: str) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=CA_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    home = pki / "ca"
    home.mkdir(mode=0o700, parents=True, exist_ok=True)
    _write_private(home / "ca.key", key)
    _write_public(pki / "ca.pem", cert)
    return cert, key


def issue_role(
    pki: Path,
    role: str,
    hosts: Iterable[str] = (),
    days: int = CERT_DAYS,
    server: bool | None = None,
    rover: str = DEFAULT_ROVER,
) -> Credentials:
    """(Re)issue the key and certificate of ``role`` on ``rover`` (CN `identity`), signed by the
    PKI's CA, into its own 0700 directory (with a copy of ca.pem: the process needs nothing
    else). A server certificate (``server``, default: ``role in SERVER_ROLES``) is for
    serverAuth and names ``hosts`` (at least one); any other is for clientAuth only and names
    none. Reads the CA key: provisioning only."""
    if not role or not role.replace("_", "").replace("-", "").isalnum():
        raise SecurityError(f"role {role!r}: letters, digits, '_' and '-' only")
    if rover != ANY_ROVER and (not rover or not rover.replace("_", "").replace("-", "").isalnum()):
        raise SecurityError(f"rover {rover!r}: letters, digits, '_' and '-' only")
    server = role in SERVER_ROLES if server is None else server
    names = tuple(hosts) if server else ()
    if server and not names:
        raise SecurityError(f"{role}: a server certificate must name the hosts clients dial")
    ca_cert, ca_key = _load_ca(pki)
    key = ec.generate_private_key(ec.SECP256R1())
    now = _now()
    builder = (
        x509.CertificateBuilder()
        .subject_name(
            x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity(role, rover))])
        )
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(list(_SERVER_EKU if server else _CLIENT_EKU)), critical=True
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if names:
        builder = builder.add_extension(_san(names), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    home = identity_dir(pki, role, rover)
    home.mkdir(mode=0o700, parents=True, exist_ok=True)
    home.chmod(0o700)
    _write_private(home / "key.pem", key)
    _write_public(home / "cert.pem", cert)
    _write_public(home / "ca.pem", ca_cert)
    return credentials_at(home)


def _load_ca(pki: Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    try:
        cert = x509.load_pem_x509_certificate((pki / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key(ca_key_path(pki).read_bytes(), password=None)
    except FileNotFoundError as exc:
        raise SecurityError(
            f"{pki}: no certificate authority (ca.pem + ca/ca.key) to issue certificates with; "
            "the CA key is kept where `python -m deploy.pki init` ran"
        ) from exc
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise SecurityError(f"{ca_key_path(pki)} is not an EC private key")
    return cert, key


def credentials_at(home: str | Path) -> Credentials:
    """The credential files of the identity directory ``home`` (not checked: `credentials`)."""
    home = Path(home)
    return Credentials(home.name, home / "ca.pem", home / "cert.pem", home / "key.pem")


def role_paths(pki: Path, role: str, rover: str = DEFAULT_ROVER) -> Credentials:
    return credentials_at(identity_dir(pki, role, rover))


def _needs_issue(
    pki: Path,
    role: str,
    hosts: tuple[str, ...],
    server: bool = False,
    rover: str = DEFAULT_ROVER,
) -> str | None:
    """Why the identity of ``role`` on ``rover`` must be (re)issued, or None if it is good: a
    server certificate must name ``hosts``; a client certificate must be for clientAuth only.
    Reads certificates only, never the CA key."""
    paths = role_paths(pki, role, rover)
    if not (paths.cert.exists() and paths.key.exists() and paths.ca.exists()):
        return "missing"
    if (paths.cert.parent.stat().st_mode & 0o077) or (paths.key.stat().st_mode & 0o077):
        return "readable by others"
    cert = x509.load_pem_x509_certificate(paths.cert.read_bytes())
    ca_bytes = (pki / "ca.pem").read_bytes()
    if paths.ca.read_bytes() != ca_bytes:
        return "holds another CA certificate"
    ca = x509.load_pem_x509_certificate(ca_bytes)
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, Exception):
        return "signed by another CA"
    left = cert.not_valid_after_utc - _now()
    if left < RENEW_FRACTION * (cert.not_valid_after_utc - cert.not_valid_before_utc):
        return "expiring"
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    if not cn or cn[0].value != identity(role, rover):
        return "names another identity"
    try:
        eku = set(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
    except x509.ExtensionNotFound:
        eku = set()
    if eku != set(_SERVER_EKU if server else _CLIENT_EKU):
        return "server certificate not for serverAuth only" if server else "not client-only"
    if not server:
        return None
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return "no subject alternative names"
    named = {str(n.value) for n in san}
    if not set(hosts) <= named:
        return f"does not name {sorted(set(hosts) - named)}"
    return None


@contextlib.contextmanager
def _locked(pki: Path) -> Iterator[None]:
    """An exclusive lock on the PKI directory (missions of a study start side by side)."""
    pki.mkdir(parents=True, exist_ok=True)
    with open(pki / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _wanted(
    role_names: Iterable[str] | None, rovers: Iterable[str]
) -> list[tuple[str, str]]:
    """(role, rover) of every identity a PKI must hold: each role on each rover, the router."""
    names = sorted(set(role_names if role_names is not None else roles()) - {ROUTER_ROLE})
    return [(ROUTER_ROLE, DEFAULT_ROVER)] + [(r, v) for v in rovers for r in names]


def check_pki(
    pki: str | Path,
    role_names: Iterable[str] | None = None,
    router_hosts: Iterable[str] = LOCAL_HOSTS,
    rovers: Iterable[str] = (DEFAULT_ROVER,),
    server_roles: Iterable[str] = SERVER_ROLES,
) -> list[str]:
    """What `ensure_pki` would issue (``"<identity>: <why>"``), found without reading the CA
    key: the launcher's check before it starts anything (docs/security.md)."""
    pki = Path(pki)
    if not (pki / "ca.pem").exists():
        return ["ca: missing"]
    hosts, servers = tuple(router_hosts), set(server_roles)
    out = []
    for role, rover in _wanted(role_names, rovers):
        why = _needs_issue(pki, role, hosts, role in servers, rover)
        if why is not None:
            out.append(f"{identity(role, rover)}: {why}")
    return out


def ensure_pki(
    pki: str | Path,
    role_names: Iterable[str] | None = None,
    router_hosts: Iterable[str] = LOCAL_HOSTS,
    ca_name: str = "bl-eto deployment CA",
    server_roles: Iterable[str] = SERVER_ROLES,
    rovers: Iterable[str] = (DEFAULT_ROVER,),
    days: int = CERT_DAYS,
) -> list[str]:
    """The provisioning step (``python -m deploy.pki init``; the only reader of the CA key):
    create the CA if there is none and every identity (each role on each of ``rovers``, and
    the router) that is missing, expiring, signed by another CA or of the wrong kind
    (`issue_role`: only ``server_roles`` hold server certificates, naming ``router_hosts``);
    returns what was issued (``"<identity>: <why>"``). Safe to call from several processes at
    once. Credentials of the layout before issue 28 (``roles/``) are left alone: processes of
    older code may still use them (`deploy.pki show` names them, to be removed by hand)."""
    pki = Path(pki)
    issued: list[str] = []
    with _locked(pki):
        if not (pki / "ca.pem").exists():
            if ca_key_path(pki).exists():
                raise SecurityError(f"{pki}: a CA key without ca.pem; restore it or rotate")
            if (pki / "ids").exists():  # identities of a lost CA are useless
                shutil.rmtree(pki / "ids")
            _issue_ca(pki, ca_name)
            issued.append("ca: missing")
        hosts = tuple(router_hosts)
        servers = set(server_roles)
        for role, rover in _wanted(role_names, rovers):
            server = role in servers
            why = _needs_issue(pki, role, hosts, server, rover)
            if why is not None:
                issue_role(pki, role, hosts, days=days, server=server, rover=rover)
                issued.append(f"{identity(role, rover)}: {why}")
    return issued


def zenoh_client_file(
    pki: str | Path, role: str, endpoint: str, rover: str = DEFAULT_ROVER
) -> Path:
    """Write ``<pki>/zenoh-<role>.json5``: a zenoh client configuration with the credentials of
    ``role`` on ``rover``, for tools that take a config file (e.g. the ``zenoh`` CLI's
    ``--config``)."""
    cred = role_paths(Path(pki).resolve(), role, rover)
    conf = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tls": tls_connect_config(cred)}},
    }
    path = Path(pki) / f"zenoh-{role}.json5"
    path.write_text(json.dumps(conf, indent=1) + "\n")
    return path


def _checked(paths: Credentials, who: str, fix: str) -> Credentials:
    for what, path in (("certificate", paths.cert), ("private key", paths.key),
                       ("CA certificate", paths.ca)):
        if not path.is_file():
            raise SecurityError(f"mutual TLS: no {what} for {who} at {path}. {fix}")
        if not os.access(path, os.R_OK):
            raise SecurityError(f"mutual TLS: {path} is not readable by this user")
    return paths


def credentials(pki: str | Path, role: str, rover: str = DEFAULT_ROVER) -> Credentials:
    """The credential files of ``role`` on ``rover`` in a PKI directory (an identity for any
    rover, ``<role>.*``, if the PKI holds that instead), checked to exist and be readable;
    `SecurityError` with the fix otherwise (nothing here falls back to an insecure
    connection)."""
    home = identity_dir(pki, role, rover)
    anywhere = identity_dir(pki, role, ANY_ROVER)
    if not home.exists() and anywhere.exists():
        home = anywhere
    return _checked(
        credentials_at(home),
        f"role {role!r} on rover {rover} ({home.name})",
        f"Start the mission with `python deploy/up.py` (it provisions the credentials), or "
        f"create them with `python -m deploy.pki init --pki {Path(pki)} --rover-id {rover}`, "
        "or pass --insecure to run without authentication.",
    )


def identity_credentials(home: str | Path) -> Credentials:
    """The credentials of the identity directory ``home`` (what up.py passes a service),
    checked to exist and be readable."""
    return _checked(
        credentials_at(home), f"identity {Path(home).name!r}",
        "up.py passes each service its own identity directory.",
    )

# ------------------------------------------------------------------------------------------

# zenoh configuration


def tls_connect_config(cred: Credentials) -> dict[str, Any]:
    """``transport/link/tls`` of a client that presents ``cred`` and trusts the CA."""
    return {
        "root_ca_certificate": str(cred.ca),
        "enable_mtls": True,
        "connect_private_key": str(cred.key),
        "connect_certificate": str(cred.cert),
        "verify_name_on_connect": True,
    }


def tls_listen_config(cred: Credentials) -> dict[str, Any]:
    """``transport/link/tls`` of the router: its certificate, clients must present one."""
    return {
        "root_ca_certificate": str(cred.ca),
        "enable_mtls": True,
        "listen_private_key": str(cred.key),
        "listen_certificate": str(cred.cert),
    }


def _rule(rule_id: str, flows: list[str], messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": sorted(set(keys)),
    }


def port_grants(
    port: Port, keys: RoverKeys, subscriptions: Iterable[str] = ()
) -> list[tuple[str, str, str]]:
    """(flow, message, key expression) a port needs at the router, seen from the role's link:
    ingress is what the role sends, egress what the router hands it.

    A publisher must also hear of the subscriptions that match its key (``subscriptions``,
    every subscriber's declared key expression, wildcards included): a declared zenoh
    publisher stops sending when it believes nobody listens. That grant is knowledge that a
    subscription exists, never data. A caller likewise hears of the queryables of its keys, so
    it can wait until a request is routable (`Bus.wait_queryable`, the readiness rule).
    """
    if port.kind in ("watch", "graph"):
        expr = keys.alive_all if port.kind == "watch" else keys.key(port.key)
        return [
            ("ingress", "declare_liveliness_subscriber", expr),
            ("ingress", "liveliness_query", expr),
            ("egress", "liveliness_token", expr),
            ("egress", "reply", expr),
        ]
    expr = keys.key(port.key)
    if port.kind == "token":
        return [("ingress", "liveliness_token", expr)]
    heard = sorted({expr, *(e for e in subscriptions if chunks_intersect(e, expr))})
    return {
        "pub": [("ingress", "put", expr), *(("egress", "declare_subscriber", e) for e in heard)],
        "sub": [("ingress", "declare_subscriber", expr), ("egress", "put", expr)],
        "serve": [
            ("ingress", "declare_queryable", expr),
            ("egress", "query", expr),
            ("ingress", "reply", expr),
        ],
        "call": [
            ("ingress", "query", expr),
            ("egress", "reply", expr),
            ("egress", "declare_queryable", expr),
        ],
    }[port.kind]


def subscription_exprs(table: dict[str, Role], keys: RoverKeys) -> list[str]:
    """Every key expression some role declares a subscriber on."""
    exprs = {keys.key(p.key) for r in table.values() for p in r.ports if p.kind == "sub"}
    exprs |= {keys.scoped(scope, path) for r in table.values() for scope, path in
              r.extra_subscriptions}
    return sorted(exprs)


def claim_key(alive_key: str, zid: str) -> str:
    """The token by which one session claims a role: its liveliness key and the session's
    zid (``rover/r1/alive/map_server/<zid>``). zenoh merges tokens of one key from several
    sessions into one, so the role's own token cannot show a second holder; claims can."""
    return f"{alive_key}/{zid}"


def claims_of(alive_key: str) -> str:
    """The key expression of every claim on the role of ``alive_key``."""
    return f"{alive_key}/*"


_SERVERS: dict[str, tuple[str, str] | None] = {}


def serving_identity(key: str) -> tuple[str, str] | None:
    """(role, rover) of the service of the wiring table that serves the concrete ``key``
    (``rover/r1/map/phi_c`` -> ``("map_server", "r1")``), None for a key no service serves
    (a test's own keys, the admin space)."""
    if key in _SERVERS:
        return _SERVERS[key]
    chunks = key.split("/")
    found: tuple[str, str] | None = None
    if len(chunks) > 2 and chunks[0] in ("rover", "ground"):
        with contextlib.suppress(ValueError):
            keys = RoverKeys(chunks[1])
            for name, role in roles().items():
                if any(p.kind == "serve" and chunks_intersect(keys.key(p.key), key)
                       for p in role.ports):
                    found = (name, chunks[1])
                    break
    if len(_SERVERS) < 4096:
        _SERVERS[key] = found
    return found


def _watching(expr: str) -> list[Grant]:
    return [
        ("ingress", "declare_liveliness_subscriber", expr),
        ("ingress", "liveliness_query", expr),
        ("egress", "liveliness_token", expr),
        ("egress", "reply", expr),
    ]


def role_grants(
    role: Role, keys: RoverKeys, table: dict[str, Role] | None = None
) -> list[tuple[str, str, str]]:
    """Every (flow, message, key expression) ``role`` is allowed, from the ports of the roles
    (``table``, default: the wiring's) alone.

    Claims (issue 28, item 4): a role with a token holds its own claims and watches them (a
    second session with its key is seen); a caller watches the claims of each service it
    calls (it accepts replies only from the claiming session); a role that watches tokens
    watches every claim (the launcher sees a role held twice).
    """
    subscriptions = subscription_exprs(table if table is not None else roles(), keys)
    grants = [g for port in role.ports for g in port_grants(port, keys, subscriptions)]
    if role.token:
        grants.append(("ingress", "liveliness_token", keys.alive(role.name)))
        grants.append(("ingress", "liveliness_token", claims_of(keys.alive(role.name))))
        grants += _watching(claims_of(keys.alive(role.name)))
        beat = keys.health(role.name)
        grants.append(("ingress", "put", beat))
        grants += [
            ("egress", "declare_subscriber", e)
            for e in sorted({beat, *(e for e in subscriptions if chunks_intersect(e, beat))})
        ]
    servers: set[str] = set()
    stands_in: set[str] = set()
    for port in role.ports:
        if port.kind in ("call", "serve"):
            with contextlib.suppress(LookupError):
                (servers if port.kind == "call" else stands_in).add(server_of(port.key))
    for server in sorted(stands_in - {role.name}):  # a test role serving a service's key
        grants.append(("ingress", "liveliness_token", claims_of(keys.alive(server))))
    for server in sorted(servers - {role.name}):
        grants += _watching(claims_of(keys.alive(server)))
    if any(p.kind == "watch" for p in role.ports):
        grants += _watching(claims_of(keys.alive_all))
    for scope, path in role.extra_subscriptions:
        grants.append(("ingress", "declare_subscriber", keys.scoped(scope, path)))
    return grants


Grant = tuple[str, str, str]  # (flow, message, key expression)


def acl_config(
    rover_ids: Iterable[str] = (DEFAULT_ROVER,),
    extra: dict[str, Role] | None = None,
    extra_grants: dict[str, list[Grant]] | None = None,
) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny, one subject per identity (a
    role on a rover: its certificate's CN, `identity`) and one allow rule per (identity, flow,
    message) with that rover's key expressions: a role's key for rover r1 grants nothing on
    r2.

    ``rover_ids`` are the rovers this router carries ("*" for any, as the test suite does: its
    identities are ``<role>.*``); ``extra`` adds roles beyond the wiring table and
    ``extra_grants`` raw grants (both only for test support: a deployment's rules come from
    the wiring table alone).
    """
    table = {**roles(), **(extra or {})}
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    for rover in rover_ids:
        keys = RoverKeys.any_rover() if rover == ANY_ROVER else RoverKeys(rover)
        for name, role in sorted(table.items()):
            who = identity(name, rover)
            by_kind: dict[tuple[str, str], list[str]] = {}
            for flow, message, expr in role_grants(role, keys, table):
                by_kind.setdefault((flow, message), []).append(expr)
            for flow, message, expr in (extra_grants or {}).get(name, []):
                by_kind.setdefault((flow, message), []).append(expr)
            ids = []
            for (flow, message), exprs in sorted(by_kind.items()):
                rule_id = f"{who}:{flow}:{message}"
                rules.append(_rule(rule_id, [flow], [message], exprs))
                ids.append(rule_id)
            subjects.append({"id": who, "cert_common_names": [who]})
            if ids:
                policies.append({"id": who, "rules": ids, "subjects": [who]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def acl_table(rover_id: str = "<id>") -> list[tuple[str, str, str, str]]:
    """(role, kind, key, what) rows for docs/security.md."""
    keys = RoverKeys(rover_id)
    rows = []
    for name, role in roles().items():
        for port in role.ports:
            if port.kind == "watch":
                rows.append((name, "watch", keys.alive_all, "liveliness of the services"))
            elif port.kind == "graph":
                rows.append((name, "watch", keys.key(port.key), KEYS[port.key].doc))
            else:
                rows.append((name, port.kind, keys.key(port.key), KEYS[port.key].doc))
        if role.token:
            rows.append((name, "token", keys.alive(name), "its own liveliness token"))
            rows.append((name, "token", claims_of(keys.alive(name)),
                         "its session's claim on the role (and sees any other's)"))
            rows.append((name, "pub", keys.health(name), "its own heartbeat"))
        servers = sorted({server_of(p.key) for p in role.ports if p.kind == "call"} - {name})
        for server in servers:
            rows.append((name, "watch", claims_of(keys.alive(server)),
                         "which session holds the service it calls"))
        if any(p.kind == "watch" for p in role.ports):
            rows.append((name, "watch", claims_of(keys.alive_all), "every role's claims"))
        for scope, path in role.extra_subscriptions:
            rows.append((name, "declare sub", keys.scoped(scope, path), "receives per key"))
    return rows


# ------------------------------------------------------------------------------------------
# a check before joining the network


def probe(endpoint: str, cred: Credentials, timeout_s: float = 3.0) -> bool:
    """Try the TLS handshake with ``cred`` against a ``tls/host:port`` router.

    Returns False when nothing listens there yet (the caller may wait for the router);
    raises `SecurityError` naming the reason when the router is there but the credentials
    are refused either way (wrong CA, a certificate the router does not accept, a router
    certificate that does not name the host). zenoh itself would only retry silently.
    """
    proto, _, address = endpoint.partition("/")
    if proto != "tls":
        raise SecurityError(f"mutual TLS needs a tls/ endpoint, got {endpoint!r}")
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    context = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=str(cred.ca))
    context.load_cert_chain(str(cred.cert), str(cred.key))
    try:
        raw = socket.create_connection((host, int(port)), timeout=timeout_s)
    except (ConnectionRefusedError, TimeoutError, OSError):
        return False
    try:
        with context.wrap_socket(raw, server_hostname=host) as tls:
            tls.settimeout(0.3)
            try:  # TLS 1.3: a refused client certificate shows up as an alert on first read
                tls.recv(1)
            except TimeoutError:
                pass
            except ssl.SSLError as exc:
                raise SecurityError(
                    f"router at {endpoint} refused role {cred.role!r}'s certificate "
                    f"({exc.reason or exc}): is it from this deployment's CA ({cred.ca})?"
                ) from exc
    except ssl.SSLCertVerificationError as exc:
        raise SecurityError(
            f"router at {endpoint} is not trusted: {exc.verify_message} "
            f"(checked against {cred.ca})"
        ) from exc
    except ssl.SSLError as exc:
        raise SecurityError(f"TLS with the router at {endpoint} failed: {exc}") from exc
    except OSError:
        return False
    return True
