"""The rover's own occlusion of the mast camera (deploy/occlusion.py) and paper.toml's floor."""

from __future__ import annotations

import pytest

from common.service import read_config_file
from deploy.occlusion import line_of_sight_blocked, rover_pixels
from sim_bridge.simulation import SimConfig, Simulation
from sim_bridge.world import World, WorldConfig

from .test_ladder import DEPLOY

PAPER_FLOOR_DEG = -64.0


@pytest.fixture(scope="module")
def sim():
    with Simulation(World.generate(WorldConfig(seed=50)), SimConfig()) as s:
        yield s


def test_looking_straight_down_sees_the_rover_and_the_horizon_does_not(sim) -> None:
    assert line_of_sight_blocked(rover_pixels(sim, 0.0, -90.0))
    assert rover_pixels(sim, 0.0, -90.0).mean() > 0.5  # the body fills half the view
    assert not rover_pixels(sim, 0.0, 0.0).any()
    assert not line_of_sight_blocked(rover_pixels(sim, 0.0, -80.0))  # ahead: the deck is short


@pytest.mark.parametrize("yaw", [-135.0, 135.0])
def test_the_floor_is_where_the_line_of_sight_clears_the_rover_at_the_yaw_limit(
    sim, yaw: float
) -> None:
    assert line_of_sight_blocked(rover_pixels(sim, yaw, PAPER_FLOOR_DEG - 1.0))
    assert not line_of_sight_blocked(rover_pixels(sim, yaw, PAPER_FLOOR_DEG))


def test_no_yaw_looks_into_the_rover_at_the_floor(sim) -> None:
    for yaw in range(-135, 136, 15):
        assert not line_of_sight_blocked(rover_pixels(sim, float(yaw), PAPER_FLOOR_DEG)), yaw


def test_paper_config_keeps_both_cameras_above_the_floor() -> None:
    paper = read_config_file(DEPLOY / "paper.toml")
    assert paper["executive"]["random_pitch_min_deg"] == PAPER_FLOOR_DEG
    assert paper["fine_planner"]["planner"]["pitch_bounds_deg"][0] == PAPER_FLOOR_DEG
