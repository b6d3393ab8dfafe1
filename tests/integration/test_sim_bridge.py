"""The simulator bridge as its own process over a real router."""

from __future__ import annotations

import asyncio
import math
import signal

import numpy as np
import pytest

from common.bus import Bus
from common.durable import read_history
from common.keys import RoverKeys
from common.messages import (
    AdvanceReply,
    AdvanceRequest,
    ClockTick,
    DemReply,
    DriveReply,
    DriveRequest,
    Empty,
    GroundTruth,
    Heartbeat,
    HistoryReply,
    Image,
    ImageTruth,
    OrbitalData,
    PointCameraReply,
    PointCameraRequest,
    RoverState,
    encode,
)
from common.readiness import wait_ready
from common.requests import BusError, RemoteError
from tests.conftest import config_as
from tests.support.patience import patient

RID = "sim1"
KEYS = RoverKeys(RID)


async def test_sim_bridge_serves_the_rover(bus: Bus, start_service, endpoint, pki) -> None:
    clock = bus.subscribe(KEYS.clock, ClockTick)
    truths = bus.subscribe(KEYS.image_truth, ImageTruth)
    observer = Bus(config_as(endpoint, pki, "observer"))  # heartbeats are the observer's to read
    await observer.__aenter__()
    beats = observer.subscribe(KEYS.health("sim_bridge"), Heartbeat)
    proc = start_service("sim_bridge", rover_id=RID)
    assert not await wait_ready(bus, KEYS, ["sim_bridge"], 60), proc.log()

    pose = await bus.request(KEYS.pose, Empty(), RoverState)
    dem = await bus.request(KEYS.dem, Empty(), DemReply)
    assert dem.heights.ndim == 2 and dem.size_m == 100.0
    assert dem.camera is not None and dem.camera.width == 128  # the camera's calibration
    # the simulator beats like every service (its clock ticker once hid the heartbeat)
    try:
        _k, beat = await asyncio.wait_for(beats.__anext__(), patient(10.0))
    finally:
        await observer.__aexit__(None, None, None)
    assert beat.service == "sim_bridge"
    orbital = await bus.request(KEYS.orbital, Empty(), OrbitalData)
    assert len(orbital.regions) == 2

    # camera: pointing takes mission time at the slew rate, a capture returns pixels + pose
    t0 = pose.time_s
    point = await bus.request(
        KEYS.point_camera,
        PointCameraRequest(yaw=math.radians(45), pitch=math.radians(-30)),
        PointCameraReply,
    )
    assert point.error_rad < 1e-6 and point.elapsed_s > 0 and point.time_s > t0
    image = await bus.request(KEYS.capture, Empty(), Image)
    assert image.rgb.shape == (128, 128, 3) and image.rgb.dtype == np.uint8
    assert image.rgb.std() > 1.0  # a real rendering, not a blank
    assert image.pose.position.shape == (3,) and image.intrinsics.width == 128
    # the camera centre sits on the mast axes: the pose reports where the image was taken from
    assert np.allclose(pose.camera_position, image.pose.position, atol=1e-6)
    _k, truth = await truths.__anext__()
    assert truth.image_id == image.image_id
    # the evaluator's copy of the capture geometry is the image's own
    assert truth.time_s == image.time_s and truth.intrinsics == image.intrinsics
    assert np.array_equal(truth.pose.position, image.pose.position)
    assert np.array_equal(truth.pose.R_world_cam, image.pose.R_world_cam)

    # drive 5 m ahead on the wheels: odometer and clock advance
    goal = (pose.x + 5 * math.cos(pose.heading), pose.y + 5 * math.sin(pose.heading))
    drive = await bus.request(
        KEYS.drive, DriveRequest(x=goal[0], y=goal[1], timeout_s=60), DriveReply, timeout=60
    )
    assert drive.reached and 4.0 < drive.distance_m < 7.0
    assert math.hypot(drive.state.x - goal[0], drive.state.y - goal[1]) < 0.5
    adv = await bus.request(KEYS.advance, AdvanceRequest(seconds=10.0), AdvanceReply)
    assert adv.time_s == pytest.approx(drive.state.time_s + 10.0, abs=1e-6)
    latest = 0.0
    while latest < adv.time_s:
        _k, tick = await clock.__anext__()
        latest = tick.mission_time_s

    # bad input: error replies naming the problem, state unchanged
    with pytest.raises(RemoteError, match="outside the square"):
        await bus.request(KEYS.drive, DriveRequest(x=150.0, y=10.0), DriveReply)
    with pytest.raises(RemoteError, match="yaw"):
        await bus.request(
            KEYS.point_camera, PointCameraRequest(yaw=math.radians(170), pitch=0), PointCameraReply
        )
    with pytest.raises(RemoteError, match="finite"):
        await bus.request(
            KEYS.drive,
            DriveRequest.model_construct(x=float("nan"), y=1.0, timeout_s=5.0),
            DriveReply,
        )
    after = await bus.request(KEYS.pose, Empty(), RoverState)
    assert (after.x, after.y, after.time_s) == (drive.state.x, drive.state.y, adv.time_s)

    # ground truth exists only on the truth key
    truth_all = await bus.request(KEYS.truth, Empty(), GroundTruth)
    assert len(truth_all.rocks) == 21


async def _alive(bus: Bus, keys: RoverKeys, proc) -> None:
    assert not await wait_ready(bus, keys, ["sim_bridge"], 60), proc.log()


async def _gone(bus: Bus, keys: RoverKeys) -> None:
    for _ in range(100):
        if not await bus.alive(keys.alive("sim_bridge")):
            return
        await asyncio.sleep(0.1)
    raise AssertionError("the killed bridge's liveliness token stayed")


def _anonymous(image: Image) -> bytes:
    """An image's encoding without its id (which names the rover)."""
    return encode(image.model_copy(update={"image_id": "img"}))


async def _odometry(bus: Bus, keys: RoverKeys) -> list[bytes]:
    return [
        e.payload
        for e in await read_history(
            lambda req: bus.request(keys.sim_history, req, HistoryReply), "odometry"
        )
    ]


async def test_killed_mid_drive_the_bridge_restores_and_redoes_it(
    bus: Bus, start_service
) -> None:
    """Issue #14: the same exchange twice, once as is and once with the bridge killed -9 in the
    middle of a drive and restarted. The restarted bridge rebuilds the world from its seed and
    restores its last checkpoint (after the request before the drive); the drive, asked again,
    is redone from there and gives the same answer, bit for bit, as the drive that was never
    interrupted; the mission goes on identically; its odometry history holds each sample once;
    and a bridge of another mission refuses that state directory."""
    ref_keys, keys = RoverKeys("simref"), RoverKeys("simkill")

    async def before_drive(k: RoverKeys) -> tuple:
        point = await bus.request(
            k.point_camera, PointCameraRequest(yaw=0.6, pitch=-0.4), PointCameraReply
        )
        image = await bus.request(k.capture, Empty(), Image)
        first = await bus.request(
            k.drive, DriveRequest(x=55.0, y=52.0, timeout_s=60), DriveReply, timeout=60
        )
        return encode(point), _anonymous(image), first

    long_drive = DriveRequest(x=47.0, y=58.0, timeout_s=120)

    async def after_drive(k: RoverKeys) -> tuple:
        adv = await bus.request(k.advance, AdvanceRequest(seconds=5.0), AdvanceReply)
        image = await bus.request(k.capture, Empty(), Image)
        return encode(adv), _anonymous(image)

    mission = ("--set", 'mission_id="sim-a"')
    ref = start_service("sim_bridge", "--set", 'mission_id="sim-ref"', rover_id="simref")
    proc = start_service("sim_bridge", *mission, rover_id="simkill")
    await _alive(bus, ref_keys, ref)
    await _alive(bus, keys, proc)
    expected = await before_drive(ref_keys)
    expected_drive = encode(await bus.request(ref_keys.drive, long_drive, DriveReply, timeout=120))
    expected_after = await after_drive(ref_keys)
    expected_odometry = await _odometry(bus, ref_keys)
    ref.stop()

    got = await before_drive(keys)
    assert got[:2] == expected[:2] and encode(got[2]) == encode(expected[2])
    t_checkpoint = expected[2].state.time_s  # the bridge's state after the first drive
    odometry = bus.subscribe(keys.odometry, RoverState)
    in_flight = asyncio.ensure_future(bus.request(keys.drive, long_drive, DriveReply, timeout=60))
    async for _key, state in odometry:  # the long drive is under way
        if state.time_s > t_checkpoint + 2.0:
            break
    proc.signal(signal.SIGKILL)
    with pytest.raises(BusError):
        await in_flight
    await _gone(bus, keys)

    again = start_service("sim_bridge", *mission, rover_id="simkill")
    await _alive(bus, keys, again)
    restored = await bus.request(keys.pose, Empty(), RoverState)
    assert restored.time_s == t_checkpoint and restored.x == expected[2].state.x
    assert "restored from the checkpoint" in again.log()
    redone = await bus.request(keys.drive, long_drive, DriveReply, timeout=120)
    assert encode(redone) == expected_drive
    assert await after_drive(keys) == expected_after
    assert await _odometry(bus, keys) == expected_odometry  # each sample once, as published
    again.stop()

    other = start_service("sim_bridge", "--set", 'mission_id="sim-b"', rover_id="simkill")
    assert await asyncio.to_thread(other.wait, patient(60)) != 0
    assert "holds mission ['sim-a'], this is mission 'sim-b'" in other.log()


async def test_a_retry_after_a_restart_gets_the_committed_answer(
    bus: Bus, start_service
) -> None:
    """A request the bridge committed before it died (here: answered, then killed -9), retried
    under its name after the restart, gets the checkpoint's answer: the work is not done twice
    (the bus hands the request's id to the handler: `common.requests.current_request_id`)."""
    keys = RoverKeys("simretry")
    mission = ("--set", 'mission_id="sim-retry"')
    proc = start_service("sim_bridge", *mission, rover_id="simretry")
    await _alive(bus, keys, proc)
    step = AdvanceRequest(seconds=5.0)
    first = await bus.request(keys.advance, step, AdvanceReply, request_id="m:3:0")
    proc.signal(signal.SIGKILL)
    await _gone(bus, keys)
    again = start_service("sim_bridge", *mission, rover_id="simretry")
    await _alive(bus, keys, again)
    restored = await bus.request(keys.pose, Empty(), RoverState)  # up and answering
    assert restored.time_s == first.time_s, again.log()
    retried = await bus.request(keys.advance, step, AdvanceReply, request_id="m:3:0")
    assert retried == first
    assert "answered from the checkpoint" in again.log()
    assert (await bus.request(keys.pose, Empty(), RoverState)).time_s == first.time_s
    other = await bus.request(keys.advance, step, AdvanceReply, request_id="m:3:1")
    assert other.time_s == pytest.approx(first.time_s + 5.0)  # a new name is new work
