"""What `sim_bridge.simulation.Simulation` answers: the rover state, the outcome of a drive and
of a mast slew, and a captured image with its geometry; plus the argument check they share.

Units: lengths [m], angles [rad], times [s]; frames as in docs/conventions.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from common.geometry import PinholeIntrinsics


@dataclass(frozen=True, eq=False)
class RoverState:
    """Rover pose and mast state at ``time_s``.

    Attributes:
        x, y, z: body centre in the world [m].
        heading: body x-axis azimuth, counter-clockwise from +x [rad].
        roll, pitch: body attitude as Z-Y-X Euler angles, R = Rz(heading) Ry(pitch) Rx(roll)
            [rad] (pitch > 0 is nose down, roll > 0 is left side up).
        R_world_body: (3, 3) body axes as columns in the world.
        mast_yaw, mast_pitch: mast joint angles [rad] (conventions.md).
        time_s: mission time [s].
        odometer_m: path length driven since the simulation started [m].
    """

    x: float
    y: float
    z: float
    heading: float
    roll: float
    pitch: float
    R_world_body: NDArray[np.float64]
    mast_yaw: float
    mast_pitch: float
    time_s: float
    odometer_m: float

    @property
    def tilt(self) -> float:
        """Angle between the body z-axis and the world vertical [rad]."""
        return math.acos(max(-1.0, min(1.0, float(self.R_world_body[2, 2]))))


@dataclass(frozen=True, eq=False)
class DriveResult:
    """Outcome of :meth:`Simulation.drive_to`.

    Attributes:
        final: rover state at the end (braked and settled).
        target_x, target_y: the goal actually driven to (clamped inside the edge margin) [m].
        reached: the body centre came within ``arrival_tolerance_m`` of the goal.
        flipped: the drive was aborted because the body tilted beyond ``flip_limit_deg``.
        at_edge: the drive was stopped because the body centre came within the rover's
            footprint radius of the terrain's edge (a wheel beyond it tips the rover over).
        distance_m: path length driven (integrated at the control rate) [m].
        elapsed_s: mission time spent, settling included [s].
        final_error_m: distance from the body centre to the goal at the end [m].
        max_cross_track_m, mean_cross_track_m: distance of the body centre from the straight
            start-goal segment over the drive [m].
    """

    final: RoverState
    target_x: float
    target_y: float
    reached: bool
    flipped: bool
    distance_m: float
    elapsed_s: float
    final_error_m: float
    max_cross_track_m: float
    mean_cross_track_m: float
    at_edge: bool = False


@dataclass(frozen=True)
class CameraResult:
    """Outcome of :meth:`Simulation.point_camera`: achieved angles, errors and time [rad, s]."""

    yaw: float
    pitch: float
    yaw_error: float
    pitch_error: float
    elapsed_s: float


@dataclass(frozen=True, eq=False)
class Capture:
    """One camera image with its geometry.

    Attributes:
        rgb: (H, W, 3) uint8 image.
        segmentation: (H, W) int32 rock id per pixel, -1 for terrain, sky and the rover.
        camera_position: (3,) optical centre in the world [m].
        R_world_cam: (3, 3) OpenCV optical axes as columns in the world.
        intrinsics: pinhole intrinsics of the image.
        yaw, pitch: mast angles [rad].
        time_s: mission time when the image was taken [s].
        rover: rover state at capture time.
    """

    rgb: NDArray[np.uint8]
    segmentation: NDArray[np.int32]
    camera_position: NDArray[np.float64]
    R_world_cam: NDArray[np.float64]
    intrinsics: PinholeIntrinsics
    yaw: float
    pitch: float
    time_s: float
    rover: RoverState


def finite(name: str, value: float) -> float:
    """``value`` as a float; ValueError naming ``name`` when it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v
