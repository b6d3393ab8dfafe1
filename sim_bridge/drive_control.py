"""The rover's drive controller and hazard detour, as pure functions: state in, command out.

Paper Sec. IV-A: the rover is controlled "by corner wheel axle angle and wheel velocity ...
similar to that of a car"; Sec. I: a rover's onboard hazard avoidance (AutoNav) keeps it off
rocks whatever the explorer asks. `sim_bridge.simulation.Simulation.drive_to` plans its legs
with `drive_legs` once per drive and calls `drive_step` at every control tick:

1. `outside_keep_outs`: a goal inside a rock's keep-out disc is moved to the disc's edge.
2. `hazard_detour`: a detour point beside every rock whose keep-out the straight drive crosses.
   `drive_legs` chains 1 and 2 into the list of points the rover drives through.
3. `drive_step`: one control tick. It passes a detour point, or ends the drive (`Stop`: arrived,
   flipped, at the geofence, budget spent), or commands the wheels through 4-6:
4. `pursuit`: pure-pursuit curvature towards the current point, or a point turn when the point
   is too far off the heading (with hysteresis) -> body twist (v, omega).
5. `wheel_commands`: body twist -> corner steering angles and six wheel rates.
6. `slew_steering`: the steering servos move at most their rate per tick; the wheels wait while
   a corner is still far from its angle.

`DriveTrack` measures the drive (path length, cross-track distance) for the result.

No pybullet and no state of their own: everything the controller remembers between ticks (the
legs left, the point-turn flag, the current steering angles: `DriveState`) goes in and comes
out again.

Units: lengths [m], angles [rad], speeds [m/s], yaw rates [rad/s], curvature [1/m]; positions
in the world frame, heading counter-clockwise from +x (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np
from numpy.typing import NDArray

Disc = tuple[float, float, float]
"""A rock seen from above: centre x, y and radius [m]."""

DETOUR_MARGIN_M = 0.3
"""A detour point lies this far outside the keep-out disc of the rock it passes [m]."""


def wrap_angle(angle: float) -> float:
    """Wrap an angle to [-pi, pi) [rad]."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# Hazard avoidance: where to drive through (once per drive)


def outside_keep_outs(
    start: NDArray[np.float64], goal: NDArray[np.float64], rocks: Sequence[Disc], clearance: float
) -> tuple[float, float]:
    """``goal`` [m], moved to the edge of each rock keep-out (radius + ``clearance``) it is in.

    The goal moves radially away from the rock centre; a goal on the centre itself moves
    towards ``start``. One pass over the rocks: with overlapping keep-outs the goal may end
    inside an earlier rock's disc.
    """
    for x, y, radius in rocks:
        centre = np.array([x, y])
        keep_out = radius + clearance
        rel = goal - centre
        dist = float(np.hypot(*rel))
        if dist < keep_out:
            if dist < 1e-6:
                rel = start - centre
                dist = max(float(np.hypot(*rel)), 1e-6)
            goal = centre + rel / dist * keep_out
    return float(goal[0]), float(goal[1])


def hazard_detour(
    start: NDArray[np.float64],
    goal: NDArray[np.float64],
    rocks: Sequence[Disc],
    clearance: float,
    bounds: tuple[float, float],
) -> list[tuple[float, float]]:
    """Detour points [m] around the rocks that block the straight drive ``start`` -> ``goal``.

    A rock blocks when its centre lies ahead of ``start`` and before ``goal`` along the segment,
    closer to the segment's line than its keep-out radius (radius + ``clearance``). For each,
    in order along the segment, the point beside the rock on the side the segment passes,
    `DETOUR_MARGIN_M` outside the keep-out, clipped to ``bounds`` (lo, hi) on both axes.
    One level only: a detour point is not itself checked against the other rocks.
    """
    seg = goal - start
    length = float(np.hypot(*seg))
    if length < 1e-6:
        return []
    along_unit = seg / length
    normal = np.array([-along_unit[1], along_unit[0]])
    blocking = []
    for x, y, radius in rocks:
        centre = np.array([x, y])
        keep_out = radius + clearance
        rel = centre - start
        along, side = float(rel @ along_unit), float(rel @ normal)
        if 0.0 < along < length and abs(side) < keep_out:
            blocking.append((along, side, centre, keep_out))
    lo, hi = bounds
    points = []
    for _along, side, centre, keep_out in sorted(blocking, key=lambda b: b[0]):
        away = -1.0 if side > 0 else 1.0  # pass on the side away from the rock centre
        p = np.clip(centre + away * normal * (keep_out + DETOUR_MARGIN_M), lo, hi)
        points.append((float(p[0]), float(p[1])))
    return points


def drive_legs(
    start: NDArray[np.float64],
    goal: tuple[float, float],
    rocks: Sequence[Disc],
    clearance: float,
    bounds: tuple[float, float],
) -> list[tuple[float, float]]:
    """The points [m] a drive from ``start`` to ``goal`` passes: detour points, then the goal
    (moved out of any keep-out it is in)."""
    moved = outside_keep_outs(start, np.array(goal), rocks, clearance)
    return [*hazard_detour(start, np.array(moved), rocks, clearance, bounds), moved]


# --------------------------------------------------------------------------------------------
# Control: one command per control tick


@dataclass(frozen=True)
class PursuitParams:
    """Limits and gains of `pursuit`.

    Attributes:
        speed: cruise speed v_max [m/s].
        max_yaw_rate: largest |omega| [rad/s].
        max_curvature: largest |kappa| while driving forward, 1 / smallest turn radius [1/m].
        heading_gain: point-turn yaw rate per heading error [1/s].
        turn_enter: heading error above which the rover turns on the spot [rad].
        turn_exit: heading error below which a point turn ends [rad].
        slowdown_m: distance to the point over which the speed ramps down [m].
    """

    speed: float
    max_yaw_rate: float
    max_curvature: float
    heading_gain: float
    turn_enter: float
    turn_exit: float
    slowdown_m: float


@dataclass(frozen=True)
class Twist:
    """Body command: forward speed ``v`` [m/s], yaw rate ``omega`` [rad/s], and whether the
    rover is in a point turn (the hysteresis state `pursuit` needs back next tick)."""

    v: float
    omega: float
    turning: bool


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def pursuit(alpha: float, dist: float, turning: bool, p: PursuitParams) -> Twist:
    """Body twist towards a point at heading error ``alpha`` [rad] and distance ``dist`` [m].

    Pure pursuit: kappa = 2 sin(alpha) / d, with d floored at 0.5 m and |kappa| at
    ``max_curvature``; v = speed x clip(dist / slowdown_m, 0.25, 1). When |alpha| exceeds
    ``turn_enter`` the rover turns on the spot (v = 0, omega = heading_gain x alpha) until
    |alpha| drops below ``turn_exit``. |omega| never exceeds ``max_yaw_rate``.
    """
    if turning and abs(alpha) < p.turn_exit:
        turning = False
    elif not turning and abs(alpha) > p.turn_enter:
        turning = True
    if turning:
        return Twist(0.0, _clamp(p.heading_gain * alpha, p.max_yaw_rate), True)
    v = p.speed * min(1.0, max(0.25, dist / p.slowdown_m))
    kappa = _clamp(2.0 * math.sin(alpha) / max(dist, 0.5), p.max_curvature)  # pure pursuit
    return Twist(v, _clamp(v * kappa, p.max_yaw_rate), False)


def wheel_commands(
    v: float,
    omega: float,
    wheel_xy: NDArray[np.float64],
    steered: NDArray[np.bool_],
    wheel_radius: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Steering angles [rad] of the steered wheels and all wheel rates [rad/s] that realise
    the body twist (forward speed v [m/s], yaw rate omega [rad/s]).

    Each wheel's contact point (``wheel_xy``, (N, 2) in the body frame [m]) moves with
    (v - omega y_i, omega x_i); steered wheels point along it (folded into [-90, 90] deg,
    reversing the wheel), fixed wheels take the forward component. Covers Ackermann driving
    (v != 0) and point turns (v = 0).
    """
    vx = v - omega * wheel_xy[:, 1]
    vy = omega * wheel_xy[:, 0]
    angle = np.where(steered, np.arctan2(vy, vx), 0.0)
    speed = np.where(steered, np.hypot(vx, vy), vx)
    flip = np.abs(angle) > math.pi / 2
    angle = np.where(flip, angle - np.sign(angle) * math.pi, angle)
    speed = np.where(flip, -speed, speed)
    still = np.hypot(vx, vy) < 1e-9
    steer_all = np.where(still, 0.0, angle)
    return steer_all[steered], speed / wheel_radius


def slew_steering(
    steer: NDArray[np.float64],
    steer_goal: NDArray[np.float64],
    wheel_rates: NDArray[np.float64],
    max_step: float,
    align: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One tick of the steering servos: new steering angles [rad] and the wheel rates to use.

    Every angle moves towards ``steer_goal`` by at most ``max_step`` [rad] (servo rate x tick);
    the wheels are held (rates 0) while any angle is still more than ``align`` [rad] off, so
    the rover does not drive on half-turned corners.
    """
    steer = steer + np.clip(steer_goal - steer, -max_step, max_step)
    if np.max(np.abs(steer_goal - steer)) > align:
        wheel_rates = np.zeros_like(wheel_rates)
    return steer, wheel_rates


# --------------------------------------------------------------------------------------------
# One control tick of a drive


class Stop(Enum):
    """Why `drive_step` ended a drive."""

    REACHED = "reached"  # within the arrival tolerance of the last point
    FLIPPED = "flipped"  # the body tilted past the flip limit
    AT_EDGE = "at_edge"  # the body centre came closer to the square's edge than the geofence
    BUDGET = "budget"  # the drive's mission-time budget is spent


@dataclass(frozen=True, eq=False)
class Wheels:
    """The wheel geometry `wheel_commands` needs: contact points (N, 2) in the body frame [m],
    which of them steer, and the wheel radius [m]."""

    xy: NDArray[np.float64]
    steered: NDArray[np.bool_]
    radius: float


@dataclass(frozen=True)
class DriveLimits:
    """What ends a drive and how fast the steering moves (fixed for one drive).

    Attributes:
        arrival_m: distance to the last point that counts as arrived [m].
        via_m: distance at which a detour point counts as passed [m].
        cos_flip: cosine of the flip limit; the drive stops when the body z-axis's vertical
            component falls below it [-].
        fence_m: the drive stops when the body centre is closer than this to an edge of the
            square (`geofence`) [m].
        size_m: side of the square [m].
        budget_s: mission time the drive may take [s].
        steer_step: largest steering change per tick, servo rate / control rate [rad].
        align: the wheels wait while a steering angle is further off than this [rad].
    """

    arrival_m: float
    via_m: float
    cos_flip: float
    fence_m: float
    size_m: float
    budget_s: float
    steer_step: float
    align: float


@dataclass(frozen=True, eq=False)
class DriveState:
    """What the controller carries from tick to tick: the points still to drive through (the
    current one first, the goal last) [m], the point-turn flag and the steering angles [rad]."""

    legs: tuple[tuple[float, float], ...]
    turning: bool
    steer: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class DriveStep:
    """`drive_step`'s answer: the state for the next tick, and either a `Stop`, or the steering
    angles [rad] and wheel rates [rad/s] to command for one tick, or neither (a detour point
    was passed: ask again from the same pose, towards the next point)."""

    state: DriveState
    stop: Stop | None = None
    steer: NDArray[np.float64] | None = None
    wheel_rates: NDArray[np.float64] | None = None


def edge_distance(x: float, y: float, size: float) -> float:
    """Distance [m] from (x, y) to the nearest edge of the square [0, size]^2."""
    return float(min(x, y, size - x, size - y))


def geofence(start: NDArray[np.float64], size: float, footprint_radius: float) -> float:
    """The edge distance [m] below which a drive from ``start`` stops: the body centre stays
    ``footprint_radius`` inside the square (the terrain ends at its edge and a wheel beyond it
    tips the rover over), or, starting closer, gets no closer; 1 cm of slack for the settling
    body. Inwards is always free."""
    return min(footprint_radius, edge_distance(start[0], start[1], size)) - 0.01


def drive_step(
    state: DriveState,
    x: float,
    y: float,
    heading: float,
    up_z: float,
    elapsed_s: float,
    limits: DriveLimits,
    params: PursuitParams,
    wheels: Wheels,
) -> DriveStep:
    """One control tick of a drive from the body pose: centre (x, y) [m], ``heading`` [rad],
    ``up_z`` the vertical component of the body z-axis (cos of the tilt) [-], ``elapsed_s``
    of mission time since the drive began [s].

    In this order: a detour point within ``via_m`` is passed (no command); the drive stops
    when the last point is within ``arrival_m``, the body has flipped, the centre is inside the
    geofence, or the budget is spent; else the wheels get `pursuit` -> `wheel_commands` ->
    `slew_steering` towards the current point.
    """
    goal = state.legs[0]
    dx, dy = goal[0] - x, goal[1] - y
    dist = math.hypot(dx, dy)
    if len(state.legs) > 1 and dist <= limits.via_m:
        return DriveStep(replace(state, legs=state.legs[1:]))
    stop = None
    if dist <= limits.arrival_m:
        stop = Stop.REACHED
    elif up_z < limits.cos_flip:
        stop = Stop.FLIPPED
    elif edge_distance(x, y, limits.size_m) < limits.fence_m:
        stop = Stop.AT_EDGE
    elif elapsed_s >= limits.budget_s:
        stop = Stop.BUDGET
    if stop is not None:
        return DriveStep(state, stop=stop)
    twist = pursuit(wrap_angle(math.atan2(dy, dx) - heading), dist, state.turning, params)
    steer_goal, rates = wheel_commands(
        twist.v, twist.omega, wheels.xy, wheels.steered, wheels.radius
    )
    steer, rates = slew_steering(state.steer, steer_goal, rates, limits.steer_step, limits.align)
    return DriveStep(DriveState(state.legs, twist.turning, steer), steer=steer, wheel_rates=rates)


class DriveTrack:
    """Path length and cross-track distances of a drive from ``start`` towards ``goal`` [m].

    Cross-track: distance of the body centre from the straight start-goal line, one sample per
    `step` (none for a zero-length drive).
    """

    def __init__(self, start: NDArray[np.float64], goal: NDArray[np.float64]) -> None:
        self.start = self.prev = start
        self.seg = goal - start
        self.length = float(np.hypot(*self.seg))
        self.distance = 0.0
        self.cross: list[float] = []

    def step(self, xy: NDArray[np.float64]) -> float:
        """Record the body centre at ``xy``; returns the distance moved since the last [m]."""
        moved = float(np.hypot(*(xy - self.prev)))
        self.distance += moved
        self.prev = xy.copy()
        if self.length > 1e-9:
            rel = xy - self.start
            self.cross.append(abs(self.seg[0] * rel[1] - self.seg[1] * rel[0]) / self.length)
        return moved

    def cross_track(self) -> tuple[float, float]:
        """Largest and mean cross-track distance [m] (0 without samples)."""
        cross = np.array(self.cross) if self.cross else np.zeros(1)
        return float(cross.max()), float(cross.mean())
