"""The mast camera's angle space and the fine map's grid over it, in one place.

Paper Sec. IV-C: the camera turns on a sphere S^2 around the mast head, minus the part the
rover body occludes, which bounds yaw to (-135, 135) deg; pitch 0 looks at the horizon,
negative looks down, and Phi_f covers the space with 1 deg cells (270 x 180). Conventions
(docs/conventions.md): yaw counter-clockwise positive seen from above (the paper's Fig. 3b
draws it clockwise; the range is symmetric), pitch from straight down (-90 deg) to straight up
(+90 deg), which is also what the simulated mast accepts. A planner or a baseline may keep the
camera inside narrower bounds of its own (e.g. the fine planner's ``pitch_bounds_deg``).

The simulator, the executive, the planners, the map server and perception's dataset take the
range and the grid from here. Angles [deg] where the paper speaks in degrees, [rad] otherwise.
"""

from __future__ import annotations

import math

import numpy as np

#: Occlusion-free mast yaw range (paper Sec. IV-C) [deg].
YAW_MIN_DEG, YAW_MAX_DEG = -135.0, 135.0
#: Mast pitch range: straight down to straight up [deg].
PITCH_MIN_DEG, PITCH_MAX_DEG = -90.0, 90.0
#: The same bounds [rad] (the ranges are symmetric: |yaw| <= YAW_LIMIT, |pitch| <= PITCH_LIMIT).
YAW_LIMIT = math.radians(YAW_MAX_DEG)
PITCH_LIMIT = math.radians(PITCH_MAX_DEG)

#: Phi_f cell size (paper: 1 deg) [deg] and grid shape (yaw, pitch) [cells].
FINE_CELL_DEG = 1.0
FINE_SHAPE = (
    round((YAW_MAX_DEG - YAW_MIN_DEG) / FINE_CELL_DEG),
    round((PITCH_MAX_DEG - PITCH_MIN_DEG) / FINE_CELL_DEG),
)
#: Solid-angle measure of one cell in the (yaw, pitch) plane [rad^2].
FINE_CELL_AREA_RAD2 = math.radians(FINE_CELL_DEG) ** 2
#: Cell-centre angles of Phi_f along its two axes [rad]: phi_f[i, j] covers yaw in
#: [YAW_MIN_DEG + i, YAW_MIN_DEG + i + 1) deg and pitch in [PITCH_MIN_DEG + j, ... + 1) deg.
FINE_YAW = np.radians(YAW_MIN_DEG + (np.arange(FINE_SHAPE[0]) + 0.5) * FINE_CELL_DEG)
FINE_PITCH = np.radians(PITCH_MIN_DEG + (np.arange(FINE_SHAPE[1]) + 0.5) * FINE_CELL_DEG)

_HALF_CELL = math.radians(0.5 * FINE_CELL_DEG)


def clamp_to_mast(yaw: float, pitch: float) -> tuple[float, float]:
    """(yaw, pitch) [rad] moved into the mast's range (bounds included)."""
    yaw = min(max(float(yaw), math.radians(YAW_MIN_DEG)), math.radians(YAW_MAX_DEG))
    pitch = min(max(float(pitch), math.radians(PITCH_MIN_DEG)), math.radians(PITCH_MAX_DEG))
    return yaw, pitch


def fine_cell_bearing(yaw: float, pitch: float) -> tuple[float, float]:
    """A bearing (yaw, pitch) [rad] moved into the span of Phi_f's cell centres.

    A rock at the edge of an image taken near the mast's yaw limit can lie a few degrees
    beyond the grid's +-135 deg; it raises the edge cells instead of being dropped.
    """
    y_lo, y_hi = math.radians(YAW_MIN_DEG) + _HALF_CELL, math.radians(YAW_MAX_DEG) - _HALF_CELL
    p_lo, p_hi = math.radians(PITCH_MIN_DEG) + _HALF_CELL, math.radians(PITCH_MAX_DEG) - _HALF_CELL
    return min(max(yaw, y_lo), y_hi), min(max(pitch, p_lo), p_hi)
