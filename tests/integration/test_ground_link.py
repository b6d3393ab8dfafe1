"""The Earth-Mars link and the ground station as processes over a real router.

Mission time is driven by a `ClockSource` in the test. Absence ("not before the light time")
is shown without sleeps: the link releases in arrival order on one key, so a probe that is due
earlier arriving first, with the message under test not before it, proves the message was held.
Probes are `LinkFrame`s with an explicit send time.
"""

from __future__ import annotations

import asyncio
import signal
import time

from common.bus import Bus
from common.clock import ClockSource
from common.durable import PublicationLog, read_history
from common.keys import RoverKeys
from common.messages import (
    Ack,
    Empty,
    HistoryReply,
    HistoryRequest,
    LinkFrame,
    Message,
    MissionStatus,
    OrbitalData,
    PriorUpdate,
    Region,
    decode,
    encode,
)
from common.readiness import wait_ready
from tests.support.patience import patient

WAIT = patient(10.0)


async def next_msg(sub) -> tuple[str, Message]:
    return await asyncio.wait_for(sub.__anext__(), WAIT)


def frame(sent_s: float, msg: Message) -> LinkFrame:
    return LinkFrame(sent_s=sent_s, payload=encode(msg))


async def test_light_time_both_ways(bus: Bus, start_service) -> None:
    keys = RoverKeys("gl1")
    rover_cmd = bus.subscribe(keys.uplinked("cmd"), Ack)
    ground_status = bus.subscribe(keys.ground_received("status"))
    proc = start_service(
        "services.link",
        "--set",
        "workspace.light_time_s=600.0",
        "--set",
        "wait_for=[]",
        rover_id="gl1",
    )
    assert not await wait_ready(bus, keys, ["link"], 20), proc.log()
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
    link = start_service("services.link", rover_id="gl2")  # mission.toml: 12 min
    ground = start_service("services.ground", rover_id="gl2")
    assert not await wait_ready(bus, keys, ["link", "ground"], 20), (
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


async def _kill(bus: Bus, keys: RoverKeys, proc, service: str) -> None:
    """kill -9, then wait until the router has dropped the dead process's token."""
    proc.signal(signal.SIGKILL)
    await asyncio.to_thread(proc.wait, WAIT)
    for _ in range(100):
        if not await bus.alive(keys.alive(service)):
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"the killed {service}'s token stayed")


def _serve_log(bus: Bus, key: str, log: PublicationLog) -> None:
    async def history(req: HistoryRequest) -> HistoryReply:
        return log.page(req)

    bus.serve(key, history, HistoryRequest)


async def test_a_killed_link_delivers_what_was_in_flight_and_what_it_missed(
    bus: Bus, start_service, tmp_path
) -> None:
    """Issue #14: messages in flight when the link is killed -9 are delivered after its restart
    at their mission time; a status the executive sent while the link was down is read from
    the executive's history and delivered one light time after it was sent; a message heard
    again (a replaying executive, the ground's history overlapping what was heard live) is
    delivered once."""
    keys = RoverKeys("gl3")
    executive = PublicationLog(
        tmp_path / "executive.journal", "t", ("downlink_status", "downlink_detections")
    )
    ground = PublicationLog(tmp_path / "ground.journal", "t", ("ground_prior",))
    _serve_log(bus, keys.executive_history, executive)
    _serve_log(bus, keys.ground_history, ground)
    for name in ("executive", "ground"):  # so the link reads their histories at start
        bus.declare_token(keys.alive(name))
    clock = ClockSource(bus, keys)

    def downlink(status: MissionStatus) -> None:  # as the executive does: logged, published
        executive.record("downlink_status", keys.downlink_status, status, status.time_s)
        bus.publish(keys.downlink_status, status)

    rover_side = bus.subscribe(keys.uplinked("prior"))
    ground_side = bus.subscribe(keys.ground_received("status"))
    args = (
        "--set", "workspace.light_time_s=600.0", "--set", "wait_for=[]",
        "--set", 'mission_id="gl3"',
        "--log-level", "DEBUG",  # downlink deliveries are logged at DEBUG
    )
    link = start_service("services.link", *args, rover_id="gl3")
    assert not await wait_ready(bus, keys, ["link"], 20), link.log()

    s1 = MissionStatus(time_s=0.0, method="bl-eto", phase="exploring", coarse_step=1)
    s2 = MissionStatus(time_s=100.0, method="bl-eto", phase="exploring", coarse_step=2)
    prior = frame(-100.0, Ack(detail="prior"))  # due at 500
    ground.record("ground_prior", keys.ground_prior, prior, 0.0)
    bus.publish(keys.ground_prior, prior)
    downlink(s1)  # due at 600
    # probes due at once, on the same keys: once they are out, the link has taken both
    bus.publish(keys.ground_prior, frame(-1e4, Ack(detail="probe-up")))
    bus.publish(keys.downlink_status, frame(-1e4, Ack(detail="probe-down")))
    assert (await next_msg(rover_side))[1].detail == "probe-up"
    assert (await next_msg(ground_side))[1].detail == "probe-down"
    deadline = time.monotonic() + WAIT  # and it journaled their delivery (logged after it)
    while link.log().count("(sent -10000.0 s)") < 2:
        assert time.monotonic() < deadline, link.log()
        await asyncio.sleep(0.05)

    await _kill(bus, keys, link, "link")
    clock.set(100.0)
    downlink(s2)  # nobody hears it: the link is down
    link = start_service("services.link", *args, rover_id="gl3")
    assert not await wait_ready(bus, keys, ["link"], 20), link.log()
    assert "restored from the journal: 4 messages taken, 2 in flight" in link.log()
    downlink(s1)  # the executive redoing a step publishes it again: taken once

    clock.set(499.0)
    bus.publish(keys.ground_prior, frame(-102.0, Ack(detail="probe-498")))
    assert (await next_msg(rover_side))[1].detail == "probe-498"  # the prior is still held
    clock.set(500.0)
    assert (await next_msg(rover_side))[1].detail == "prior"
    clock.set(600.0)
    _, got = await next_msg(ground_side)
    assert isinstance(got, MissionStatus) and got.coarse_step == 1
    clock.set(700.0)
    _, got = await next_msg(ground_side)  # one light time after it was sent, though missed
    assert isinstance(got, MissionStatus) and got.coarse_step == 2
    bus.publish(keys.downlink_status, frame(-1e4, Ack(detail="probe-end")))
    bus.publish(keys.ground_prior, frame(-1e4, Ack(detail="probe-end")))
    assert (await next_msg(ground_side))[1].detail == "probe-end"  # s1 did not come twice
    assert (await next_msg(rover_side))[1].detail == "probe-end"  # nor did the prior
    assert "taken once" in link.log()

    delivered = await read_history(
        lambda req: bus.request(keys.link_history, req, HistoryReply), "ground_received_all"
    )
    statuses = [decode(e.payload) for e in delivered]
    assert [s.coarse_step for s in statuses if isinstance(s, MissionStatus)] == [1, 2]


async def test_a_restarted_ground_station_uplinks_once_and_remembers(
    bus: Bus, start_service
) -> None:
    """Issue #14: a ground station killed -9 after it uplinked the prior and heard a status
    sends the prior again when it is back (it logged it as sent), and the link takes it once:
    the rover gets one prior; the ground rebuilds what it heard from the link's log."""
    keys = RoverKeys("gl4")
    regions = [Region(name="delta", x_min=10, x_max=30, y_min=60, y_max=80)]

    async def orbital(_: Empty) -> OrbitalData:
        return OrbitalData(regions=regions, size_m=100.0)

    bus.serve(keys.orbital, orbital, Empty)
    on_board = bus.subscribe(keys.uplinked("prior"))
    for name in ("map_server", "evaluator"):  # the link delivers once both are up
        bus.declare_token(keys.alive(name))
    mission = ("--set", 'mission_id="gl4"')
    link = start_service("services.link", *mission, rover_id="gl4")
    ground = start_service("services.ground", *mission, rover_id="gl4")
    assert not await wait_ready(bus, keys, ["link", "ground"], 20), (
        link.log() + ground.log()
    )
    _, got = await next_msg(on_board)
    assert isinstance(got, PriorUpdate)
    clock = ClockSource(bus, keys)
    heard = bus.subscribe(keys.ground_received("status"))
    bus.publish(keys.downlink_status, MissionStatus(time_s=0.0, method="fixed", phase="x"))
    bus.publish(keys.downlink_status, frame(-1e4, Ack(detail="sync")))
    assert (await next_msg(heard))[1].detail == "sync"  # the status is queued (sent at 0)
    clock.set(720.0)
    assert isinstance((await next_msg(heard))[1], MissionStatus)
    deadline = time.monotonic() + WAIT
    while "status  rover t=" not in ground.log():
        assert time.monotonic() < deadline, ground.log()
        await asyncio.sleep(0.05)

    await _kill(bus, keys, ground, "ground")
    ground = start_service("services.ground", *mission, rover_id="gl4")
    assert not await wait_ready(bus, keys, ["ground"], 20), ground.log()
    bus.publish(keys.ground_prior, frame(-1e4, Ack(detail="probe")))  # after the prior again
    assert (await next_msg(on_board))[1].detail == "probe"  # no second prior before it
    assert "prior was uplinked before, sent again" in ground.log()
    assert "read 2 messages the link had delivered" in ground.log()  # the probe, the status
    deadline = time.monotonic() + WAIT
    while "taken once" not in link.log():
        assert time.monotonic() < deadline, link.log()
        await asyncio.sleep(0.05)
    ground.signal(signal.SIGTERM)
    assert await asyncio.to_thread(ground.wait, WAIT) == 0
    assert "heard 1 statuses and 0 detections" in ground.log()  # and the sync probe: other
