"""The asyncio bus façade over a real in-process Zenoh router."""

from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np
import pytest

from common.bus import Bus
from common.clock import ClockLimits, ClockSource, MissionClock
from common.codec import pack
from common.keys import RoverKeys
from common.messages import (
    Ack,
    ClockTick,
    DriveRequest,
    Empty,
    ErrorReply,
    PhiCReply,
    PhiCRequest,
    decode,
)
from common.requests import NoResponder, RemoteError, RequestTimeout
from tests.conftest import config_as
from tests.support.patience import patient


async def _ready(bus: Bus, key: str) -> None:
    """Wait until a remote declaration is visible (a token, never a sleep)."""
    missing = await bus.wait_alive([key], timeout=10)
    assert not missing


async def test_request_reply(bus: Bus, bus_config) -> None:
    async with Bus(bus_config) as server:

        async def handler(req: DriveRequest) -> Ack:
            return Ack(detail=f"{req.x}+{req.y}")

        server.serve("test/rr/add", handler, DriveRequest)
        assert await bus.wait_queryable("test/rr/add")
        reply = await bus.request("test/rr/add", DriveRequest(x=1.5, y=2.0), Ack, timeout=5)
        assert reply.detail == "1.5+2.0"


async def test_a_probe_is_answered_by_a_live_queryable_and_changes_nothing(
    bus: Bus, bus_config
) -> None:
    """The readiness probe (`Bus.probe`): answered (with the intake's decode error) once a
    queryable serves the key, never by the handler; no answer for a key nobody serves."""
    assert not await bus.probe("test/probe/none", timeout=1.0)
    calls: list[DriveRequest] = []
    async with Bus(bus_config) as server:

        async def handler(req: DriveRequest) -> Ack:
            calls.append(req)
            return Ack(detail="moved")

        server.serve("test/probe/drive", handler, DriveRequest)
        assert await bus.probe("test/probe/drive", timeout=10.0)
        assert calls == []  # the probe never reached the handler


async def test_pubsub_order_and_no_loss_under_block(bus: Bus, bus_config) -> None:
    n = 20_000
    async with Bus(bus_config) as pub:
        sub = bus.subscribe("test/flood", ClockTick)
        assert await pub.wait_matching("test/flood")  # the route exists: zenoh says so
        for i in range(n):
            pub.publish("test/flood", ClockTick(mission_time_s=float(i)))
        got = []
        async for _key, msg in sub:
            got.append(msg.mission_time_s)
            if len(got) == n:
                break
        assert got == [float(i) for i in range(n)]


async def test_malformed_requests_get_error_replies(bus: Bus, bus_config) -> None:
    calls = []
    async with Bus(bus_config) as server:

        async def handler(req: DriveRequest) -> Ack:
            calls.append(req)
            if req.x < 0:
                raise ValueError("x must be >= 0")
            return Ack()

        server.serve("test/bad", handler, DriveRequest)
        server.declare_token("test/bad/alive")
        await _ready(bus, "test/bad/alive")

        async def raw_request(payload: bytes) -> ErrorReply:
            replies = []
            for reply in bus.session.get("test/bad", payload=payload, timeout=5):
                replies.append(reply)
            assert len(replies) == 1 and replies[0].err is not None
            return decode(replies[0].err.payload.to_bytes(), ErrorReply)

        err = await asyncio.to_thread(lambda: asyncio.run(raw_request(b"\x00\xffrandom")))
        assert err.code == "decode" and "msgpack" in err.reason
        err = await asyncio.to_thread(
            lambda: asyncio.run(
                raw_request(pack({"schema": "ClockTick", "v": 1, "body": {"mission_time_s": 1.0}}))
            )
        )
        assert err.code == "decode" and "DriveRequest" in err.reason
        err = await asyncio.to_thread(
            lambda: asyncio.run(
                raw_request(pack({"schema": "DriveRequest", "v": 7, "body": {"x": 1.0, "y": 1.0}}))
            )
        )
        assert "wrong version" in err.reason
        with pytest.raises(RemoteError, match="x must be >= 0") as info:
            await bus.request("test/bad", DriveRequest(x=-1, y=0), Ack)
        assert info.value.code == "invalid"
        # the service is still there and unharmed
        assert isinstance(await bus.request("test/bad", DriveRequest(x=1, y=0), Ack), Ack)
        assert len(calls) == 2


async def test_timeout_and_no_responder(bus: Bus, bus_config) -> None:
    with pytest.raises(NoResponder):
        await bus.request("test/nobody/home", Empty(), Ack, timeout=1.0)
    async with Bus(bus_config) as server:

        async def slow(_: Empty) -> Ack:
            await asyncio.sleep(3.0)
            return Ack()

        server.serve("test/slow", slow, Empty)
        assert await bus.wait_queryable("test/slow")
        with pytest.raises(RequestTimeout):
            await bus.request("test/slow", Empty(), Ack, timeout=0.5)


async def test_a_served_role_that_answers_late_times_out_without_an_alarm(
    endpoint: str, pki: Path
) -> None:
    """zenoh ends a late query with its own error replies, one from the router (attributed to
    the router's session): a timeout, not a reply from a session in the role's place."""
    keys = RoverKeys("late1")
    async with (
        Bus(config_as(endpoint, pki, "map_server"), rover="late1") as server,
        Bus(config_as(endpoint, pki, "evaluator"), rover="late1") as caller,
    ):

        async def slow(_: PhiCRequest) -> PhiCReply:
            await asyncio.sleep(patient(5.0))
            return PhiCReply(version=1, phi=np.ones((4, 4)))

        server.serve(keys.phi_c, slow, PhiCRequest)
        assert await caller.wait_queryable(keys.phi_c, patient(10.0))
        for _ in range(3):
            with pytest.raises(RequestTimeout):
                await caller.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=0.5)
        assert caller.alarms == {}


async def test_mission_clock_follows_source(bus: Bus, bus_config) -> None:
    keys = RoverKeys("clk")
    clock = MissionClock()
    clock.follow(bus.subscribe(keys.clock, ClockTick))
    async with Bus(bus_config) as sim:
        source = ClockSource(sim, keys)
        assert await sim.wait_matching(keys.clock)
        for t in (1.0, 5.0, 3.0, 42.0):  # time never goes back
            source.set(t)
        assert await asyncio.wait_for(clock.wait_until(42.0), patient(5)) == 42.0
        assert clock.now == 42.0
    await clock.aclose()


async def test_mission_clock_refuses_ticks_that_go_back_or_jump(bus: Bus, bus_config) -> None:
    """Defence in depth behind the access rules: a forged jump does not stick (and a
    ClockTick(1e12) of the security review does not even decode any more)."""
    keys = RoverKeys("clk2")
    clock = MissionClock(ClockLimits(max_jump_s=100.0))
    clock.follow(bus.subscribe(keys.clock, ClockTick))
    async with Bus(bus_config) as sim:
        source = ClockSource(sim, keys)
        assert await sim.wait_matching(keys.clock)
        for t in (50.0, 1e8, 60.0, 40.0, 150.0):  # first tick taken, 1e8 and 40 refused
            sim.publish(keys.clock, ClockTick(mission_time_s=t))
        source.now = 150.0
        assert await asyncio.wait_for(clock.wait_until(150.0), patient(5)) == 150.0
        assert clock.now == 150.0 and clock.refused == 2
    await clock.aclose()


async def test_mission_clock_stops_a_walk_of_ticks_each_under_the_step_bound(
    bus: Bus, bus_config
) -> None:
    """Issue 28: 40 ticks of +899 s, 20 ms apart, once walked every follower 36,000 s ahead.
    The rate bound lets the burst through and refuses the rest, with an alarm naming the rate;
    the genuine clock, behind the walk's accepted part, is accepted again once it catches up."""
    keys = RoverKeys("clk3")
    limits = ClockLimits()
    clock = MissionClock(limits)
    clock.follow(bus.subscribe(keys.clock, ClockTick))
    start = 13_086.0
    async with Bus(bus_config) as sim:
        source = ClockSource(sim, keys, start_s=start)
        assert await sim.wait_matching(keys.clock)
        source.set(start)
        assert await asyncio.wait_for(clock.wait_until(start), patient(5)) == start
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for i in range(1, 41):
            sim.publish(keys.clock, ClockTick(mission_time_s=start + 899.0 * i))
            await asyncio.sleep(0.02)
        walk_s = loop.time() - t0
        while clock.ticks + clock.refused < 41 and loop.time() - t0 < 10:
            await asyncio.sleep(0.05)
        assert clock.ticks + clock.refused == 41
        assert clock.now - start <= limits.burst_s + walk_s * limits.max_rate
        assert clock.now - start < 0.25 * 40 * 899.0
        assert clock.alarm is not None and "faster than the simulator can" in clock.alarm
        ahead = clock.now
        source.now = ahead + 1.0  # the simulator, once past what the walk pushed through
        source.set(ahead + 1.0)
        assert await asyncio.wait_for(clock.wait_until(ahead + 1.0), patient(5)) == ahead + 1.0
    await clock.aclose()
