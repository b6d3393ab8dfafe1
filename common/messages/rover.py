"""The mission clock, the rover's state and what moves it: drive, point the camera, let
time pass (published and served by the simulator bridge)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from common.clock_guard import LONGEST_REQUEST_S
from common.messages.base import Message
from common.messages.fields import (
    Angle,
    Duration,
    Finite,
    Flag,
    Metres,
    MissionTime,
    Rotation,
    Text,
    Vector3,
)


class ClockTick(Message):
    """Mission time, published by the simulator bridge whenever it advances."""

    mission_time_s: MissionTime


class RoverState(Message):
    """Body and mast state; also published as odometry."""

    VERSION: ClassVar[int] = 2  # v2: camera_position

    time_s: MissionTime
    x: Metres = Field(description="[m]")
    y: Metres = Field(description="[m]")
    z: Metres = Field(description="[m]")
    heading: Angle = Field(description="counter-clockwise from +x [rad]")
    roll: Angle = 0.0
    pitch: Angle = 0.0
    mast_yaw: Angle = Field(0.0, description="pan relative to the body [rad]")
    mast_pitch: Angle = Field(0.0, description="tilt, negative down [rad]")
    odometer_m: Finite = Field(
        0.0, ge=0.0, le=1.0e6, description="distance driven so far [m]; at most 1000 km"
    )
    R_world_body: Rotation = Field(default_factory=lambda: np.eye(3), description="(3,3)")
    camera_position: Vector3 = Field(
        description="camera optical centre in world (3,) [m]; on the mast's pan and tilt axes, "
        "so it depends on the body pose only"
    )


class DriveRequest(Message):
    x: Metres = Field(description="waypoint [m]")
    y: Metres = Field(description="waypoint [m]")
    timeout_s: Finite = Field(
        120.0,
        gt=0.0,
        le=LONGEST_REQUEST_S,
        description="mission-time budget [s]; at most 600 s (a coarse step is <= 5.5 m at "
        "0.3 m/s, ~20 s; clock followers refuse jumps over 900 s)",
    )


class DriveReply(Message):
    VERSION: ClassVar[int] = 2  # v2: flipped, at_edge

    state: RoverState
    reached: Flag
    flipped: Flag = Field(
        False, description="the body tipped over (beyond the simulator's flip limit): for good"
    )
    at_edge: Flag = Field(
        False, description="stopped at the geofence: the terrain's edge is a footprint away"
    )
    distance_m: Finite = Field(ge=0.0, le=1.0e4, description="driven for this request [m]")
    elapsed_s: Duration = Field(description="mission time spent [s]")
    tracking_error_m: Finite = Field(0.0, ge=0.0, le=1.0e4, description="max cross-track [m]")


class PointCameraRequest(Message):
    yaw: Finite = Field(
        ge=-np.pi, le=np.pi, description="mast pan relative to the body [rad], within +-pi"
    )
    pitch: Finite = Field(
        ge=-np.pi / 2, le=np.pi / 2, description="mast tilt [rad], negative down, within +-pi/2"
    )


class PointCameraReply(Message):
    yaw: Angle
    pitch: Angle
    error_rad: Finite = Field(ge=0.0, le=10.0, description="tracking error after the slew [rad]")
    elapsed_s: Duration = Field(description="mission time spent slewing [s]")
    time_s: MissionTime


class AdvanceRequest(Message):
    """Let mission time pass with the rover parked (e.g. charged planning time)."""

    seconds: Finite = Field(
        ge=0.0,
        le=LONGEST_REQUEST_S,
        description="[s]; at most 600 s (the longest charge is a plan, tens of seconds; clock "
        "followers refuse jumps over 900 s)",
    )
    reason: Text = ""


class AdvanceReply(Message):
    time_s: MissionTime
