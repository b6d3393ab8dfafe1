"""What perception makes of an image: the classification it replies with and the detection
of a rock projected onto the terrain."""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field

from common.messages.base import Message
from common.messages.camera import CameraPose
from common.messages.fields import (
    Angle,
    Digest,
    Duration,
    Label,
    Metres,
    MissionTime,
    Name,
    Pixel,
    Probability,
)


class Detection(Message):
    """A rock seen in an image, projected onto the terrain (the paper's gamma^-1)."""

    VERSION: ClassVar[int] = 2  # v2: image_sha256

    image_id: Name
    image_sha256: Digest | None = Field(
        None, description="`image_sha256` of the image as perception received it"
    )
    time_s: MissionTime
    label: Literal["igneous", "sedimentary"]
    confidence: Probability
    pixel: tuple[Pixel, Pixel] = Field(description="(u, v) of the rock in the image [px]")
    position: tuple[Metres, Metres, Metres] | None = Field(
        description="estimated world position [m]; None when the ray missed the terrain"
    )
    bearing_yaw: Angle = Field(description="mast-space yaw of the detection ray [rad]")
    bearing_pitch: Angle = Field(description="mast-space pitch of the detection ray [rad]")
    pose: CameraPose


class Classification(Message):
    VERSION: ClassVar[int] = 2  # v2: image_sha256

    image_id: Name
    image_sha256: Digest | None = Field(
        None, description="`image_sha256` of the image as perception received it"
    )
    label: Label
    confidence: Probability
    probabilities: list[Probability] = Field(
        min_length=3, max_length=3, description="igneous, sedimentary, background"
    )
    detection: Detection | None = None
    inference_ms: Duration = 0.0
