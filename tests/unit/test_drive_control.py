"""The drive controller and hazard detour (sim_bridge.drive_control): properties, no physics.

The closed-loop tests run `drive_step`, the step `Simulation.drive_to` calls every control
tick, on a kinematic rover: the body twist that best explains the commanded wheels (steering
angles and rates, least squares over the six contact points) integrated exactly at the control
rate. The physics version of the same drives is in test_simulation.py, test_drive_regression.py
and test_sim_probe.py.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from sim_bridge.drive_control import (
    DETOUR_MARGIN_M,
    DriveLimits,
    DriveState,
    DriveStep,
    DriveTrack,
    PursuitParams,
    Stop,
    Wheels,
    drive_legs,
    drive_step,
    edge_distance,
    geofence,
    hazard_detour,
    outside_keep_outs,
    pursuit,
    slew_steering,
    wheel_commands,
    wrap_angle,
)
from sim_bridge.rover_urdf import STEERED, WHEELS, RoverSpec

# SimConfig's defaults, in the controller's units
PARAMS = PursuitParams(
    speed=0.5,
    max_yaw_rate=math.radians(45.0),
    max_curvature=1.0 / 0.8,
    heading_gain=2.0,
    turn_enter=math.radians(50.0),
    turn_exit=math.radians(8.0),
    slowdown_m=1.0,
)
CLEARANCE = 0.7  # hazard_clearance_m [m]
BOUNDS = (0.75, 99.25)  # edge margin inside a 100 m square [m]
ARRIVAL, VIA = 0.3, 0.6  # arrival and detour-point tolerances [m]
CONTROL_HZ = 30

SPEC = RoverSpec()
WHEEL_XY = np.array([SPEC.wheel_position(w) for w in WHEELS])
STEERED_MASK = np.array([w in STEERED for w in WHEELS])
WHEELS_GEOMETRY = Wheels(WHEEL_XY, STEERED_MASK, SPEC.wheel_radius)
SIZE = 100.0  # side of the square [m]


def limits(budget_s: float, fence_m: float = -math.inf) -> DriveLimits:
    """SimConfig's defaults as `drive_to` turns them into a drive's limits (by default no
    geofence: the random drives may leave the square)."""
    return DriveLimits(
        arrival_m=ARRIVAL,
        via_m=VIA,
        cos_flip=math.cos(math.radians(60.0)),
        fence_m=fence_m,
        size_m=SIZE,
        budget_s=budget_s,
        steer_step=math.radians(150.0) / CONTROL_HZ,
        align=math.radians(20.0),
    )


angles = st.floats(-math.pi, math.pi, allow_nan=False)
distances = st.floats(0.0, 50.0, allow_nan=False)


# --------------------------------------------------------------------------------------------
# pursuit


def test_wrap_angle_by_hand():
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(math.pi) == -math.pi  # [-pi, pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-5 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_pursuit_by_hand():
    # 2 m ahead, 0.1 rad off: full speed, kappa = 2 sin(0.1) / 2
    t = pursuit(0.1, 2.0, False, PARAMS)
    assert (t.v, t.turning) == (0.5, False)
    assert t.omega == pytest.approx(0.5 * math.sin(0.1))
    # 0.4 m away: speed 0.4 of cruise, distance floored at 0.5 m in kappa
    t = pursuit(0.05, 0.4, False, PARAMS)
    assert t.v == pytest.approx(0.2) and t.omega == pytest.approx(0.2 * 2 * math.sin(0.05) / 0.5)
    # 90 deg off: point turn at the yaw-rate limit (gain 2 x 1.57 rad/s > 45 deg/s)
    t = pursuit(-math.pi / 2, 5.0, False, PARAMS)
    assert (t.v, t.turning, t.omega) == (0.0, True, -PARAMS.max_yaw_rate)


@given(angles, distances, st.booleans())
def test_pursuit_turns_towards_the_goal_within_its_limits(alpha, dist, turning):
    t = pursuit(alpha, dist, turning, PARAMS)
    assert t.omega * alpha >= 0.0  # never turns away from the goal
    if abs(alpha) > 1e-9:
        assert t.omega != 0.0
    assert abs(t.omega) <= PARAMS.max_yaw_rate
    if t.turning:
        assert t.v == 0.0
    else:
        assert 0.25 * PARAMS.speed <= t.v <= PARAMS.speed
        assert abs(t.omega) <= PARAMS.max_curvature * t.v + 1e-12  # turn radius >= 0.8 m


@given(angles, distances, st.booleans())
def test_pursuit_point_turn_hysteresis(alpha, dist, turning):
    t = pursuit(alpha, dist, turning, PARAMS)
    if abs(alpha) > PARAMS.turn_enter:
        assert t.turning
    elif abs(alpha) < PARAMS.turn_exit:
        assert not t.turning
    else:
        assert t.turning == turning  # in the band the mode is kept


def body_twist(step: DriveStep) -> tuple[float, float]:
    """(v [m/s], omega [rad/s]) that best explain the step's wheel commands: each wheel's
    contact point moves with (v - omega y_i, omega x_i) in the body frame (least squares)."""
    assert step.steer is not None and step.wheel_rates is not None
    angle = np.zeros(len(WHEELS))
    angle[STEERED_MASK] = step.steer
    speed = step.wheel_rates * SPEC.wheel_radius
    x, y = WHEEL_XY[:, 0], WHEEL_XY[:, 1]
    A = np.concatenate([np.stack([np.ones_like(x), -y], 1), np.stack([np.zeros_like(x), x], 1)])
    b = np.concatenate([speed * np.cos(angle), speed * np.sin(angle)])
    (v, omega), *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(v), float(omega)


def rollout(
    start: tuple[float, float, float],
    legs: list[tuple[float, float]],
    budget_s: float,
    fence_m: float = -math.inf,
) -> tuple[np.ndarray, float, Stop, list[np.ndarray]]:
    """`drive_to`'s loop on the kinematic rover: end position, time taken [s], why it stopped,
    and the path."""
    x, y, heading = start
    state = DriveState(tuple(legs), turning=False, steer=np.zeros(len(STEERED)))
    lim = limits(budget_s, fence_m)
    dt = 1.0 / CONTROL_HZ
    path = [np.array([x, y])]
    ticks = 0
    while True:
        step = drive_step(state, x, y, heading, 1.0, ticks * dt, lim, PARAMS, WHEELS_GEOMETRY)
        state = step.state
        if step.stop is not None:
            return np.array([x, y]), ticks * dt, step.stop, path
        if step.steer is None:
            continue  # a detour point passed
        v, omega = body_twist(step)
        x += v * math.cos(heading) * dt
        y += v * math.sin(heading) * dt
        heading += omega * dt
        ticks += 1
        path.append(np.array([x, y]))


@pytest.mark.parametrize("seed", range(10))
def test_closed_loop_ends_within_tolerance(seed):
    """Ten seeded random drives of 1-30 m from any heading end within the arrival tolerance,
    in less than the default timeout (3 x straight-line time + 20 s)."""
    rng = np.random.default_rng(seed)
    start = (*rng.uniform(10.0, 90.0, 2), rng.uniform(-math.pi, math.pi))
    bearing, length = rng.uniform(-math.pi, math.pi), rng.uniform(1.0, 30.0)
    goal = (start[0] + length * math.cos(bearing), start[1] + length * math.sin(bearing))
    timeout = 3.0 * length / PARAMS.speed + 20.0
    end, elapsed, stop, _ = rollout(start, [goal], timeout)
    assert stop is Stop.REACHED
    assert math.hypot(end[0] - goal[0], end[1] - goal[1]) <= ARRIVAL
    assert elapsed < timeout


# --------------------------------------------------------------------------------------------
# wheels and steering


@given(st.floats(-1.0, 1.0), st.floats(-1.5, 1.5))
def test_wheel_commands_realise_the_twist(v, omega):
    steer, rates = wheel_commands(v, omega, WHEEL_XY, STEERED_MASK, SPEC.wheel_radius)
    assert steer.shape == (len(STEERED),) and rates.shape == (len(WHEELS),)
    assert np.all(np.abs(steer) <= math.pi / 2 + 1e-12)  # folded, never past 90 deg
    want = np.stack([v - omega * WHEEL_XY[:, 1], omega * WHEEL_XY[:, 0]], 1)
    angle = np.zeros(len(WHEELS))
    angle[STEERED_MASK] = steer
    got = (rates * SPEC.wheel_radius)[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1)
    # steered wheels roll along their contact point's velocity; fixed ones take its x part
    np.testing.assert_allclose(got[STEERED_MASK], want[STEERED_MASK], atol=1e-9)
    np.testing.assert_allclose(got[~STEERED_MASK, 0], want[~STEERED_MASK, 0], atol=1e-9)


def test_wheel_commands_at_rest_and_turning_on_the_spot():
    steer, rates = wheel_commands(0.0, 0.0, WHEEL_XY, STEERED_MASK, SPEC.wheel_radius)
    assert np.all(steer == 0.0) and np.all(rates == 0.0)
    steer, rates = wheel_commands(0.0, 0.5, WHEEL_XY, STEERED_MASK, SPEC.wheel_radius)
    left = WHEEL_XY[:, 1] > 0
    assert np.all(rates[left & STEERED_MASK] * rates[~left & STEERED_MASK] < 0)  # opposite


small_angles = st.lists(st.floats(-math.pi / 2, math.pi / 2), min_size=4, max_size=4)


@given(small_angles, small_angles, st.floats(1e-3, 0.2), st.floats(0.01, 1.0))
def test_slew_never_exceeds_its_rate_and_never_overshoots(steer, goal, max_step, align):
    steer, goal = np.array(steer), np.array(goal)
    rates = np.ones(len(WHEELS))
    new, new_rates = slew_steering(steer, goal, rates, max_step, align)
    assert np.all(np.abs(new - steer) <= max_step + 1e-12)
    lo, hi = np.minimum(steer, goal), np.maximum(steer, goal)
    assert np.all((lo - 1e-12 <= new) & (new <= hi + 1e-12))  # towards the goal, no overshoot
    near = np.abs(goal - steer) <= max_step
    np.testing.assert_allclose(new[near], goal[near], atol=1e-12)
    held = np.max(np.abs(goal - new)) > align
    assert np.all(new_rates == 0.0) if held else np.all(new_rates == rates)


@settings(deadline=None)  # up to 1,000 ticks per example: no wall-time limit on a busy machine
@given(small_angles, small_angles, st.floats(1e-3, 0.2))
def test_slew_reaches_the_goal_in_the_expected_number_of_ticks(steer, goal, max_step):
    steer, goal = np.array(steer), np.array(goal)
    ticks = math.ceil(np.max(np.abs(goal - steer)) / max_step - 1e-9)
    for _ in range(ticks):
        steer, _ = slew_steering(steer, goal, np.zeros(6), max_step, 1.0)
    np.testing.assert_allclose(steer, goal, atol=1e-9)


# --------------------------------------------------------------------------------------------
# hazard avoidance


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
    return float(np.hypot(*(a + t * ab - p)))


points = st.tuples(st.floats(5.0, 95.0), st.floats(5.0, 95.0))
radii = st.floats(0.125, 0.5)  # WorldConfig.rock_size_m / 2


@st.composite
def rock_fields(draw, max_rocks: int = 6) -> list[tuple[float, float, float]]:
    """Rocks whose keep-out discs do not overlap (the world keeps rocks 0.5 m apart; keep-outs
    of 0.7 m may overlap there, so this is the disjoint case)."""
    rocks: list[tuple[float, float, float]] = []
    for _ in range(draw(st.integers(0, max_rocks))):
        (x, y), r = draw(points), draw(radii)
        if all(math.hypot(x - a, y - b) > r + s + 2 * CLEARANCE for a, b, s in rocks):
            rocks.append((x, y, r))
    return rocks


@given(points, points, rock_fields())
def test_goal_ends_outside_every_keep_out(start, goal, rocks):
    assume(all(math.hypot(start[0] - x, start[1] - y) >= r + CLEARANCE for x, y, r in rocks))
    moved = np.array(outside_keep_outs(np.array(start), np.array(goal), rocks, CLEARANCE))
    inside = [math.hypot(goal[0] - x, goal[1] - y) < r + CLEARANCE for x, y, r in rocks]
    for x, y, r in rocks:
        assert math.hypot(moved[0] - x, moved[1] - y) >= r + CLEARANCE - 1e-9
    if not any(inside):
        assert tuple(moved) == goal  # untouched, bit for bit
    else:
        [(x, y, r)] = [rock for rock, i in zip(rocks, inside, strict=True) if i]
        assert math.hypot(moved[0] - x, moved[1] - y) == pytest.approx(r + CLEARANCE)
        out, was = moved - (x, y), np.array(goal) - (x, y)
        if np.hypot(*was) > 1e-6:  # moved radially outwards
            assert abs(out[0] * was[1] - out[1] * was[0]) < 1e-6 and out @ was > 0


def test_goal_on_a_rock_centre_moves_towards_the_start():
    moved = outside_keep_outs(np.array([0.0, 0.0]), np.array([10.0, 0.0]), [(10, 0, 0.5)], 0.7)
    assert moved == pytest.approx((8.8, 0.0))


def test_detour_by_hand():
    # a 0.5 m rock 0.2 m left of a drive along +x: one point on the right, 1.5 m from it
    pts = hazard_detour(
        np.array([10.0, 10.0]), np.array([20.0, 10.0]), [(15, 10.2, 0.5)], 0.7, BOUNDS
    )
    assert pts == [pytest.approx((15.0, 10.2 - 1.5))]
    # behind the start, beyond the goal, or 1.3 m off the line: nothing to avoid
    for rock in [(8.0, 10.0, 0.5), (22.0, 10.0, 0.5), (15.0, 11.3, 0.5)]:
        assert (
            hazard_detour(np.array([10.0, 10.0]), np.array([20.0, 10.0]), [rock], 0.7, BOUNDS) == []
        )


@given(points, points, rock_fields())
def test_detour_points_pass_outside_the_clearance_of_their_rocks(start, goal, rocks):
    """One point per blocking rock, in order along the drive, each on the side the drive passes
    and `DETOUR_MARGIN_M` outside that rock's keep-out (radius + clearance)."""
    s, g = np.array(start), np.array(goal)
    pts = hazard_detour(s, g, rocks, CLEARANCE, BOUNDS)
    seg = g - s
    length = float(np.hypot(*seg))
    if length < 1e-6:
        assert pts == []
        return
    u = seg / length
    n = np.array([-u[1], u[0]])
    blocking = sorted(
        (float((np.array([x, y]) - s) @ u), (x, y, r))
        for x, y, r in rocks
        if 0.0 < (np.array([x, y]) - s) @ u < length
        and abs((np.array([x, y]) - s) @ n) < r + CLEARANCE
    )
    assert len(pts) == len(blocking)
    for p, (_, (x, y, r)) in zip(pts, blocking, strict=True):
        rel = np.array(p) - (x, y)
        assert float(np.hypot(*rel)) == pytest.approx(r + CLEARANCE + DETOUR_MARGIN_M)
        side_rock = float((np.array([x, y]) - s) @ n)
        assert float(rel @ n) * side_rock <= 0.0  # on the other side of the line than the rock


@given(points, radii, st.floats(-math.pi, math.pi), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
@settings(max_examples=300)
def test_detour_path_never_crosses_the_rock(centre, radius, bearing, before, after):
    """A start and a goal outside a rock's keep-out on either side of it: the legs start ->
    detour point -> goal stay more than 0.4 m clear of the rock (the straight line hit it).

    Not clear of the whole 0.7 m clearance: from a start right at the keep-out's edge the leg to
    the detour point cuts into it (closest approach about 0.44 m beyond the rock's radius).
    """
    c = np.array(centre)
    keep_out = radius + CLEARANCE
    u = np.array([math.cos(bearing), math.sin(bearing)])
    start = c - (keep_out + 0.01 + 6.0 * before) * u
    goal = c + (keep_out + 0.01 + 6.0 * after) * u
    legs = drive_legs(
        start, (float(goal[0]), float(goal[1])), [(*centre, radius)], CLEARANCE, BOUNDS
    )
    assert len(legs) == 2 and legs[-1] == pytest.approx(tuple(goal))
    path = [start, *map(np.array, legs)]
    closest = min(_segment_distance(c, a, b) for a, b in itertools.pairwise(path))
    assert closest > radius + 0.4
    assert _segment_distance(c, start, goal) < radius  # the straight drive would have hit it


@pytest.mark.parametrize("seed", range(10))
def test_closed_loop_through_a_rock_field_ends_within_tolerance(seed):
    """Ten seeded drives of 10-40 m with up to three rocks in the way and three elsewhere: the
    unicycle follows the legs (detour points, then the goal moved out of any keep-out) and ends
    within the arrival tolerance of the goal."""
    rng = np.random.default_rng(100 + seed)
    start = rng.uniform(30.0, 70.0, 2)
    bearing, length = rng.uniform(-math.pi, math.pi), rng.uniform(10.0, 40.0)
    goal = start + length * np.array([math.cos(bearing), math.sin(bearing)])
    normal = np.array([-math.sin(bearing), math.cos(bearing)])
    candidates = [
        (*(start + rng.uniform(0.2, 1.0) * (goal - start) + rng.uniform(-1, 1) * normal), r)
        for r in rng.uniform(0.125, 0.5, 3)
    ] + [(*rng.uniform(20.0, 80.0, 2), r) for r in rng.uniform(0.125, 0.5, 3)]
    rocks: list[tuple[float, float, float]] = []
    for x, y, r in candidates:
        clear_of_start = math.hypot(x - start[0], y - start[1]) > r + CLEARANCE
        if clear_of_start and all(
            math.hypot(x - a, y - b) > r + s + 2 * CLEARANCE for a, b, s in rocks
        ):
            rocks.append((x, y, r))
    legs = drive_legs(start, (float(goal[0]), float(goal[1])), rocks, CLEARANCE, BOUNDS)
    assert len(legs) > 1  # at least one detour
    end, _, stop, _ = rollout((*start, rng.uniform(-math.pi, math.pi)), legs, 3 * length + 60)
    assert stop is Stop.REACHED
    assert math.hypot(end[0] - legs[-1][0], end[1] - legs[-1][1]) <= ARRIVAL


# --------------------------------------------------------------------------------------------
# drive_step: when a drive ends, and what a tick commands


def test_a_drive_stops_when_its_budget_is_spent():
    """A 30 m drive with a 4 s budget stops on the first tick at or past 4 s, on its way."""
    end, elapsed, stop, _ = rollout((50.0, 50.0, 0.0), [(80.0, 50.0)], budget_s=4.0)
    assert stop is Stop.BUDGET
    assert 4.0 <= elapsed < 4.0 + 1.5 / CONTROL_HZ
    assert 50.0 < end[0] < 80.0 - ARRIVAL


def test_the_geofence_stops_a_drive_out_over_the_edge_and_lets_one_in():
    """Towards a goal 0.1 m from the edge the drive stops at the fence (the rover's footprint
    radius inside the square); from inside the fence it drives inwards freely."""
    footprint = SPEC.footprint_radius
    start = np.array([2.0, 50.0])
    fence = geofence(start, SIZE, footprint)
    assert fence == pytest.approx(footprint - 0.01)
    end, _, stop, path = rollout((2.0, 50.0, math.pi), [(0.1, 50.0)], 60.0, fence)
    assert stop is Stop.AT_EDGE
    assert fence - 0.05 < edge_distance(end[0], end[1], SIZE) < fence
    assert all(edge_distance(p[0], p[1], SIZE) >= fence for p in path[:-1])
    near = np.array([0.3, 50.0])
    fence = geofence(near, SIZE, footprint)
    assert fence == pytest.approx(0.29)  # starting closer: no closer than the start
    _, _, stop, _ = rollout((0.3, 50.0, 0.0), [(4.0, 50.0)], 60.0, fence)
    assert stop is Stop.REACHED


def test_a_flipped_body_stops_the_drive_and_arrival_comes_first():
    state = DriveState(((60.0, 50.0),), turning=False, steer=np.zeros(len(STEERED)))
    lim = limits(100.0)
    tilted = math.cos(math.radians(61.0))
    step = drive_step(state, 50.0, 50.0, 0.0, tilted, 0.0, lim, PARAMS, WHEELS_GEOMETRY)
    assert step.stop is Stop.FLIPPED and step.steer is None and step.wheel_rates is None
    level = drive_step(state, 50.0, 50.0, 0.0, 1.0, 0.0, lim, PARAMS, WHEELS_GEOMETRY)
    assert level.stop is None and level.wheel_rates is not None
    there = drive_step(state, 59.9, 50.0, 0.0, tilted, 200.0, lim, PARAMS, WHEELS_GEOMETRY)
    assert there.stop is Stop.REACHED  # arrival is checked before flip, fence and budget


def test_a_detour_point_is_passed_without_a_command_and_the_goal_is_not():
    """Within via_m of a detour point the step moves on to the next point and commands
    nothing; within via_m (but not arrival_m) of the goal it drives on."""
    steer = np.full(len(STEERED), 0.1)
    state = DriveState(((50.5, 50.0), (60.0, 50.0)), turning=True, steer=steer)
    lim = limits(100.0)
    step = drive_step(state, 50.0, 50.0, 0.0, 1.0, 0.0, lim, PARAMS, WHEELS_GEOMETRY)
    assert step.stop is None and step.steer is None and step.wheel_rates is None
    assert step.state.legs == ((60.0, 50.0),)
    assert step.state.turning and step.state.steer is steer  # nothing else changes
    last = DriveState(((50.5, 50.0),), turning=False, steer=steer)
    step = drive_step(last, 50.0, 50.0, 0.0, 1.0, 0.0, lim, PARAMS, WHEELS_GEOMETRY)
    assert step.stop is None and step.wheel_rates is not None
    assert step.state.legs == last.legs


def test_a_point_turn_waits_for_the_steering_and_keeps_its_state():
    """A goal behind the rover, to its left: the first tick enters a point turn, slews the
    corners by at most one servo step and holds the wheels; once the corners are there the
    wheels turn the rover on the spot (anticlockwise), and the state carries the turn and the
    angles from tick to tick."""
    lim = limits(100.0)
    state = DriveState(((40.0, 52.0),), turning=False, steer=np.zeros(len(STEERED)))
    step = drive_step(state, 50.0, 50.0, 0.0, 1.0, 0.0, lim, PARAMS, WHEELS_GEOMETRY)
    assert step.state.turning
    assert step.steer is not None and step.wheel_rates is not None
    assert np.all(np.abs(step.steer) <= lim.steer_step + 1e-12)
    assert np.all(step.wheel_rates == 0.0)  # the corners are still far from their angles
    np.testing.assert_array_equal(step.state.steer, step.steer)
    for _ in range(30):
        step = drive_step(step.state, 50.0, 50.0, 0.0, 1.0, 0.0, lim, PARAMS, WHEELS_GEOMETRY)
    v, omega = body_twist(step)
    assert abs(v) < 1e-9 and omega == pytest.approx(PARAMS.max_yaw_rate)


def test_the_track_sums_the_path_and_measures_the_cross_track_by_hand():
    track = DriveTrack(np.array([0.0, 0.0]), np.array([10.0, 0.0]))
    moved = [track.step(np.array(p)) for p in ([0.0, 0.0], [3.0, 4.0], [6.0, 0.0])]
    assert moved == [0.0, 5.0, 5.0] and track.distance == 10.0
    assert track.cross == [0.0, 4.0, 0.0]
    assert track.cross_track() == (4.0, pytest.approx(4.0 / 3.0))
    still = DriveTrack(np.array([1.0, 1.0]), np.array([1.0, 1.0]))  # no line: no samples
    still.step(np.array([1.0, 2.0]))
    assert still.cross_track() == (0.0, 0.0) and still.distance == 1.0
