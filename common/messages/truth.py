"""EVALUATOR ONLY: the simulator's ground truth (rocks, and what each image truly showed).

Nothing in the autonomy loop may read these; the access rules (docs/security.md) give their
keys to the evaluator alone.
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field

from common.messages.base import Message
from common.messages.camera import MAX_IMAGE_SIDE, CameraPose, Intrinsics
from common.messages.fields import (
    Count,
    Digest,
    Finite,
    Label,
    Metres,
    MissionTime,
    Name,
)
from common.messages.world import MAX_REGIONS, Region


class RockTruth(Message):
    id: Count
    x: Metres
    y: Metres
    z: Metres
    kind: Literal["igneous", "sedimentary"]
    size_m: Finite = Field(gt=0.0, le=100.0, description="[m]")


class GroundTruth(Message):
    """EVALUATOR ONLY. Rock positions and classes; nothing in the autonomy loop may read it."""

    rocks: list[RockTruth] = Field(max_length=10_000)
    regions: list[Region] = Field(max_length=MAX_REGIONS)
    size_m: Finite = Field(gt=0.0, le=1.0e4)


class RockInView(Message):
    """EVALUATOR ONLY. A rock the true camera of an image saw: some of its silhouette visible."""

    id: Count
    pixels: Count = Field(ge=1, le=MAX_IMAGE_SIDE**2, description="visible pixels [px]")
    range_m: Finite = Field(
        ge=0.0, le=1.0e4, description="ground-plane distance camera centre -> rock centre [m]"
    )


#: Rocks one image's record may list (a world holds tens; `ImageTruth` stays under 64 KiB).
MAX_IN_VIEW = 1000


class ImageTruth(Message):
    """EVALUATOR ONLY. An image's true label (perception's labelling rule) and camera pose,
    and the simulator's sealed record of the capture: the content hash of the image it sent
    and the rocks its true camera saw. A detection scores only with this evidence
    (`services.evaluator.evidence`).

    The pose and intrinsics let the evaluator map the ground each image showed."""

    VERSION: ClassVar[int] = 3  # v2: time_s, pose, intrinsics; v3: sha256, in_view


    image_id: Name
    label: Label
    rock_id: Count | None = None
    visible_pixels: Count = Field(0, le=MAX_IMAGE_SIDE**2)
    time_s: MissionTime = Field(description="mission time of the capture [s]")
    pose: CameraPose = Field(description="camera pose at capture (as in the `Image`)")
    intrinsics: Intrinsics = Field(description="pinhole intrinsics of the image [px]")
    sha256: Digest | None = Field(
        None, description="`image_sha256` of the image as sent (None: not recorded)"
    )
    in_view: list[RockInView] | None = Field(
        None,
        max_length=MAX_IN_VIEW,
        description="every rock with a visible pixel in the true view (None: not recorded)",
    )
