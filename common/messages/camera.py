"""The camera and its images: pinhole intrinsics, the camera pose at capture, `Image`, and
the content hash an image is known by (`image_sha256`)."""

from __future__ import annotations

from typing import Annotated, ClassVar

import numpy as np
from pydantic import Field, model_validator

from common.messages.base import Message
from common.messages.fields import (
    Angle,
    Count,
    Finite,
    MissionTime,
    Name,
    Pixel,
    Rotation,
    Vector3,
    array,
)

#: Largest image side [px]: the simulator renders at most 1024 x 1024.
MAX_IMAGE_SIDE = 1024


class Intrinsics(Message):
    """Pinhole intrinsics, see docs/conventions.md [px]."""

    width: Count = Field(ge=1, le=MAX_IMAGE_SIDE, description="[px]; the simulator's bound")
    height: Count = Field(ge=1, le=MAX_IMAGE_SIDE, description="[px]; the simulator's bound")
    fx: Finite = Field(
        ge=1.0, le=1.0e5, description="focal length [px]; at least 1 px (below it the rays "
        "through the frame overflow: found by the fuzzer)"
    )
    fy: Finite = Field(ge=1.0, le=1.0e5, description="focal length [px]; at least 1 px")
    cx: Pixel
    cy: Pixel


class CameraPose(Message):
    position: Vector3 = Field(description="camera centre in world (3,) [m]")
    R_world_cam: Rotation = Field(
        description="(3,3), columns = optical axes x right, y down, z forward"
    )
    yaw: Angle = Field(description="mast pan relative to the body [rad]")
    pitch: Angle = Field(description="mast tilt [rad]")
    body_heading: Angle = Field(description="rover heading at capture [rad]")
    R_world_body: Rotation = Field(default_factory=lambda: np.eye(3), description="(3,3)")
    body_position: Vector3 | None = Field(
        None,
        description="body centre in the world at capture (3,) [m], for the rover's own "
        "body box (common/rover_body.py); None in payloads made before it was added",
    )


class Image(Message):
    """A captured camera image with the pose and intrinsics perception needs."""

    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # up to 1024 x 1024 x 3 uint8 (sim's bound)
    VERSION: ClassVar[int] = 2  # v2: ready_s

    image_id: Name
    time_s: MissionTime = Field(description="mission time of the capture [s]")
    ready_s: MissionTime | None = Field(
        None,
        description="mission time once the capture and its classification are charged: the "
        "simulator's clock after the capture [s] (None: not told)",
    )
    rgb: Annotated[
        np.ndarray, *array((None, None, 3), dtypes=("uint8",), max_size=MAX_IMAGE_SIDE**2 * 3)
    ] = Field(description="(H, W, 3) uint8")
    pose: CameraPose
    intrinsics: Intrinsics

    @model_validator(mode="after")
    def _size_matches(self) -> Image:
        h, w = self.rgb.shape[:2]
        if (w, h) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"rgb is {w}x{h} px, intrinsics say {self.intrinsics.width}x"
                f"{self.intrinsics.height}"
            )
        return self


def image_sha256(rgb: np.ndarray) -> str:
    """The content hash of an image as sent: SHA-256 of ``b"<H>x<W>x<C>:"`` followed by the
    pixel bytes in row-major order (the `Image.rgb` the simulator sends and perception
    receives; evidence-bound scoring, docs/security.md)."""
    import hashlib

    a = np.ascontiguousarray(rgb)
    head = "x".join(str(n) for n in a.shape).encode() + b":"
    return hashlib.sha256(head + a.tobytes()).hexdigest()
