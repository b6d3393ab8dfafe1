"""The map server's contracts: updates to Phi_c (the science prior, detections, imaged
ground), queries for Phi_c and for a sweep's Phi_f (with the ground in view), and map events."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from common.messages.base import Message
from common.messages.camera import CameraPose, Intrinsics
from common.messages.fields import (
    MAX_GRID,
    Count,
    Finite,
    Flag,
    Metres,
    MissionTime,
    Name,
    Rotation,
    Text,
    Vector3,
    array,
)
from common.messages.perception import Detection
from common.messages.world import MAX_REGIONS, Region


class PriorUpdate(Message):
    """Science prior: scale Phi_c inside the regions of interest (paper: x50).

    ``prior_id`` names this prior: the map server applies a prior once, however often and by
    whichever path it arrives (a restarted ground station sends it again).
    """

    VERSION: ClassVar[int] = 2  # v2: prior_id

    prior_id: Name
    regions: list[Region] = Field(min_length=1, max_length=MAX_REGIONS)
    scale: Finite = Field(
        50.0,
        ge=1.0,
        le=1.0e4,
        description="Phi_c factor inside the regions [-]: paper x50; at most 10^4 (beyond "
        "that the regions hold all of Phi_c anyway)",
    )


class DetectionUpdate(Message):
    """Apply a detection to Phi_c (and to the sweep's Phi_f when ``sweep_id`` is given)."""

    detection: Detection
    sweep_id: Name | None = None


class GroundImaged(Message):
    """An image was classified: the ground it covers within the identification range has been
    seen and loses information on Phi_c (sent before the image's detection, if any; paper
    Sec. IV-C: "the occupancy map is updated based on whether a rock was identified")."""

    image_id: Name
    time_s: MissionTime
    pose: CameraPose
    intrinsics: Intrinsics


class MapUpdateReply(Message):
    VERSION: ClassVar[int] = 2  # v2: fine_applied

    version: Count
    applied: Flag = Field(description="the update changed Phi_c (False: clipped)")
    fine_applied: Flag = Field(
        False, description="a detection changed the current sweep's Phi_f (it was not clipped)"
    )
    detail: Text = ""


PhiCKind = Literal["paper", "unseen"]
"""Which Phi_c a query wants: the map as Sec. IV-B keeps it (``paper``), or the same map with
the ground every image has shown taken out (``unseen``: what the body can still bring the
camera to; the coverage methods' body map, docs/design.md)."""


class PhiCRequest(Message):
    min_version: Count = 0
    kind: PhiCKind = Field("paper", description="which Phi_c (PhiCKind)")


#: Phi_c as it travels: (n, m) positive densities, n, m <= MAX_GRID.
PhiC = Annotated[np.ndarray, *array((None, None), max_size=MAX_GRID**2, nonnegative=True)]
#: Phi_f as it travels: (yaw cells, pitch cells) of the mast range, at most 0.5 deg cells.
PhiF = Annotated[np.ndarray, *array((None, None), max_size=720 * 360, nonnegative=True)]


class PhiCReply(Message):
    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # (MAX_GRID, MAX_GRID) float64 = 2 MB + detections

    version: Count
    phi: PhiC = Field(description="(100, 100) density, phi[ix, iy] per docs/conventions.md")
    detections: list[tuple[Metres, Metres, Text]] = Field(
        default_factory=list, max_length=10_000, description="applied detections (x, y, label)"
    )


PhiFKind = Literal["paper", "unseen"]
"""How Phi_f is built (services/map_server/maps.py): ``paper`` projects Phi_c through the
terrain (Sec. IV-C, with the configured pitch bands or area push-forward); ``unseen`` pushes
forward only the ground the camera can still learn from this stop (bl-eto+, docs/design.md)."""


class SweepRequest(Message):
    """Build (or fetch) the frozen Phi_f for a camera sweep from the given mast pose."""

    sweep_id: Name
    camera_position: Vector3 = Field(description="(3,) [m]")
    R_world_body: Rotation = Field(description="(3,3)")
    kind: PhiFKind = Field("paper", description="how Phi_f is built (PhiFKind)")
    body_position: Vector3 | None = Field(
        None, description="body centre (3,) [m]; kind 'unseen' needs it (the body's own box)"
    )
    with_view: Flag = Field(
        False, description="also return the ground in view from this stop (`GroundInView`)"
    )


#: Most ground cells a `GroundInView` carries: a 5 m disc on 0.25 m cells is ~1,260; a
#: 10 m one ~5,000.
MAX_VIEW_CELLS = 20_000
ViewArray = Annotated[np.ndarray, *array((None,), max_size=MAX_VIEW_CELLS, bound=1.0e6)]


class GroundInView(Message):
    """The ground a camera at this stop could image: every cell of the map server's imaged-
    ground grid within the identification range that the terrain does not hide and the
    rover's body does not block, as the mast angles that centre it in the image."""

    MAX_BYTES: ClassVar[int] = 6 * 8 * MAX_VIEW_CELLS + 4096

    yaw: ViewArray = Field(description="(N,) mast yaw that points the optical axis at it [rad]")
    pitch: ViewArray = Field(description="(N,) mast pitch that does [rad]")
    area_m2: ViewArray = Field(description="(N,) ground area of the cell [m^2]")
    phi_c: ViewArray = Field(description="(N,) Phi_c there [1/m^2]")
    seen: ViewArray = Field(description="(N,) 1 where an earlier image showed it, else 0")
    range_m: Finite = Field(gt=0.0, le=1.0e3, description="identification range used [m]")

    @model_validator(mode="after")
    def _same_length(self) -> GroundInView:
        n = {len(self.yaw), len(self.pitch), len(self.area_m2), len(self.phi_c), len(self.seen)}
        if len(n) != 1:
            raise ValueError(f"view arrays differ in length: {sorted(n)}")
        return self


class PhiFReply(Message):
    MAX_BYTES: ClassVar[int] = 3 * 1024 * 1024  # (720, 360) float64 = 2 MB, plus the view

    sweep_id: Name
    phi: PhiF = Field(description="(270, 180) density over yaw x pitch, 1 deg cells")
    phi_c_version: Count
    kind: PhiFKind = Field("paper", description="how it was built")
    camera: Intrinsics | None = Field(None, description="the camera it was built for")
    view: GroundInView | None = Field(None, description="the ground in view (with_view)")


MapEventKind = Literal["prior", "detection", "clipped", "recovered", "imaged"]


class MapEvent(Message):
    VERSION: ClassVar[int] = 2  # v2: kind "imaged"

    version: Count
    kind: MapEventKind
    detail: Text = ""
    time_s: MissionTime = 0.0
