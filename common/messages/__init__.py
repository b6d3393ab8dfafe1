"""Message contracts: every payload on the bus is one of these pydantic models.

Each model carries a schema name and a version; `encode` wraps it in the msgpack envelope of
`common.codec`, `decode` checks name, version and fields and raises `DecodeError` with the reason.
Bump ``VERSION`` whenever a field changes meaning or type; a peer on another version gets a clear
"wrong version" error instead of silently misreading. Units are in brackets; angles in radians.
docs/messages.md lists them all (generated from this package by `python -m deploy.docs`).

Fields are strict and bounded, so bad input costs little and changes nothing: numbers are
numbers (``"1.0"`` and ``True`` are refused), finite, and within a physical bound stated with
its reason (`fields`); strings and lists have lengths; arrays have a dtype, a shape and a size
limit (`array`). Each model's ``MAX_BYTES`` bounds its encoded size, which the bus checks
before decoding anything.

This module is the one place that lists the contract set: import every contract, field type
and helper from here (``from common.messages import RoverState``), never from the module that
defines it. The modules, by subject, in the order imported below, which is the order the
contracts register in `REGISTRY` and so the order of docs/messages.md:

- `fields`: the bounded field types, `array` specs, rock labels and camera methods;
- `base`: `Message`, `REGISTRY`, `encode` / `decode` / `describe`, error replies, acks and
  heartbeats;
- `rover`: the mission clock, the rover's state, and its drive, camera and advance requests;
- `camera`: intrinsics, the camera pose, `Image` and its content hash (`image_sha256`);
- `world`: what is known from orbit: the terrain and the regions of interest;
- `truth`: EVALUATOR ONLY: rocks and what each image truly showed;
- `perception`: classifications and detections;
- `maps`: Phi_c and Phi_f: their updates, queries and events;
- `planners`: coarse and fine plan requests and replies;
- `mission`: the executive's status, plans and last word, and perception's image labels;
- `carriers`: messages that carry encoded messages: the link's frame, the durable history.
"""

# isort: off
# (the order of these imports is the order of REGISTRY, so of docs/messages.md)
from common.messages.fields import (
    Finite,
    Count,
    Flag,
    MissionTime,
    Duration,
    Metres,
    Angle,
    Probability,
    Pixel,
    MAX_TEXT,
    Text,
    brief,
    Name,
    Digest,
    array,
    NDArray,
    Vector3,
    Rotation,
    Label,
    ROCK_LABELS,
    LABELS,
    Method,
    MAX_GRID,
)
from common.messages.base import (
    Message,
    REGISTRY,
    encode,
    decode,
    describe,
    ErrorCode,
    MAX_REASON,
    ErrorReply,
    Empty,
    Ack,
    Heartbeat,
)
from common.messages.rover import (
    ClockTick,
    RoverState,
    DriveRequest,
    DriveReply,
    PointCameraRequest,
    PointCameraReply,
    AdvanceRequest,
    AdvanceReply,
)
from common.messages.camera import (
    MAX_IMAGE_SIDE,
    Intrinsics,
    CameraPose,
    Image,
    image_sha256,
)
from common.messages.world import (
    DemReply,
    Region,
    MAX_REGIONS,
    OrbitalData,
)
from common.messages.truth import (
    RockTruth,
    GroundTruth,
    RockInView,
    MAX_IN_VIEW,
    ImageTruth,
)
from common.messages.perception import (
    Detection,
    Classification,
)
from common.messages.maps import (
    PriorUpdate,
    DetectionUpdate,
    GroundImaged,
    MapUpdateReply,
    PhiCKind,
    PhiCRequest,
    PhiC,
    PhiF,
    PhiCReply,
    PhiFKind,
    SweepRequest,
    MAX_VIEW_CELLS,
    ViewArray,
    GroundInView,
    PhiFReply,
    MapEventKind,
    MapEvent,
)
from common.messages.planners import (
    MAX_HORIZON,
    CoarsePlanRequest,
    PlannerStatus,
    CoarsePlanReply,
    FinePlanRequest,
    FinePlanReply,
)
from common.messages.mission import (
    MissionStatus,
    END_OF_MISSION,
    MissionDone,
    PlanEvent,
    FinePlanEvent,
    ImageLabel,
)
from common.messages.carriers import (
    LinkFrame,
    MAX_HISTORY_PAGE,
    HistoryRequest,
    HistoryEntry,
    HistoryReply,
)
# isort: on

__all__ = [
    "END_OF_MISSION",
    "LABELS",
    "MAX_GRID",
    "MAX_HISTORY_PAGE",
    "MAX_HORIZON",
    "MAX_IMAGE_SIDE",
    "MAX_IN_VIEW",
    "MAX_REASON",
    "MAX_REGIONS",
    "MAX_TEXT",
    "MAX_VIEW_CELLS",
    "REGISTRY",
    "ROCK_LABELS",
    "Ack",
    "AdvanceReply",
    "AdvanceRequest",
    "Angle",
    "CameraPose",
    "Classification",
    "ClockTick",
    "CoarsePlanReply",
    "CoarsePlanRequest",
    "Count",
    "DemReply",
    "Detection",
    "DetectionUpdate",
    "Digest",
    "DriveReply",
    "DriveRequest",
    "Duration",
    "Empty",
    "ErrorCode",
    "ErrorReply",
    "FinePlanEvent",
    "FinePlanReply",
    "FinePlanRequest",
    "Finite",
    "Flag",
    "GroundImaged",
    "GroundInView",
    "GroundTruth",
    "Heartbeat",
    "HistoryEntry",
    "HistoryReply",
    "HistoryRequest",
    "Image",
    "ImageLabel",
    "ImageTruth",
    "Intrinsics",
    "Label",
    "LinkFrame",
    "MapEvent",
    "MapEventKind",
    "MapUpdateReply",
    "Message",
    "Method",
    "Metres",
    "MissionDone",
    "MissionStatus",
    "MissionTime",
    "NDArray",
    "Name",
    "OrbitalData",
    "PhiC",
    "PhiCKind",
    "PhiCReply",
    "PhiCRequest",
    "PhiF",
    "PhiFKind",
    "PhiFReply",
    "Pixel",
    "PlanEvent",
    "PlannerStatus",
    "PointCameraReply",
    "PointCameraRequest",
    "PriorUpdate",
    "Probability",
    "Region",
    "RockInView",
    "RockTruth",
    "Rotation",
    "RoverState",
    "SweepRequest",
    "Text",
    "Vector3",
    "ViewArray",
    "array",
    "brief",
    "decode",
    "describe",
    "encode",
    "image_sha256",
]
