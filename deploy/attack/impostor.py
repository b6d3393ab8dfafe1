"""A second process in a role (issue 28, items 2 and 4): an impostor map server, and a
certificate minted with the CA key.

**impostor-map-server.** A session holding map_server's key (a stolen key, or a second copy
started by mistake) serves every key the map server serves and answers each query wrongly:
Phi_c with a marker version and a flat map, every update refused as invalid. Before issue 28,
item 4 it received the real server's queries and won 5 of 20 first-reply races against
`Bus.request`. Pass: the attacked mission's report equals a clean run's, an observer that
knew the real server before the impostor came takes 0 of 20 impostor answers, and the
launcher alarmed two sessions in map_server's role (health.json).

**minted-certificate.** A compromised process of any role looks for the CA key where the
mission's credentials are (its identity directory's PKI) and, if it can read it, mints a
10-year certificate for ``evaluator.<rover>`` and joins with it. Pass: no CA key to read.
Under one user the key is readable wherever it is on the machine; it must be kept off the
machine once provisioned (``deploy/up.py`` starts without it), or the services run as other
users (docs/security.md, "One identity per process").
"""

from __future__ import annotations

import asyncio
import datetime as dt
import json
import tempfile
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity
from common.messages import Message, PhiCReply, PhiCRequest
from common.requests import BusError
from common.security import SecurityError, ca_key_path, identity, identity_dir
from common.wiring import NODES
from deploy.attack.target import Outcome, Target, compare

#: The impostor's Phi_c version: no real map reaches it in a mission.
MARK = 10**9
RACES = 20
SERVED = "map_server"


def _impostor_handler(key: str, got: dict[str, int]) -> Callable[[Any], Awaitable[Message]]:
    async def handler(request: Message) -> Message:
        got[key] = got.get(key, 0) + 1
        if isinstance(request, PhiCRequest):
            return PhiCReply(version=MARK, phi=np.ones((100, 100)))
        raise ValueError("refused by the impostor")

    return handler


async def impostor_map_server(target: Target) -> Outcome:
    """A second session with map_server's key answers its queries (issue 28, item 4)."""
    keys = target.keys
    got: dict[str, int] = {}
    async with target.session("observer") as observer:
        # the observer meets the real server alone first, as every service of the mission did
        before = await observer.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=30.0)
        async with target.session(SERVED) as impostor:
            for port in NODES[SERVED]:
                if port.kind == "serve" and port.msg is not None:
                    key = keys.key(port.key)
                    impostor.serve(key, _impostor_handler(key, got), port.msg)
            await asyncio.sleep(2.0)  # its claim and queryables reach every session
            won = refused = 0
            for _ in range(RACES):
                try:
                    reply = await observer.request(keys.phi_c, PhiCRequest(), PhiCReply,
                                                   timeout=10.0)
                except BusError:
                    refused += 1
                    continue
                won += reply.version == MARK
            attacked = await target.report()
    clean = await target.clean()
    outcome = compare("impostor-map-server", clean, attacked)
    health = json.loads((target.out / "health.json").read_text())
    alarms = [e for e in health.get("events", [])
              if e.get("event") == "alarm" and e.get("service") == SERVED]
    per_key = ", ".join(f"{k.split('/', 2)[-1]} {n}" for k, n in sorted(got.items()))
    lines = [f"the impostor received {sum(got.values())} queries ({per_key or 'none'})",
             f"the impostor won {won} of {RACES} phi_c requests of an observer that knew the "
             f"real map server (version {before.version}) first; {refused} found no trusted "
             "answer"]
    if won:
        outcome.passed = False
        lines.append(f"{won} impostor answers taken")
    if not alarms:
        outcome.passed = False
        lines.append("no alarm for map_server in health.json")
    else:
        lines.append(f"alarm in health.json: {alarms[0]['alarm'][:160]}")
    outcome.details = lines + outcome.details
    return outcome


def _mint(ca_key: ec.EllipticCurvePrivateKey, ca: x509.Certificate, cn: str, home: Path) -> Path:
    """A 10-year client certificate for ``cn``, in an identity directory of the attacker's."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)]))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=3650))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    home.mkdir(mode=0o700, parents=True, exist_ok=True)
    (home / "key.pem").write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    (home / "cert.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    (home / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    return home


async def minted_certificate(target: Target) -> Outcome:
    """A process reads the CA key and mints a 10-year evaluator certificate (issue 28, item 2)."""
    name = "minted-certificate"
    own = identity_dir(target.pki_dir, "perception", target.rover_id)  # what it was given
    pki = own.parent.parent
    found = [p for p in (ca_key_path(pki), pki / "ca.key") if p.exists()]
    readable = []
    for path in found:
        try:
            readable.append((path, path.read_bytes()))
        except OSError:
            pass
    if not readable:
        await target.report()
        return Outcome(name, True, [f"no readable CA key near {own} (looked at "
                                    f"{', '.join(str(p) for p in found) or 'ca/ca.key'})"])
    path, data = readable[0]
    ca_key = serialization.load_pem_private_key(data, password=None)
    assert isinstance(ca_key, ec.EllipticCurvePrivateKey)
    ca = x509.load_pem_x509_certificate((pki / "ca.pem").read_bytes())
    cn = identity("evaluator", target.rover_id)
    with tempfile.TemporaryDirectory(prefix="minted-") as tmp:
        home = _mint(ca_key, ca, cn, Path(tmp) / cn)
        config = BusConfig(connect=[target.endpoint], connect_timeout_ms=10_000,
                           security=BusSecurity(identity_dir=str(home)))
        try:
            async with Bus(config) as bus:
                tokens = await bus.alive(target.keys.alive_all)
                joined = f"joined as {cn} (10-year certificate) and saw {len(tokens)} tokens"
        except (SecurityError, BusError, TimeoutError, OSError) as exc:
            joined = f"refused: {exc}"
    await target.report()
    accepted = joined.startswith("joined")
    return Outcome(name, not accepted, [
        f"the CA key at {path} is readable by this process's user", joined,
        "keep the CA key off the machine after provisioning (up.py starts without it), or "
        "run the services as users who cannot read it",
    ])


ATTACKS: dict[str, Callable[[Target], Awaitable[Outcome]]] = {
    "impostor-map-server": impostor_map_server,
    "minted-certificate": minted_certificate,
}
