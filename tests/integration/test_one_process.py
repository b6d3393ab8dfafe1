"""A service is one process (issue 28, item 4), over the real test router.

A second session holding map_server's key (an impostor) answers the same queries as the real
map server. Before, it won 5 of 20 first-reply races against `Bus.request`; now a caller takes
only replies from the session that holds the role's claim (`common.security.claim_key`), and
both the rightful server and the launcher raise an alarm (heartbeat, log, health.json).
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from common.bus import Bus
from common.keys import RoverKeys
from common.messages import Heartbeat, PhiCReply, PhiCRequest
from common.requests import NoResponder
from common.security import claims_of
from deploy import up
from deploy.launcher import Supervisor
from tests.conftest import config_as
from tests.support.patience import patient

WAIT = patient(10.0)
RACES = 20


async def _serve(bus: Bus, keys: RoverKeys, answer: int) -> None:
    """Serve Phi_c as map_server does; the reply's ``version`` tells who answered."""

    async def handler(_req: PhiCRequest) -> PhiCReply:
        return PhiCReply(version=answer, phi=np.ones((4, 4)))

    bus.serve(keys.phi_c, handler, PhiCRequest)
    assert await bus.wait_queryable(keys.phi_c, WAIT)


async def _until(check, timeout: float = WAIT) -> bool:
    deadline = asyncio.get_running_loop().time() + timeout
    while not check():
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.05)
    return True


async def _until_async(present, n: int, timeout: float = WAIT) -> bool:
    """Until ``await present()`` lists ``n`` keys, at most ``timeout`` [s]."""
    deadline = asyncio.get_running_loop().time() + timeout
    while len(await present()) < n:
        if asyncio.get_running_loop().time() > deadline:
            return False
        await asyncio.sleep(0.05)
    return True


async def test_replies_come_only_from_the_session_that_holds_the_claim(
    endpoint: str, pki: Path
) -> None:
    keys = RoverKeys("one1")
    async with (
        Bus(config_as(endpoint, pki, "map_server"), rover="one1") as real,
        Bus(config_as(endpoint, pki, "evaluator"), rover="one1") as caller,
        Bus(config_as(endpoint, pki, "map_server"), rover="one1") as impostor,
    ):
        assert await real.claim(keys.alive("map_server")) == []
        await _serve(real, keys, answer=1)
        first = await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=WAIT)
        assert first.version == 1
        await _serve(impostor, keys, answer=666)  # serving claims the role too
        answers = [
            (await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=WAIT)).version
            for _ in range(RACES)
        ]
        assert answers == [1] * RACES
        # the impostor did answer: its replies reached the caller and were refused
        assert await _until(lambda: any(k.startswith("replies:") for k in caller.alarms))
        assert impostor.zid in caller.alarm_text()
        # the rightful server saw a second session in its role
        assert await _until(lambda: impostor.zid in real.alarm_text())


async def test_a_caller_that_looked_before_the_impostor_came_trusts_the_real_server(
    endpoint: str, pki: Path
) -> None:
    """A service reads the claims of every service it calls at start (`Service.servers`), so
    its first request made after an impostor came still goes to the real server."""
    keys = RoverKeys("one6")
    async with (
        Bus(config_as(endpoint, pki, "map_server"), rover="one6") as real,
        Bus(config_as(endpoint, pki, "evaluator"), rover="one6") as caller,
        Bus(config_as(endpoint, pki, "map_server"), rover="one6") as impostor,
    ):
        alive = keys.alive("map_server")
        await _serve(real, keys, answer=1)
        book = await caller.claims(alive)  # what Service.serve_forever does
        await _serve(impostor, keys, answer=666)
        assert await _until(lambda: impostor.zid in book.live.get(alive, {}))  # heard it
        got = await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=WAIT)
        assert got.version == 1


async def test_a_caller_that_meets_two_claims_trusts_neither(endpoint: str, pki: Path) -> None:
    """Joining after both: which one came first cannot be told, so no reply is taken."""
    keys = RoverKeys("one2")
    async with (
        Bus(config_as(endpoint, pki, "map_server"), rover="one2") as one,
        Bus(config_as(endpoint, pki, "map_server"), rover="one2") as two,
    ):
        alive = keys.alive("map_server")
        await _serve(one, keys, answer=1)
        await _serve(two, keys, answer=2)
        # both claims have reached the router before the caller's first look
        assert await _until_async(lambda: one.alive(claims_of(alive)), 2)
        async with Bus(config_as(endpoint, pki, "evaluator"), rover="one2") as caller:
            book = await caller.claims(alive)
            assert set(book.live.get(alive, {})) == {one.zid, two.zid}
            with pytest.raises(NoResponder, match="none trusted"):
                await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=2.0)


async def test_a_caller_started_by_the_launcher_trusts_the_session_it_vouches_for(
    endpoint: str, pki: Path
) -> None:
    """A service (re)started while an impostor claims beside the real server: the launcher
    read the real server's zid in its log and passes it (``bus.vouched``)."""
    keys = RoverKeys("one7")
    async with (
        Bus(config_as(endpoint, pki, "map_server"), rover="one7") as real,
        Bus(config_as(endpoint, pki, "map_server"), rover="one7") as impostor,
    ):
        await _serve(impostor, keys, answer=666)
        await _serve(real, keys, answer=1)
        config = config_as(endpoint, pki, "evaluator").model_copy(
            update={"vouched": {"map_server": real.zid}}
        )
        async with Bus(config, rover="one7") as caller:
            alive = keys.alive("map_server")
            book = await caller.claims(alive)
            assert await _until(lambda: len(book.live.get(alive, {})) == 2)  # both heard
            got = await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=WAIT)
            assert got.version == 1


async def test_a_restarted_server_is_trusted_and_an_impostor_stays_refused(
    endpoint: str, pki: Path
) -> None:
    """The impostor claimed while the real server held the role: when the real one restarts,
    the caller trusts the new session, never the impostor that was there all along."""
    keys = RoverKeys("one3")
    async with (
        Bus(config_as(endpoint, pki, "evaluator"), rover="one3") as caller,
        Bus(config_as(endpoint, pki, "map_server"), rover="one3") as impostor,
    ):
        async with Bus(config_as(endpoint, pki, "map_server"), rover="one3") as real:
            await _serve(real, keys, answer=1)
            assert (await caller.request(keys.phi_c, PhiCRequest(), PhiCReply)).version == 1
            await _serve(impostor, keys, answer=666)
            assert (await caller.request(keys.phi_c, PhiCRequest(), PhiCReply)).version == 1
        with pytest.raises(NoResponder, match="trusted"):  # only the impostor
            await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=2.0)
        async with Bus(config_as(endpoint, pki, "map_server"), rover="one3") as restarted:
            await _serve(restarted, keys, answer=2)
            got = await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=WAIT)
            assert got.version == 2


async def test_a_second_session_in_a_service_s_role_is_alarmed_on_its_heartbeat(
    bus: Bus, start_service, endpoint: str, pki: Path
) -> None:
    """A real service process (the echo service): a session with its key claims its role;
    the service's heartbeat carries the alarm the launcher logs and keeps."""
    keys = RoverKeys("one4")
    svc = start_service("tests.support.echo_service", rover_id="one4")
    assert await bus.wait_alive([keys.alive("echo")], WAIT) == []
    async with (
        Bus(config_as(endpoint, pki, "observer"), rover="one4") as launcher,
        Bus(config_as(endpoint, pki, "echo"), rover="one4") as impostor,
    ):
        beats = launcher.subscribe(keys.health("echo"), Heartbeat)
        impostor.declare_claim(keys.alive("echo"))

        async def alarmed() -> Heartbeat:
            async for _key, beat in beats:
                if beat.alarm:
                    return beat
            raise AssertionError("no heartbeat")

        beat = await asyncio.wait_for(alarmed(), WAIT)
    assert impostor.zid in beat.alarm and "echo's identity" in beat.alarm
    assert "another session holds echo's identity" in svc.log()


async def test_the_launcher_keeps_two_claims_in_health_json(
    endpoint: str, pki: Path, tmp_path: Path
) -> None:
    keys = RoverKeys("one5")
    sup = Supervisor(tmp_path)
    async with (
        Bus(config_as(endpoint, pki, "observer"), rover="one5") as launcher,
        Bus(config_as(endpoint, pki, "map_server"), rover="one5") as real,
    ):
        follow = asyncio.ensure_future(up.follow_claims(launcher, keys, sup))
        real.declare_claim(keys.alive("map_server"))
        await asyncio.sleep(0.5)
        assert sup.events == []  # one session in the role: nothing to say
        async with Bus(config_as(endpoint, pki, "map_server"), rover="one5") as impostor:
            impostor.declare_claim(keys.alive("map_server"))
            assert await _until(lambda: bool(sup.events))
        follow.cancel()
    up.record_health(tmp_path, sup.health())
    health = json.loads((tmp_path / "health.json").read_text())
    [event] = health["events"]
    assert event["service"] == "map_server" and event["event"] == "alarm"
    assert real.zid in event["alarm"] and impostor.zid in event["alarm"]
