"""Ground truth rebuilt for a replay (sim_bridge.truth): the same as the mission's.

A second simulation of the same world renders each captured view again from the capture's
recorded camera pose, with the rover's body put back: the segmentation must be the capture's,
pixel for pixel, also when the camera looks down past the rover's own body.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.mast import clamp_to_mast
from common.messages import Image, image_sha256
from sim_bridge.simulation import SimConfig, Simulation
from sim_bridge.truth import capture_pose, ground_truth, image_truth, recorded_image_truth
from sim_bridge.world import World, WorldConfig

SEED = 3


@pytest.fixture(scope="module")
def world() -> World:
    return World.generate(WorldConfig(seed=SEED))


@pytest.fixture(scope="module")
def sims(world: World, tmp_path_factory: pytest.TempPathFactory):
    cache = str(tmp_path_factory.mktemp("truth_cache"))
    live, again = Simulation(world, SimConfig(cache_dir=cache)), Simulation(
        world, SimConfig(cache_dir=cache)
    )
    yield live, again
    live.close()
    again.close()


def _image(cap, image_id: str) -> Image:
    pose, intrinsics = capture_pose(cap)
    return Image(image_id=image_id, time_s=cap.time_s, rgb=cap.rgb, pose=pose,
                 intrinsics=intrinsics)


def test_views_rendered_again_are_the_captures(sims, world: World) -> None:
    live, again = sims
    rock = world.rocks[0]
    views = [(0.0, -0.3), (1.2, -0.6), (-2.2, -1.45), (2.3, -1.5), (0.0, 0.2)]
    rock_seen = 0
    for leg, (dx, dy) in enumerate([(3.0, 0.0), (0.0, -3.0)]):  # drive: the body tilts, moves
        live.drive_to(rock.x + dx, rock.y + dy)  # timeout from the distance and the speed
        for yaw, pitch in [*views, clamp_to_mast(*live.look_at_angles(rock.x, rock.y, rock.z))]:
            live.point_camera(yaw, pitch)
            cap = live.capture()
            image = _image(cap, f"t-img{leg}-{yaw:+.2f}")
            truth = recorded_image_truth(again, image)
            expected = image_truth(world, image.image_id, cap.time_s, cap.segmentation,
                                   image.pose, image.intrinsics, cap.rgb)
            assert truth == expected
            # the sealed record: the hash of the image as sent, the rocks in the true view
            assert truth.sha256 == image_sha256(image.rgb)
            assert truth.in_view is not None
            assert truth.rock_id is None or truth.rock_id in {r.id for r in truth.in_view}
            rock_seen += truth.label != "background"
            # the rendering itself, not only the label, is the capture's
            seg = again.segment_view(cap.rover.R_world_body, cap.yaw, cap.pitch,
                                     cap.camera_position, cap.R_world_cam)
            np.testing.assert_array_equal(seg, cap.segmentation)
    assert rock_seen >= 2  # the views looking at the rock did see it


def test_segment_view_does_not_move_mission_time(sims) -> None:
    _, again = sims
    t = again.time_s
    cam, R = again.camera_pose()
    again.segment_view(np.eye(3), 0.0, -math.pi / 4, cam, R)
    assert again.time_s == t


def test_ground_truth_is_the_worlds(world: World) -> None:
    truth = ground_truth(world)
    assert [(r.id, r.x, r.y, r.kind) for r in truth.rocks] == [
        (r.id, r.x, r.y, r.kind) for r in world.rocks
    ]
    assert [r.name for r in truth.regions] == [r.name for r in world.regions]
    assert truth.size_m == world.size_m
