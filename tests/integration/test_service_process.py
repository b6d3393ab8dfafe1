"""A service as its own OS process: liveliness, error replies, SIGTERM and kill -9."""

from __future__ import annotations

import asyncio
import signal
import time
from pathlib import Path

import pytest

from common.bus import Bus
from common.keys import RoverKeys
from common.messages import Ack, ClockTick, DriveRequest, Heartbeat
from common.readiness import wait_ready
from common.requests import RemoteError
from tests.conftest import config_as
from tests.support.patience import patient


async def test_service_lifecycle_sigterm(bus: Bus, start_service) -> None:
    keys = RoverKeys("t1")
    proc = start_service("tests.support.echo_service", "--set", 'greeting="hi"')
    assert not await wait_ready(bus, keys, ["echo"], 20), proc.log()
    reply = await bus.request(keys.drive, DriveRequest(x=3, y=4), Ack)
    assert reply.detail.startswith("hi 3 4")
    with pytest.raises(RemoteError, match="outside the workspace"):
        await bus.request(keys.drive, DriveRequest(x=-3, y=4), Ack)
    assert proc.proc.poll() is None  # a bad request does not kill the service
    watch = bus.watch_alive(keys.alive("echo"))
    t0 = time.monotonic()
    proc.signal(signal.SIGTERM)
    assert proc.wait(timeout=patient(2.0)) == 0, proc.log()
    assert time.monotonic() - t0 < 2.0
    async for key, up in watch:
        if not up:
            assert key == keys.alive("echo")
            break
    log = proc.log()
    assert "active" in log and "stopping" in log and "stopped" in log


async def test_liveliness_delete_on_kill9(bus: Bus, start_service) -> None:
    keys = RoverKeys("t2")
    proc = start_service("tests.support.echo_service", rover_id="t2")
    assert not await wait_ready(bus, keys, ["echo"], 20), proc.log()
    watch = bus.watch_alive(keys.alive("echo"))
    proc.signal(signal.SIGKILL)
    t0 = time.monotonic()
    async for _key, up in watch:
        if not up:
            break
    assert time.monotonic() - t0 < 5.0
    assert await bus.alive(keys.alive_all) == []


def test_bad_config_exits_nonzero(start_service) -> None:
    proc = start_service("tests.support.echo_service", "--set", "bus.lease_ms=-5")
    assert proc.wait(timeout=patient(20)) == 2
    assert "bad configuration" in proc.log()


async def test_a_walked_clock_raises_the_alarm_on_the_service_s_heartbeat(
    bus: Bus, endpoint: str, pki: Path, start_service
) -> None:
    """Issue 28, item 5: the walk of +899 s ticks is refused by a real service's clock, and the
    alarm, with its cause, reaches the health channel (its heartbeat) and its log."""
    keys = RoverKeys("t3")
    proc = start_service("tests.support.echo_service", rover_id="t3")
    assert not await wait_ready(bus, keys, ["echo"], 20), proc.log()
    start = 13_086.0
    assert await bus.wait_matching(keys.clock)
    for _ in range(100):  # until the service has heard the first tick (it answers with it)
        bus.publish(keys.clock, ClockTick(mission_time_s=start))
        reply = await bus.request(keys.drive, DriveRequest(x=1, y=1), Ack)
        if reply.detail.endswith(f"t={start:g}"):
            break
        await asyncio.sleep(0.05)
    async with Bus(config_as(endpoint, pki, "observer")) as observer:
        beats = observer.subscribe(keys.health("echo"), Heartbeat)
        for i in range(1, 41):
            bus.publish(keys.clock, ClockTick(mission_time_s=start + 899.0 * i))
            await asyncio.sleep(0.02)

        async def alarm() -> str:
            async for _key, beat in beats:
                if beat.alarm:
                    return beat.alarm
            return ""

        text = await asyncio.wait_for(alarm(), patient(10))
    assert text.startswith("clock alarm: 3 ticks in a row refused"), text
    assert "faster than the simulator can" in text and "restart" not in text
    assert "clock alarm" in proc.log()
