"""``random``: T camera poses drawn at random per body step (paper Sec. V-B).

The paper's "ETO Random Camera Path" moves the camera "according to a random trajectory",
limiting "the set of potential coordinates chosen to exclude the occlusion from the rover
body", with as many images per step as BL-ETO, and explains the method's low score by poses
that look "towards the sky or straight down". Three readings (``random_camera``), every draw
from a generator seeded by (``seed``, coarse step), so a mission is reproducible; yaw in
(-``random_yaw_limit_deg``, +``random_yaw_limit_deg``), pitch in [``random_pitch_min_deg``,
``random_pitch_max_deg``] (both default to the mast's whole range, common/mast.py):

- ``uniform``: T independent poses, uniform in yaw and in pitch;
- ``sphere``: T independent orientations uniform over that part of the camera's sphere
  (paper Sec. IV-C: "an S^2 spherical space"), i.e. equal solid angle: yaw uniform,
  sin(pitch) uniform, so the poles are not over-drawn as they are in ``uniform``;
- ``walk``: a random walk from the camera's current pose, each image one slew uniform in
  +-``random_walk_step_deg`` per axis, reflected at the bounds (the single-integrator camera of
  the fine planner driven by random controls); it goes on from sweep to sweep.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from services.executive.sweep_context import CameraConfig, SweepContext


def reflect(x: float, lo: float, hi: float) -> float:
    """``x`` folded into [lo, hi] by reflection at the bounds (as a mirror would)."""
    width = hi - lo
    y = (x - lo) % (2.0 * width)
    return lo + (2.0 * width - y if y > width else y)


def random_targets(
    config: CameraConfig, step: int, start: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """(T, 2) yaw, pitch [rad] of the random camera at coarse step ``step``; ``start`` is the
    camera's pose [rad] (where the walk goes on from)."""
    c = config
    rng = np.random.default_rng([c.seed, step])
    n = c.images_per_sweep
    yaw_lim, p_lo, p_hi = c.random_yaw_limit_deg, c.random_pitch_min_deg, c.random_pitch_max_deg
    yaw: np.ndarray | float  # a sweep's n yaws, or the walk's current one
    pitch: np.ndarray | float
    if c.random_camera == "uniform":
        yaw = rng.uniform(-yaw_lim, yaw_lim, n)
        pitch = rng.uniform(p_lo, p_hi, n)
        return np.radians(np.stack([yaw, pitch], axis=1))
    if c.random_camera == "sphere":
        yaw = np.radians(rng.uniform(-yaw_lim, yaw_lim, n))
        s_lo, s_hi = math.sin(math.radians(p_lo)), math.sin(math.radians(p_hi))
        pitch = np.arcsin(rng.uniform(s_lo, s_hi, n))
        return np.stack([yaw, pitch], axis=1)
    slews = rng.uniform(-c.random_walk_step_deg, c.random_walk_step_deg, (n, 2))
    yaw, pitch = (math.degrees(a) for a in start)
    poses = []
    for d_yaw, d_pitch in slews:
        yaw = reflect(yaw + d_yaw, -yaw_lim, yaw_lim)
        pitch = reflect(pitch + d_pitch, p_lo, p_hi)
        poses.append((yaw, pitch))
    return np.radians(np.array(poses))


class RandomCamera:
    name = "random"

    def __init__(self, config: CameraConfig) -> None:
        self.config = config

    async def sweep(self, mission: SweepContext) -> None:
        start = mission.mast or (0.0, 0.0)
        for yaw, pitch in random_targets(self.config, mission.step, start):
            if mission.over():
                break
            await mission.image_at(yaw, pitch)


METHOD = RandomCamera
