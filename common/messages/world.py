"""What is known of the world before the mission, as from orbit: the terrain (`DemReply`)
and the science team's regions of interest. No rocks."""

from __future__ import annotations

from typing import Annotated, ClassVar

import numpy as np
from pydantic import Field, model_validator

from common.messages.base import Message
from common.messages.camera import Intrinsics
from common.messages.fields import (
    Finite,
    Metres,
    Name,
    array,
)


class DemReply(Message):
    """Terrain elevation model (as from orbit): heights[i, j] at x=i*size/(n-1), y=j*size/(n-1)."""

    MAX_BYTES: ClassVar[int] = 9 * 1024 * 1024  # up to 1025 x 1025 float64 (the world's bound)

    heights: Annotated[np.ndarray, *array((None, None), max_size=1025**2, bound=1.0e4)] = Field(
        description="(n, n) [m], n <= 1025 (the world generator's bound)"
    )
    size_m: Finite = Field(gt=0.0, le=1.0e4, description="side of the square [m]")
    camera: Intrinsics | None = Field(
        None,
        description="the mast camera's calibration (known before the mission, like the "
        "terrain); None from a simulator that does not say",
    )


class Region(Message):
    name: Name
    x_min: Metres
    x_max: Metres
    y_min: Metres
    y_max: Metres

    @model_validator(mode="after")
    def _ordered(self) -> Region:
        if not (self.x_min < self.x_max and self.y_min < self.y_max):
            raise ValueError("a region needs x_min < x_max and y_min < y_max")
        return self


#: Most regions of interest a prior or the orbital data may carry (the paper has two).
MAX_REGIONS = 16


class OrbitalData(Message):
    """What the science team knows from orbit: the regions of interest. No rocks."""

    regions: list[Region] = Field(max_length=MAX_REGIONS)
    size_m: Finite = Field(gt=0.0, le=1.0e4)
