"""What the mission reports as it goes, for operators, figures and the evaluator: the
executive's status, the plans it adopted, its last word, and perception's label of every
image."""

from __future__ import annotations

from typing import Annotated, ClassVar

import numpy as np
from pydantic import Field

from common.messages.base import Message
from common.messages.fields import (
    Angle,
    Count,
    Digest,
    Finite,
    Label,
    Method,
    Metres,
    MissionTime,
    Name,
    Probability,
    Text,
    array,
)
from common.messages.planners import MAX_HORIZON, PlannerStatus


class MissionStatus(Message):
    """Published by the executive after every coarse step (and downlinked to the ground)."""

    time_s: MissionTime
    method: Method
    phase: Name = Field(description="e.g. planning, sweeping, driving, done")
    coarse_step: Count = 0
    images: Count = 0
    detections: Count = 0
    coarse_replans: Count = 0
    fine_replans: Count = 0
    odometer_m: Finite = Field(0.0, ge=0.0, le=1.0e6)
    x: Metres = 0.0
    y: Metres = 0.0

    def summary(self) -> str:
        return (
            f"{self.phase:<9} step {self.coarse_step:4d}  images {self.images:4d}  "
            f"detections {self.detections:3d}  driven {self.odometer_m:7.1f} m  "
            f"replans {self.coarse_replans}/{self.fine_replans}"
        )


#: `MissionDone.reason` of a mission that ran its whole length (any other reason: it stopped).
END_OF_MISSION = "end of mission"


class MissionDone(Message):
    """The executive's last word: the mission clock reached the end (or it gave up)."""

    VERSION: ClassVar[int] = 2  # v2: planning_s

    time_s: MissionTime
    method: Method
    reason: Text
    images: Count
    detections: Count
    coarse_replans: Count
    fine_replans: Count
    coarse_steps: Count
    planning_s: MissionTime = Field(
        description="mission time charged for plans, every coarse and fine solve [s]"
    )


class PlanEvent(Message):
    """A coarse plan the executive adopted (for figures and operators)."""

    time_s: MissionTime
    states: Annotated[
        np.ndarray, *array((None, 3), max_size=3 * (MAX_HORIZON + 1), bound=1.0e4)
    ] = Field(
        description="(T+1, 3) x, y, heading"
    )
    ergodic_metric: Finite = Field(ge=-1.0, description="-1 for a fallback plan")
    reason: Name = Field(description="initial, detection, exhausted, failed-fallback")


class FinePlanEvent(Message):
    """A camera plan the fine planner returned to the executive (for observers): every plan of
    a sweep, replans after a detection included."""

    time_s: MissionTime = Field(description="mission time the plan arrived [s]")
    start: tuple[Angle, Angle] = Field(description="(yaw, pitch) the plan starts from [rad]")
    states: Annotated[np.ndarray, *array((None, 2), max_size=2 * 50, bound=50.0)] = Field(
        description="(steps, 2) yaw, pitch [rad] to image at"
    )
    ergodic_metric: Finite = Field(ge=0.0)
    status: PlannerStatus


class ImageLabel(Message):
    """Perception's label for one classified image, published for EVERY image (the evaluator
    scores image-label accuracy against `ImageTruth`; `Classification` is only a reply)."""

    VERSION: ClassVar[int] = 2  # v2: image_sha256

    image_id: Name
    image_sha256: Digest | None = Field(
        None, description="`image_sha256` of the image as perception received it"
    )
    label: Label
    confidence: Probability
    time_s: MissionTime = Field(description="mission time of the capture [s]")
