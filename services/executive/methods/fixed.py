"""``fixed``: the camera keeps one orientation, one image per body step (paper Sec. V-B).

The paper's baseline "treat[s] a robot's camera and body as one unit": the camera looks
straight out (yaw 0) at ``fixed_pitch_deg`` (the paper's default orientation is (0, 0),
Sec. IV-C); no fine planning.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.executive.sweep_context import CameraConfig, SweepContext


class FixedCamera:
    name = "fixed"

    def __init__(self, config: CameraConfig) -> None:
        self.pitch = math.radians(config.fixed_pitch_deg)

    async def sweep(self, mission: SweepContext) -> None:
        await mission.image_at(0.0, self.pitch)


METHOD = FixedCamera
