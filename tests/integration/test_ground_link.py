"""The Earth-Mars link and the ground station as processes over a real router.

Mission time is driven by a `ClockSource` in the test. Absence ("not before the light time")
is shown without sleeps: the link releases in arrival order on one key, so a probe that is due
earlier arriving first, with the message under test not before it, proves the message was held.
Probes are `LinkFrame`s with an explicit send time.
"""

from __future__ import annotations

import asyncio
import time

from common.bus import Bus
from common.clock import ClockSource
from common.keys import RoverKeys
from common.messages import (
    Ack,
    Empty,
    LinkFrame,
    Message,
    MissionStatus,
    OrbitalData,
    PriorUpdate,
    Region,
    encode,
)

WAIT = 10.0


async def next_msg(sub) -> tuple[str, Message]:
    return await asyncio.wait_for(sub.__anext__(), WAIT)


def frame(sent_s: float, msg: Message) -> LinkFrame:
    return LinkFrame(sent_s=sent_s, payload=encode(msg))


async def test_light_time_both_ways(bus: Bus, start_service) -> None:
    keys = RoverKeys("gl1")
    rover_cmd = bus.subscribe(keys.uplinked("cmd"), Ack)
    ground_status = bus.subscribe(keys.ground_received("status"))
    proc = start_service(
        "services.ground.link",
        "--set",
        "light_time_s=600.0",
        "--set",
        "wait_for=[]",
        rover_id="gl1",
    )
    assert not await bus.wait_alive([keys.alive("link")], timeout=20), proc.log()
    clock = ClockSource(bus, keys)
    up = keys.ground_uplink("cmd")

    # at mission time 0: A (plain: sent now, due 600), X (sent -100: due 500), Z (due 0)
    bus.publish(up, Ack(detail="A"))
    bus.publish(up, frame(-100.0, Ack(detail="X")))
    bus.publish(up, frame(-1e4, Ack(detail="Z")))
    _, z = await next_msg(rover_cmd)
    assert z.detail == "Z"  # due at once; A and X were queued before it

    clock.set(499.0)
    bus.publish(up, frame(-102.0, Ack(detail="Y")))  # due 498
    assert (await next_msg(rover_cmd))[1].detail == "Y"  # X (due 500) was held
    clock.set(500.0)
    assert (await next_msg(rover_cmd))[1].detail == "X"
    clock.set(599.0)
    bus.publish(up, frame(-2.0, Ack(detail="W")))  # due 598
    assert (await next_msg(rover_cmd))[1].detail == "W"  # A (due 600) still held
    clock.set(600.0)
    assert (await next_msg(rover_cmd))[1].detail == "A"

    # downlink: status sent at 600 (the link has seen 600: it just delivered A) -> due 1200
    down = keys.downlink_status
    status = MissionStatus(time_s=600.0, method="bl-eto", phase="driving", images=7, x=3, y=4)
    bus.publish(down, status)
    bus.publish(down, frame(-1e4, Ack(detail="sync")))
    assert (await next_msg(ground_status))[1].detail == "sync"
    clock.set(1199.0)
    bus.publish(down, frame(598.0, Ack(detail="probe")))  # due 1198
    assert (await next_msg(ground_status))[1].detail == "probe"
    clock.set(1200.0)
    key, got = await next_msg(ground_status)
    assert key == keys.ground_received("status")
    assert isinstance(got, MissionStatus) and got.images == 7 and got.time_s == 600.0
    assert "light time 10.0 min" in proc.log()


async def test_ground_prior_on_board_at_start_and_status_logged(bus: Bus, start_service) -> None:
    keys = RoverKeys("gl2")
    regions = [
        Region(name="delta", x_min=10, x_max=30, y_min=60, y_max=80),
        Region(name="ridge", x_min=60, x_max=85, y_min=15, y_max=35),
    ]

    async def orbital(_: Empty) -> OrbitalData:
        return OrbitalData(regions=regions, size_m=100.0)

    bus.serve(keys.orbital, orbital, Empty)
    prior = bus.subscribe(keys.uplink_prior, PriorUpdate)
    link = start_service("services.ground.link", rover_id="gl2")  # mission.toml: 12 min
    ground = start_service("services.ground", rover_id="gl2")
    assert not await bus.wait_alive([keys.alive("link"), keys.alive("ground")], 20), (
        link.log() + ground.log()
    )
    for name in ("map_server", "evaluator"):  # the link delivers once both are up (mission.toml)
        bus.declare_token(keys.alive(name))

    _, got = await next_msg(prior)  # no clock tick at all: delivered at mission time 0
    assert [r.name for r in got.regions] == ["delta", "ridge"] and got.scale == 50.0
    deadline = time.monotonic() + WAIT  # the ground logs after it published: wait for it
    while "uplinked prior" not in ground.log():
        assert time.monotonic() < deadline, ground.log()
        await asyncio.sleep(0.05)

    clock = ClockSource(bus, keys)
    heard = bus.subscribe(keys.ground_received("status"))
    bus.publish(
        keys.downlink_status,
        MissionStatus(
            time_s=0.0, method="fixed", phase="driving", images=3, detections=1, x=12.5, y=40.0
        ),
    )
    bus.publish(keys.downlink_status, frame(-1e4, Ack(detail="sync")))
    assert (await next_msg(heard))[1].detail == "sync"  # the status is queued (sent at 0)
    clock.set(720.0)
    assert isinstance((await next_msg(heard))[1], MissionStatus)
    deadline = time.monotonic() + WAIT
    while "status  rover t=" not in ground.log():
        assert time.monotonic() < deadline, ground.log()
        await asyncio.sleep(0.05)
    line = next(x for x in ground.log().splitlines() if "status  rover t=" in x)
    # the ground stamps "heard at" with its own view of the clock, which may lag one tick
    assert "( 12.5,  40.0) m" in line and "images 3" in line and "detections 1" in line
