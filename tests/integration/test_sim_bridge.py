"""The simulator bridge as its own process over a real router."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.bus import Bus, RemoteError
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
    Image,
    ImageTruth,
    OrbitalData,
    PointCameraReply,
    PointCameraRequest,
    RoverState,
)

RID = "sim1"
KEYS = RoverKeys(RID)


async def test_sim_bridge_serves_the_rover(bus: Bus, start_service) -> None:
    clock = bus.subscribe(KEYS.clock, ClockTick)
    truths = bus.subscribe(KEYS.image_truth, ImageTruth)
    proc = start_service("sim_bridge", rover_id=RID)
    assert not await bus.wait_alive([KEYS.alive("sim_bridge")], timeout=60), proc.log()

    pose = await bus.request(KEYS.pose, Empty(), RoverState)
    dem = await bus.request(KEYS.dem, Empty(), DemReply)
    assert dem.heights.ndim == 2 and dem.size_m == 100.0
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
