"""The spiral body (services/executive/spiral.py) and the executive following it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.time_model import TimeModel
from services.executive.schedule import Mission, MissionConfig
from services.executive.spiral import resample, route_plan, spiral_corners, spiral_route
from tests.support.fake_rover import FakeRover


def test_the_spiral_turns_left_with_lanes_one_spacing_apart() -> None:
    c = spiral_corners((50.0, 50.0), 0.0, 9.0, 100.0, 4.5)
    np.testing.assert_allclose(c[:5], [[50, 50], [59, 50], [59, 59], [41, 59], [41, 41]])
    legs = np.diff(c, axis=0)
    turns = legs[:-1, 0] * legs[1:, 1] - legs[:-1, 1] * legs[1:, 0]
    assert np.all(turns > 0)  # every turn is to the left
    # each ring lies one spacing outside the one before: corners at 9, 18, 27, ... m
    # (Chebyshev distance from the start), but the last (clipped at the edge)
    rings = sorted({round(float(np.abs(p - 50.0).max()), 6) for p in c[1:-1]})
    assert np.allclose(rings, 9.0 * np.arange(1, len(rings) + 1))


def test_the_spiral_stays_in_the_workspace_and_ends_at_its_edge() -> None:
    c = spiral_corners((50.0, 50.0), 0.0, 9.0, 100.0, 4.5)
    assert c.min() >= 4.5 and c.max() <= 95.5
    assert np.isclose(c[-1], 4.5).any() or np.isclose(c[-1], 95.5).any()
    # the outermost lanes lie within one spacing of the edges: nothing is left outside
    assert c[:, 0].min() <= 4.5 + 9.0 and c[:, 0].max() >= 95.5 - 9.0


def test_resampled_waypoints_are_at_most_a_step_apart_and_keep_every_corner() -> None:
    c = spiral_corners((50.0, 50.0), 0.3, 9.0, 100.0, 4.5)
    r = resample(c, 4.5)
    steps = np.linalg.norm(np.diff(r, axis=0), axis=1)
    assert steps.max() <= 4.5 + 1e-9 and steps.min() > 0.0
    for corner in c:
        assert np.min(np.linalg.norm(r - corner, axis=1)) < 1e-9


def test_the_route_comes_back_along_itself() -> None:
    r = spiral_route((50.0, 50.0), 0.0, 9.0, 4.5, 100.0, 4.5)
    half = (len(r) + 1) // 2
    np.testing.assert_allclose(r[half:], r[: half - 1][::-1])


def test_a_plan_goes_on_from_where_the_rover_is() -> None:
    r = spiral_route((50.0, 50.0), 0.0, 9.0, 4.5, 100.0, 4.5)
    states, first = route_plan(r, (50.0, 50.0), 0.0, 0, 4)
    assert first == 1
    np.testing.assert_allclose(states[:, :2], [[50, 50], [54.5, 50], [59, 50], [59, 54.5],
                                               [59, 59]])
    np.testing.assert_allclose(states[1:, 2], [0, 0, math.pi / 2, math.pi / 2])
    # off the route (a waypoint not quite reached): head for the nearest one ahead first
    states, first = route_plan(r, (58.0, 50.4), 0.0, 1, 2)
    assert first == 2 and np.allclose(states[1, :2], [59, 50])


async def test_the_executive_drives_the_spiral_and_asks_no_planner() -> None:
    rover = FakeRover(steps=6)
    mission = Mission(rover, MissionConfig(method="nbv", body="spiral"), TimeModel())
    done = await mission.run()
    kinds = rover.kinds()
    assert "coarse_plan" not in kinds and "phi_c" not in kinds
    drives = [c[1:3] for c in rover.calls if c[0] == "drive"]
    np.testing.assert_allclose(drives[:5], [[54.5, 50], [59, 50], [59, 54.5], [59, 59],
                                            [54.5, 59]])
    assert done.coarse_steps == 6 and done.planning_s == 0.0


@pytest.mark.parametrize("field", ["spiral_spacing_m", "spiral_step_m"])
def test_spiral_lengths_must_be_positive(field: str) -> None:
    with pytest.raises(ValueError):
        MissionConfig(body="spiral", **{field: 0.0})
