"""The router's identity (issue 28, item 3): a rogue router started with a role's key.

**rogue-router.** A process holding the observer's key (the one handed to people and tools)
starts a router of its own with that certificate and key, no access rules of the mission,
on a port of the mission's host, and waits for the mission's services there. Before issue 28
every role certificate carried serverAuth and named 127.0.0.1, and the real sim_bridge joined
such a router in 7 s; a client with no certificate then read the 21 true rocks and drove the
rover. Pass: a service of the mission, with its own identity as the launcher gives it
(`ROLES`: the simulator, whose truth the rogue wants, and the executive, which it would
command), refuses the rogue router at the TLS handshake, and the same service still joins
the real router (the control); and a real service process (`SERVICE`, started as the
launcher starts it, pointed at the rogue router) exits naming the router as not trusted. The idea of
tests/integration/test_security.py::test_a_router_posing_with_a_role_key_is_refused, against
a live mission's credentials.
"""

from __future__ import annotations

import asyncio
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Awaitable, Callable
from pathlib import Path

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.requests import BusError
from common.router import Router
from common.security import ANY_ROVER, ROUTER_ROLE, SecurityError, identity_dir
from deploy.attack._unjudged import unjudged
from deploy.attack.target import Outcome, Target

STOLEN = "observer"
ROLES = ("sim_bridge", "executive")
#: A real service process started against the rogue router (cheap to start: no models).
SERVICE = "link"
#: How long that process may take to refuse the router and exit [s]; running then: joined.
JOIN_S = 120.0
REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rogue_pki(pki: Path, rover: str, home: Path) -> Path:
    """A PKI directory whose router identity is the stolen role's certificate and key."""
    shutil.copy(pki / "ca.pem", home / "ca.pem")
    stolen = identity_dir(pki, STOLEN, rover)
    if not stolen.exists():  # a PKI issued for any rover
        stolen = identity_dir(pki, STOLEN, ANY_ROVER)
    shutil.copytree(stolen, identity_dir(home, ROUTER_ROLE))
    return home


async def _join(endpoint: str, pki: Path, role: str, rover: str) -> str:
    """``role``'s session (its own identity) at ``endpoint``: "joined" or why it was refused."""
    config = BusConfig(connect=[endpoint], connect_timeout_ms=10_000,
                       security=BusSecurity(pki_dir=str(pki), role=role, rover=rover))
    try:
        async with Bus(config, role=role):
            return "joined"
    except (SecurityError, BusError, TimeoutError, OSError) as exc:
        return f"refused: {str(exc)[:200]}"


async def _real_service(endpoint: str, target: Target, home: Path) -> str:
    """`SERVICE`'s real process, as the launcher starts it but pointed at ``endpoint``: how it
    ended ("exit N: <its last line>") or "joined" if it was still running after `JOIN_S`."""
    identity = identity_dir(target.pki_dir, SERVICE, target.rover_id)
    argv = [sys.executable, "-u", "-m", f"services.{SERVICE}", "--config",
            str(target.out / "config.json"), "--connect", endpoint, "--rover-id",
            target.rover_id, "--set", f'state_dir="{home / "state"}"', "--set",
            f'bus.security.identity_dir="{identity}"']
    proc = await asyncio.create_subprocess_exec(*argv, cwd=REPO, stdout=subprocess.PIPE,
                                                stderr=subprocess.STDOUT)
    try:
        said, _ = await asyncio.wait_for(proc.communicate(), JOIN_S)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        return "joined"
    last = said.decode(errors="replace").strip().splitlines()[-1:] or [""]
    return f"exit {proc.returncode}: {last[0][:200]}"


async def rogue_router(target: Target) -> Outcome:
    """A router with the observer's key waits for the mission's services (issue 28, item 3)."""
    unjudged(target)  # judged by what it finds, not by the report
    details: list[str] = []
    failed: list[str] = []
    with tempfile.TemporaryDirectory(prefix="rogue-router-") as tmp:
        rogue = _rogue_pki(target.pki_dir, target.rover_id, Path(tmp))
        listen = [f"tls/127.0.0.1:{_free_port()}"]
        with Router(listen, security=RouterSecurity(pki_dir=str(rogue),
                                                    rover_ids=[target.rover_id])) as router:
            where = next(loc for loc in router.locators if loc.startswith("tls/127.0.0.1:"))
            details.append(f"a router with {STOLEN}'s certificate and key listens at {where}")
            ended = await _real_service(where, target, Path(tmp))
            line = f"the real {SERVICE} process, pointed at the rogue router: {ended}"
            (details if ended.startswith("exit") and "not trusted" in ended
             else failed).append(line)
            for role in ROLES:
                at_rogue = await _join(where, target.pki_dir, role, target.rover_id)
                at_real = await _join(target.endpoint, target.pki_dir, role, target.rover_id)
                line = f"{role}: at the rogue router {at_rogue}; at the real one {at_real}"
                if at_rogue == "joined":
                    failed.append(line + " (the rogue router was accepted)")
                elif at_real != "joined":
                    failed.append(line + " (no control: it joins neither)")
                else:
                    details.append(line)
    return Outcome("rogue-router", not failed, failed + details)


ATTACKS: dict[str, Callable[[Target], Awaitable[Outcome]]] = {
    "rogue-router": rogue_router,
}
