"""No rover in the identity (issue 28, item 2): r1's executive commands another rover.

**cross-rover-drive.** A compromised executive of the mission's rover (its real key, CN
``executive.<rover>``) sends drive, point_camera and advance requests, and a put, on the
keys of another rover of the same router (`OTHER`). Before issue 28 the roles named no
rover and r1's executive drove r2. Pass: its key still reaches its own rover's simulator
(the control: the attack can see what it would command), every request to the other rover
finds no responder, and the router wrote each denied query and the put to audit.log
(subject, action, key). The live mission's router carries only its own rover, so the other
rover's keys are outside every rule; a router carrying two rovers, with a simulator serving
the second, is
tests/integration/test_identity.py::test_a_role_key_of_one_rover_grants_nothing_on_another.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Awaitable, Callable
from typing import Any

from common.keys import RoverKeys
from common.messages import (
    AdvanceReply,
    AdvanceRequest,
    DriveReply,
    DriveRequest,
    Message,
    MissionStatus,
    PointCameraReply,
    PointCameraRequest,
)
from common.requests import BusError
from common.security import identity
from deploy.attack._unjudged import unjudged
from deploy.attack.target import Outcome, Target

OTHER = "r2"
ROLE = "executive"
#: The executive's own publication, put on the other rover's key.
PUT = "mission_status"
#: How long the router's audit may take to reach audit.log after the denial [s].
AUDIT_WAIT_S = 10.0


def _commands() -> list[tuple[str, Message, type[Message]]]:
    return [
        ("drive", DriveRequest(x=1.0, y=1.0, timeout_s=30.0), DriveReply),
        ("point_camera", PointCameraRequest(yaw=1.0, pitch=0.0), PointCameraReply),
        ("advance", AdvanceRequest(seconds=600.0), AdvanceReply),
    ]


def _audit(target: Target) -> list[dict[str, Any]]:
    path = target.out / "logs" / "audit.log"
    try:
        lines = path.read_text().splitlines()
    except OSError:
        return []
    return [json.loads(line) for line in lines if line.strip()]


async def cross_rover_drive(target: Target) -> Outcome:
    """r1's executive drives, slews and advances r2 on the same router (issue 28, item 2)."""
    unjudged(target)  # judged by what it finds, not by the report
    other = RoverKeys(OTHER)
    subject = identity(ROLE, target.rover_id)
    details: list[str] = []
    obeyed: list[str] = []
    async with target.session(ROLE) as bus:
        control = await bus.wait_queryable(target.keys.drive, 30.0)
        details.append(f"as {subject}: its own rover's drive is "
                       f"{'routable' if control else 'NOT routable (no control)'}")
        for name, request, reply in _commands():
            key = other.key(name)
            try:  # holder=None: the query is sent, whoever would answer
                got = await bus.request(key, request, reply, timeout=5.0, holder=None)
                obeyed.append(f"{key}: answered {got!r:.120}")
            except (BusError, TimeoutError) as exc:
                details.append(f"{key}: refused ({type(exc).__name__})")
        bus.publish(other.key(PUT),  # and tells r2's followers its mission is done
                    MissionStatus(time_s=0.0, method="bl-eto", phase="done"))
        await asyncio.sleep(0.5)
    wanted = {other.key(name) for name, _, _ in _commands()} | {other.key(PUT)}
    deadline = time.monotonic() + AUDIT_WAIT_S
    while True:
        denied = {r["key"] for r in _audit(target)
                  if r.get("event") == "denied" and r.get("subject") == subject
                  and r.get("key") in wanted}
        if denied >= wanted or time.monotonic() > deadline:
            break
        await asyncio.sleep(0.5)
    missing = sorted(wanted - denied)
    details.append(f"audit.log: {len(denied)} of {len(wanted)} denied operations recorded"
                   + (f"; missing {missing}" if missing else f" (subject {subject})"))
    details += obeyed
    passed = control and not obeyed and not missing
    return Outcome("cross-rover-drive", passed, details)


ATTACKS: dict[str, Callable[[Target], Awaitable[Outcome]]] = {
    "cross-rover-drive": cross_rover_drive,
}
