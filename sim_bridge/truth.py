"""Ground truth as the contracts carry it, from the world and the simulator's views.

The simulator bridge serves it on the sealed truth keys during a mission; the replay tool
(`deploy.replay`) rebuilds it from the recorded mission's seed (the same seed gives the same
world) and the recorded camera poses, since a recording holds no truth (its recorder cannot
read any). Both build it here, so it is the same truth.
"""

from __future__ import annotations

import numpy as np

from common.messages import (
    CameraPose,
    GroundTruth,
    Image,
    ImageTruth,
    Intrinsics,
    Region,
    RockInView,
    RockTruth,
    image_sha256,
)
from sim_bridge.labels import label_from_segmentation, visible_pixels
from sim_bridge.simulation import Capture, Simulation
from sim_bridge.world import World


def capture_pose(cap: Capture) -> tuple[CameraPose, Intrinsics]:
    """The camera pose and intrinsics of a capture, as the wire messages carry them."""
    intr = cap.intrinsics
    pose = CameraPose(
        position=np.asarray(cap.camera_position, dtype=float),
        R_world_cam=np.asarray(cap.R_world_cam, dtype=float),
        yaw=cap.yaw,
        pitch=cap.pitch,
        body_heading=cap.rover.heading,
        R_world_body=np.asarray(cap.rover.R_world_body, dtype=float),
        body_position=np.array([cap.rover.x, cap.rover.y, cap.rover.z], dtype=float),
    )
    intrinsics = Intrinsics(
        width=intr.width, height=intr.height, fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy
    )
    return pose, intrinsics


def regions(world: World) -> list[Region]:
    """The world's regions of interest (known from orbit)."""
    return [
        Region(name=r.name, x_min=r.x_min, x_max=r.x_max, y_min=r.y_min, y_max=r.y_max)
        for r in world.regions
    ]


def ground_truth(world: World) -> GroundTruth:
    """Every rock's position, class and size, and the regions of interest."""
    rocks = [
        RockTruth(id=r.id, x=r.x, y=r.y, z=r.z, kind=r.kind, size_m=r.size_m)
        for r in world.rocks
    ]
    return GroundTruth(rocks=rocks, regions=regions(world), size_m=world.size_m)


def rocks_in_view(world: World, segmentation: np.ndarray, camera: np.ndarray) -> list[RockInView]:
    """Every rock with at least one visible pixel in ``segmentation`` (occlusion and the frame
    already applied), with its ground-plane distance from the camera centre ``camera`` (3,)
    [m]: which rocks the true camera saw (the evaluator applies the identification range)."""
    where = {r.id: r for r in world.rocks}
    cx, cy = float(camera[0]), float(camera[1])
    return [
        RockInView(id=rid, pixels=n, range_m=float(np.hypot(where[rid].x - cx, where[rid].y - cy)))
        for rid, n in sorted(visible_pixels(segmentation).items())
    ]


def image_truth(
    world: World,
    image_id: str,
    time_s: float,
    segmentation: np.ndarray,
    pose: CameraPose,
    intrinsics: Intrinsics,
    rgb: np.ndarray | None = None,
) -> ImageTruth:
    """An image's true label by the labelling rule (`sim_bridge.labels`) from its
    segmentation, with the capture's time, pose and intrinsics, and the sealed record of the
    capture: the content hash of ``rgb`` (the image as sent; None: not recorded) and the rocks
    in the true view (`rocks_in_view`)."""
    label, rock_id, visible = label_from_segmentation(segmentation, world.rock_kinds())
    return ImageTruth(
        image_id=image_id,
        label=label,
        rock_id=rock_id,
        visible_pixels=int(visible),
        time_s=time_s,
        pose=pose,
        intrinsics=intrinsics,
        sha256=None if rgb is None else image_sha256(rgb),
        in_view=rocks_in_view(world, segmentation, np.asarray(pose.position, dtype=float)),
    )


def recorded_image_truth(sim: Simulation, image: Image) -> ImageTruth:
    """The truth of a recorded image: its view rendered again in ``sim`` (a simulation of the
    same world) from the image's own camera pose, the rover's body put back where it stood."""
    pose = image.pose
    segmentation = sim.segment_view(
        pose.R_world_body, pose.yaw, pose.pitch, pose.position, pose.R_world_cam
    )
    return image_truth(
        sim.world, image.image_id, image.time_s, segmentation, pose, image.intrinsics, image.rgb
    )
