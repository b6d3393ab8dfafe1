"""``random``: T camera poses drawn at random per body step (paper Sec. V-B).

The paper's "ETO Random Camera Path" moves the camera "according to a random trajectory",
limited to the non-occluded set, with as many images per step as BL-ETO. Here: T =
``images_per_sweep`` poses drawn uniformly over yaw (-``random_yaw_limit_deg``,
+``random_yaw_limit_deg``) and pitch [``random_pitch_min_deg``, ``random_pitch_max_deg``],
from a generator seeded by (``seed``, coarse step), so a mission is reproducible.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from services.executive.schedule import Mission, MissionConfig


def random_targets(config: MissionConfig, step: int) -> np.ndarray:
    """(T, 2) yaw, pitch [rad] of the random camera at coarse step ``step``."""
    c = config
    rng = np.random.default_rng([c.seed, step])
    n = c.images_per_sweep
    yaw = rng.uniform(-c.random_yaw_limit_deg, c.random_yaw_limit_deg, n)
    pitch = rng.uniform(c.random_pitch_min_deg, c.random_pitch_max_deg, n)
    return np.radians(np.stack([yaw, pitch], axis=1))


class RandomCamera:
    name = "random"

    def __init__(self, config: MissionConfig) -> None:
        self.config = config

    async def sweep(self, mission: Mission) -> None:
        for yaw, pitch in random_targets(self.config, mission.count.coarse_steps):
            if mission.over():
                break
            await mission.image_at(yaw, pitch)


METHOD = RandomCamera
