"""Message contracts: every payload on the bus is one of these pydantic models.

Each model carries a schema name and a version; `encode` wraps it in the msgpack envelope of
`common.codec`, `decode` checks name, version and fields and raises `DecodeError` with the reason.
Bump ``VERSION`` whenever a field changes meaning or type; a peer on another version gets a clear
"wrong version" error instead of silently misreading. Units are in brackets; angles in radians.
docs/messages.md lists them all (generated from this module by `deploy.tap --schemas`).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, TypeVar

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer, ValidationError

from common.codec import DecodeError, pack_envelope, unpack_envelope


def _as_ndarray(value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise ValueError("object arrays are not accepted")
        return value
    raise ValueError(f"expected an ndarray, got {type(value).__name__}")


NDArray = Annotated[
    np.ndarray,
    BeforeValidator(_as_ndarray),
    PlainSerializer(lambda a: a, return_type=Any),
]
"""A numpy array field; travels as dtype + shape + raw bytes."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
"""A float that must be finite: NaN and inf are rejected at decode time."""

Label = Literal["igneous", "sedimentary", "background"]
ROCK_LABELS: tuple[str, ...] = ("igneous", "sedimentary")
LABELS: tuple[str, ...] = ("igneous", "sedimentary", "background")


class Message(BaseModel):
    """Base of every contract: strict fields, arrays allowed, schema name + version."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, frozen=False)

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.SCHEMA = cls.__name__
        if cls.SCHEMA in REGISTRY:
            raise TypeError(f"duplicate message schema {cls.SCHEMA}")
        REGISTRY[cls.SCHEMA] = cls


REGISTRY: dict[str, type[Message]] = {}

M = TypeVar("M", bound=Message)


def encode(msg: Message) -> bytes:
    """Model -> msgpack envelope bytes."""
    return pack_envelope(msg.SCHEMA, msg.VERSION, msg.model_dump(mode="python"))


def decode(data: bytes, expected: type[M] | None = None) -> M | Message:
    """Bytes -> validated model. With ``expected`` the schema must match it exactly."""
    schema, version, body = unpack_envelope(data)
    cls = REGISTRY.get(schema)
    if cls is None:
        raise DecodeError(f"unknown schema {schema!r}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected schema {expected.SCHEMA!r}, got {schema!r}")
    if version != cls.VERSION:
        raise DecodeError(f"schema {schema!r}: wrong version {version}, expected {cls.VERSION}")
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        errors = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}" for e in exc.errors()
        )
        raise DecodeError(f"{schema} v{version} invalid: {errors}") from exc


def describe(data: bytes) -> dict[str, Any]:
    """Best-effort readable form of a payload for taps: envelope fields, arrays summarised."""
    from common.codec import to_jsonable

    schema, version, body = unpack_envelope(data)
    return {"schema": schema, "v": version, "body": to_jsonable(body)}


# ---------------------------------------------------------------------------------------------
# Generic replies


class ErrorReply(Message):
    """Body of every error reply: a machine code and a sentence for the operator."""

    code: Literal["invalid", "decode", "internal", "unavailable", "timeout"]
    reason: str


class Empty(Message):
    """A request that carries no arguments."""


class Ack(Message):
    ok: bool = True
    detail: str = ""


# ---------------------------------------------------------------------------------------------
# Mission clock and the rover's state (published by the simulator bridge)


class ClockTick(Message):
    """Mission time, published by the simulator bridge whenever it advances."""

    mission_time_s: Finite = Field(ge=0.0, description="mission time [s]")


class RoverState(Message):
    """Body and mast state; also published as odometry."""

    VERSION: ClassVar[int] = 2  # v2: camera_position

    time_s: Finite = Field(description="mission time [s]")
    x: Finite = Field(description="[m]")
    y: Finite = Field(description="[m]")
    z: Finite = Field(description="[m]")
    heading: Finite = Field(description="counter-clockwise from +x [rad]")
    roll: Finite = 0.0
    pitch: Finite = 0.0
    mast_yaw: Finite = Field(0.0, description="pan relative to the body [rad]")
    mast_pitch: Finite = Field(0.0, description="tilt, negative down [rad]")
    odometer_m: Finite = Field(0.0, ge=0.0, description="distance driven so far [m]")
    R_world_body: NDArray = Field(default_factory=lambda: np.eye(3), description="(3,3)")
    camera_position: NDArray = Field(
        description="camera optical centre in world (3,) [m]; on the mast's pan and tilt axes, "
        "so it depends on the body pose only"
    )


class DriveRequest(Message):
    x: Finite = Field(description="waypoint [m]")
    y: Finite = Field(description="waypoint [m]")
    timeout_s: Finite = Field(120.0, gt=0.0, description="mission-time budget [s]")


class DriveReply(Message):
    state: RoverState
    reached: bool
    distance_m: Finite = Field(description="distance driven for this request [m]")
    elapsed_s: Finite = Field(description="mission time spent [s]")
    tracking_error_m: Finite = Field(0.0, description="max cross-track error [m]")


class PointCameraRequest(Message):
    yaw: Finite = Field(description="mast pan relative to the body [rad]")
    pitch: Finite = Field(description="mast tilt [rad], negative down")


class PointCameraReply(Message):
    yaw: Finite
    pitch: Finite
    error_rad: Finite = Field(description="tracking error after the slew [rad]")
    elapsed_s: Finite = Field(description="mission time spent slewing [s]")
    time_s: Finite


class AdvanceRequest(Message):
    """Let mission time pass with the rover parked (e.g. charged planning time)."""

    seconds: Finite = Field(ge=0.0, le=3600.0)
    reason: str = ""


class AdvanceReply(Message):
    time_s: Finite


class Intrinsics(Message):
    """Pinhole intrinsics, see docs/conventions.md [px]."""

    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: Finite = Field(gt=0.0)
    fy: Finite = Field(gt=0.0)
    cx: Finite
    cy: Finite


class CameraPose(Message):
    position: NDArray = Field(description="camera centre in world (3,) [m]")
    R_world_cam: NDArray = Field(description="(3,3), columns = optical axes x right, y down, z fwd")
    yaw: Finite = Field(description="mast pan relative to the body [rad]")
    pitch: Finite = Field(description="mast tilt [rad]")
    body_heading: Finite = Field(description="rover heading at capture [rad]")
    R_world_body: NDArray = Field(default_factory=lambda: np.eye(3), description="(3,3)")


class Image(Message):
    """A captured camera image with the pose and intrinsics perception needs."""

    image_id: str
    time_s: Finite
    rgb: NDArray = Field(description="(H, W, 3) uint8")
    pose: CameraPose
    intrinsics: Intrinsics


class DemReply(Message):
    """Terrain elevation model (as from orbit): heights[i, j] at x=i*size/(n-1), y=j*size/(n-1)."""

    heights: NDArray
    size_m: Finite = Field(gt=0.0)


class Region(Message):
    name: str
    x_min: Finite
    x_max: Finite
    y_min: Finite
    y_max: Finite


class OrbitalData(Message):
    """What the science team knows from orbit: the regions of interest. No rocks."""

    regions: list[Region]
    size_m: Finite


class RockTruth(Message):
    id: int
    x: Finite
    y: Finite
    z: Finite
    kind: Literal["igneous", "sedimentary"]
    size_m: Finite


class GroundTruth(Message):
    """EVALUATOR ONLY. Rock positions and classes; nothing in the autonomy loop may read it."""

    rocks: list[RockTruth]
    regions: list[Region]
    size_m: Finite


class ImageTruth(Message):
    """EVALUATOR ONLY. The true label of a captured image by perception's labelling rule."""

    image_id: str
    label: Label
    rock_id: int | None = None
    visible_pixels: int = 0


# ---------------------------------------------------------------------------------------------
# Perception


class Detection(Message):
    """A rock seen in an image, projected onto the terrain (the paper's gamma^-1)."""

    image_id: str
    time_s: Finite
    label: Literal["igneous", "sedimentary"]
    confidence: Finite = Field(ge=0.0, le=1.0)
    pixel: tuple[Finite, Finite] = Field(description="(u, v) of the rock in the image [px]")
    position: tuple[Finite, Finite, Finite] | None = Field(
        description="estimated world position [m]; None when the ray missed the terrain"
    )
    bearing_yaw: Finite = Field(description="mast-space yaw of the detection ray [rad]")
    bearing_pitch: Finite = Field(description="mast-space pitch of the detection ray [rad]")
    pose: CameraPose


class Classification(Message):
    image_id: str
    label: Label
    confidence: Finite = Field(ge=0.0, le=1.0)
    probabilities: list[Finite] = Field(description="igneous, sedimentary, background")
    detection: Detection | None = None
    inference_ms: Finite = 0.0


# ---------------------------------------------------------------------------------------------
# Maps


class PriorUpdate(Message):
    """Science prior: scale Phi_c inside the regions of interest (paper: x50)."""

    regions: list[Region]
    scale: Finite = Field(50.0, gt=0.0)


class DetectionUpdate(Message):
    """Apply a detection to Phi_c (and to the sweep's Phi_f when ``sweep_id`` is given)."""

    detection: Detection
    sweep_id: str | None = None


class GroundImaged(Message):
    """An image was classified: the ground it covers within the identification range has been
    seen and loses information on Phi_c (sent before the image's detection, if any; paper
    Sec. IV-C: "the occupancy map is updated based on whether a rock was identified")."""

    image_id: str
    time_s: Finite
    pose: CameraPose
    intrinsics: Intrinsics


class MapUpdateReply(Message):
    VERSION: ClassVar[int] = 2  # v2: fine_applied

    version: int
    applied: bool = Field(description="the update changed Phi_c (False: clipped)")
    fine_applied: bool = Field(
        False, description="a detection changed the current sweep's Phi_f (it was not clipped)"
    )
    detail: str = ""


class PhiCRequest(Message):
    min_version: int = 0


class PhiCReply(Message):
    version: int
    phi: NDArray = Field(description="(100, 100) density, phi[ix, iy] per docs/conventions.md")
    detections: list[tuple[Finite, Finite, str]] = Field(
        default_factory=list, description="applied detections (x, y, label)"
    )


class SweepRequest(Message):
    """Build (or fetch) the frozen Phi_f for a camera sweep from the given mast pose."""

    sweep_id: str
    camera_position: NDArray = Field(description="(3,) [m]")
    R_world_body: NDArray = Field(description="(3,3)")


class PhiFReply(Message):
    sweep_id: str
    phi: NDArray = Field(description="(270, 180) density over yaw x pitch, 1 deg cells")
    phi_c_version: int


MapEventKind = Literal["prior", "detection", "clipped", "recovered", "imaged"]


class MapEvent(Message):
    VERSION: ClassVar[int] = 2  # v2: kind "imaged"

    version: int
    kind: MapEventKind
    detail: str = ""
    time_s: Finite = 0.0


# ---------------------------------------------------------------------------------------------
# Planners


class CoarsePlanRequest(Message):
    VERSION: ClassVar[int] = 2  # v2: visited

    phi: NDArray = Field(description="(100, 100) Phi_c, any positive array (normalised inside)")
    start: tuple[Finite, Finite, Finite] = Field(description="(x [m], y [m], heading [rad])")
    steps_executed: int = Field(
        0, ge=0, description="steps of the previous plan executed since (warm start shift)"
    )
    visited: NDArray | None = Field(
        None,
        description="(n, 2) body positions at the past coarse steps, oldest first [m]; the "
        "planner keeps its last memory_steps in c_k",
    )


PlannerStatus = Literal["solved", "acceptable", "max_iter", "failed"]
"""Outcome of a planner's IPOPT solve (`common.ergodic.solve_status`); on "max_iter" and
"failed" the plan is the planner's best feasible one."""


class CoarsePlanReply(Message):
    VERSION: ClassVar[int] = 2  # v2: status is a PlannerStatus

    states: NDArray = Field(description="(T+1, 3) x, y, heading")
    controls: NDArray = Field(description="(T, 2) speed [m/step], turn [rad/step]")
    ergodic_metric: Finite
    status: PlannerStatus
    iterations: int
    solve_ms: Finite


class FinePlanRequest(Message):
    phi: NDArray = Field(description="(270, 180) Phi_f")
    start: tuple[Finite, Finite] = Field(description="(yaw, pitch) [rad]")
    steps: int = Field(5, ge=1, le=50, description="camera steps left in the sweep")
    visited: NDArray | None = Field(None, description="(k, 2) poses imaged so far this sweep")


class FinePlanReply(Message):
    VERSION: ClassVar[int] = 2  # v2: status is a PlannerStatus

    states: NDArray = Field(description="(steps, 2) yaw, pitch [rad] to image at")
    ergodic_metric: Finite
    status: PlannerStatus
    solve_ms: Finite


# ---------------------------------------------------------------------------------------------
# Executive and mission


class MissionStatus(Message):
    """Published by the executive after every coarse step (and downlinked to the ground)."""

    time_s: Finite = Field(description="mission time [s]")
    method: Literal["bl-eto", "fixed", "random"]
    phase: str = Field(description="e.g. planning, sweeping, driving, done")
    coarse_step: int = 0
    images: int = 0
    detections: int = 0
    coarse_replans: int = 0
    fine_replans: int = 0
    odometer_m: Finite = 0.0
    x: Finite = 0.0
    y: Finite = 0.0

    def summary(self) -> str:
        return (
            f"{self.phase:<9} step {self.coarse_step:4d}  images {self.images:4d}  "
            f"detections {self.detections:3d}  driven {self.odometer_m:7.1f} m  "
            f"replans {self.coarse_replans}/{self.fine_replans}"
        )


class MissionDone(Message):
    """The executive's last word: the mission clock reached the end (or it gave up)."""

    time_s: Finite
    method: Literal["bl-eto", "fixed", "random"]
    reason: str
    images: int
    detections: int
    coarse_replans: int
    fine_replans: int
    coarse_steps: int


class PlanEvent(Message):
    """A coarse plan the executive adopted (for figures and operators)."""

    time_s: Finite
    states: NDArray = Field(description="(T+1, 3) x, y, heading")
    ergodic_metric: Finite
    reason: str = Field(description="initial, detection, exhausted, failed-fallback")


# ---------------------------------------------------------------------------------------------
# Evaluation and the Earth-Mars link (appended by the evaluator/ground agent)


class ImageLabel(Message):
    """Perception's label for one classified image, published for EVERY image (the evaluator
    scores image-label accuracy against `ImageTruth`; `Classification` is only a reply)."""

    image_id: str
    label: Label
    confidence: Finite = Field(ge=0.0, le=1.0)
    time_s: Finite = Field(description="mission time of the capture [s]")


class LinkFrame(Message):
    """A message handed to the Earth-Mars link together with its send time.

    The link delivers the inner message (``payload``, an encoded message) one light time after
    ``sent_s``; a plain message on a link key counts as sent when the link receives it. A send
    time before the mission start (negative) models e.g. the science prior uplinked one light
    time before the mission; a send time in the future is clamped to the link's present.
    """

    sent_s: Finite = Field(description="mission time the ground/rover sent it [s]; may be < 0")
    payload: bytes = Field(description="encode(<message>)")
