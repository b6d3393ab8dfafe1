"""Message contracts: every payload on the bus is one of these pydantic models.

Each model carries a schema name and a version; `encode` wraps it in the msgpack envelope of
`common.codec`, `decode` checks name, version and fields and raises `DecodeError` with the reason.
Bump ``VERSION`` whenever a field changes meaning or type; a peer on another version gets a clear
"wrong version" error instead of silently misreading. Units are in brackets; angles in radians.
docs/messages.md lists them all (generated from this module by `python -m deploy.docs`).

Fields are strict and bounded, so bad input costs little and changes nothing: numbers are
numbers (``"1.0"`` and ``True`` are refused), finite, and within a physical bound stated with
its reason (the field types below); strings and lists have lengths; arrays have a dtype, a
shape and a size limit (`array`). Each model's ``MAX_BYTES`` bounds its encoded size, which
the bus checks before decoding anything.
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal, TypeVar, overload

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainSerializer,
    ValidationError,
    WithJsonSchema,
    model_validator,
)

from common.clock_guard import LONGEST_REQUEST_S
from common.codec import DecodeError, pack_envelope, safe_text, unpack_envelope

# ---------------------------------------------------------------------------------------------
# Field types: strict scalars with physical bounds, bounded strings, arrays with a spec


def _number(value: Any) -> float:
    """A finite real number: int, float or a numpy scalar; never a bool or a string."""
    if isinstance(value, bool | np.bool_) or not isinstance(
        value, int | float | np.integer | np.floating
    ):
        raise ValueError(f"expected a number, got {type(value).__name__}")
    number = float(value)
    if not np.isfinite(number):
        raise ValueError(f"must be finite, got {number}")
    return number


def _integer(value: Any) -> int:
    """An integer: int or a numpy integer; never a bool, a float or a string."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ValueError(f"expected an integer, got {type(value).__name__}")
    return int(value)


def _boolean(value: Any) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"expected true or false, got {type(value).__name__}")
    return bool(value)


def _text(value: Any) -> str:
    if not isinstance(value, str):
        raise ValueError(f"expected a string, got {type(value).__name__}")
    return value


def _bytes(value: Any) -> bytes:
    if not isinstance(value, bytes):
        raise ValueError(f"expected bytes, got {type(value).__name__}")
    return value


Finite = Annotated[float, BeforeValidator(_number), Field(allow_inf_nan=False)]
"""A finite real number (NaN, inf, strings and booleans are refused at decode time)."""
Count = Annotated[int, BeforeValidator(_integer), Field(ge=0, le=1_000_000_000)]
"""A count or an index: a non-negative integer."""
Flag = Annotated[bool, BeforeValidator(_boolean)]
MissionTime = Annotated[
    float,
    BeforeValidator(_number),
    Field(ge=0.0, le=1.0e10, allow_inf_nan=False, description="mission time [s]"),
]
"""Mission time [s]: from 0 to 10^10 s (a mission is hours; no clock runs 300 years)."""
Duration = Annotated[float, BeforeValidator(_number), Field(ge=0.0, le=1.0e10, allow_inf_nan=False)]
"""A non-negative span of time [s] (or of wall time [ms] where so named), at most 10^10."""
Metres = Annotated[float, BeforeValidator(_number), Field(ge=-1.0e4, le=1.0e4, allow_inf_nan=False)]
"""A world coordinate or length [m]: within 10 km (the workspace is 100 m a side)."""
Angle = Annotated[float, BeforeValidator(_number), Field(ge=-50.0, le=50.0, allow_inf_nan=False)]
"""An angle [rad], wrapped or not: within +-50 rad (8 turns)."""
Probability = Annotated[float, BeforeValidator(_number), Field(ge=0.0, le=1.0, allow_inf_nan=False)]
Pixel = Annotated[float, BeforeValidator(_number), Field(ge=-1.0e5, le=1.0e5, allow_inf_nan=False)]
"""An image coordinate [px]: within 10^5 px (images are at most 1024 px a side)."""

MAX_TEXT = 200
Text = Annotated[str, BeforeValidator(_text), Field(max_length=MAX_TEXT)]
"""A sentence for people (a reason, a detail): at most 200 characters."""


def brief(text: str, limit: int = MAX_TEXT) -> str:
    """``text`` cut to ``limit`` characters (the last one an ellipsis): what a service writes
    into a `Text` field from its input (names, ids) always fits the contract."""
    return text if len(text) <= limit else text[: limit - 1] + "…"


Name = Annotated[
    str, BeforeValidator(_text), Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:+-]+$")
]
"""An identifier (image, sweep, region, request): 1 to 64 of A-Z a-z 0-9 _ . : + -."""

Digest = Annotated[str, BeforeValidator(_text), Field(pattern=r"^[0-9a-f]{64}$")]
"""A SHA-256 digest: 64 lowercase hex digits (`image_sha256`)."""


def array(
    shape: tuple[int | None, ...] | None,
    dtypes: tuple[str, ...] = ("float64", "float32"),
    max_size: int = 1_000_000,
    finite: bool = True,
    bound: float | None = None,
    nonnegative: bool = False,
    rotation: bool = False,
) -> tuple[Any, ...]:
    """An ndarray field's metadata, for ``Annotated[np.ndarray, *array(...)]``: the field
    travels as dtype + shape + raw bytes, checked on arrival.

    ``shape`` gives each dimension's length (None: any); ``max_size`` bounds the element
    count; float arrays must be finite; ``bound`` bounds every |value|; ``nonnegative``
    refuses negative values; ``rotation`` demands a proper rotation (R^T R = I, det R = 1).
    """

    def check(a: np.ndarray) -> np.ndarray:
        if a.dtype.name not in dtypes:
            raise ValueError(f"dtype {a.dtype.name}, expected one of {', '.join(dtypes)}")
        if a.size > max_size:
            raise ValueError(f"{a.size} elements, at most {max_size}")
        if shape is not None and (
            a.ndim != len(shape)
            or any(w is not None and n != w for n, w in zip(a.shape, shape, strict=True))
        ):
            want = "(" + ", ".join("n" if w is None else str(w) for w in shape) + ")"
            raise ValueError(f"shape {a.shape}, expected {want}")
        if a.dtype.kind == "f" and finite and not np.all(np.isfinite(a)):
            raise ValueError("values must be finite")
        if bound is not None and a.size and np.abs(a).max() > bound:
            raise ValueError(f"values must be within +-{bound:g}")
        if nonnegative and a.size and a.min() < 0:
            raise ValueError("values must be >= 0")
        if rotation and (
            not np.allclose(a.T @ a, np.eye(3), atol=1e-6) or np.linalg.det(a) < 0.0
        ):
            raise ValueError("not a rotation matrix (R^T R != I or det R < 0)")
        return a

    schema = {
        "type": "object",
        "description": "ndarray: msgpack extension 1 holding [dtype, shape] and raw bytes",
        # the whole spec, so tools (docs, the fuzzer) can build values from the schema alone
        "x-ndarray": {"dtypes": list(dtypes), "shape": list(shape) if shape else None,
                      "max_size": max_size, "finite": finite, "bound": bound,
                      "nonnegative": nonnegative, "rotation": rotation},
    }
    return (
        BeforeValidator(_as_ndarray),
        AfterValidator(check),
        PlainSerializer(lambda a: a, return_type=Any),
        WithJsonSchema(schema),
    )


def _as_ndarray(value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise ValueError("object arrays are not accepted")
        return value
    raise ValueError(f"expected an ndarray, got {type(value).__name__}")


NDArray = Annotated[
    np.ndarray, *array(None, dtypes=("float64", "float32", "int64", "int32", "uint8", "bool"))
]
"""An ndarray field of any shape (bounded size, finite when float)."""
Vector3 = Annotated[np.ndarray, *array((3,), bound=1.0e4)]
"""A point in the world (3,) [m], within 10 km."""
Rotation = Annotated[np.ndarray, *array((3, 3), rotation=True)]
"""A rotation matrix (3, 3)."""

Label = Literal["igneous", "sedimentary", "background"]
ROCK_LABELS: tuple[str, ...] = ("igneous", "sedimentary")
LABELS: tuple[str, ...] = ("igneous", "sedimentary", "background")
Method = Literal["bl-eto", "bl-eto+", "fixed", "random", "nbv", "sweep"]
"""The camera methods (services/executive/methods: one module each; a test checks the two
lists agree): the paper's three, coverage-aware BL-ETO and two coverage baselines."""
#: Largest grid side of Phi_c a map server may use [cells] (100 in the paper; 400 in the
#: scaling benchmark).
MAX_GRID = 512


class Message(BaseModel):
    """Base of every contract: strict fields, arrays allowed, schema name + version."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, frozen=False)

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    #: Largest encoded payload [bytes] a receiver accepts before decoding (the bus refuses a
    #: bigger one with ``too_large`` at constant cost); sized from the fields' own bounds.
    MAX_BYTES: ClassVar[int] = 64 * 1024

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


@overload
def decode(data: bytes, expected: type[M]) -> M: ...
@overload
def decode(data: bytes, expected: None = None) -> Message: ...
def decode(data: bytes, expected: type[M] | None = None) -> M | Message:
    """Bytes -> validated model. With ``expected`` the schema must match it exactly."""
    schema, version, body = unpack_envelope(data)
    cls = REGISTRY.get(schema)
    if cls is None:
        raise DecodeError(f"unknown schema {safe_text(schema, 80)}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected schema {expected.SCHEMA!r}, got {safe_text(schema, 80)}")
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


ErrorCode = Literal[
    "invalid", "decode", "internal", "unavailable", "timeout", "too_large", "expired"
]
#: Longest error reason sent back [characters].
MAX_REASON = 500


class ErrorReply(Message):
    """Body of every error reply: a machine code and a sentence for the operator.

    Codes: ``too_large`` (payload over the key's limit, refused before decoding), ``decode``
    (not a valid message of the expected schema), ``invalid`` (valid message, refused by the
    service), ``expired`` (its deadline passed first), ``unavailable`` (a dependency is
    missing, try again), ``internal`` (a bug), ``timeout``.
    """

    code: ErrorCode
    reason: str = Field(max_length=MAX_REASON)


class Empty(Message):
    """A request that carries no arguments."""


class Ack(Message):
    ok: Flag = True
    detail: Text = ""


# ---------------------------------------------------------------------------------------------
# Mission clock and the rover's state (published by the simulator bridge)


class Heartbeat(Message):
    """A service's event loop is alive (published from the loop every ``heartbeat_s``; the
    launcher kills and restarts a service whose heartbeats stop while its process lives)."""

    VERSION: ClassVar[int] = 2  # v2: alarm

    service: Name
    seq: Count
    loop_lag_ms: Duration = Field(description="how late the loop woke for this beat [ms]")
    uptime_s: Duration = Field(description="wall time since the service went active [s]")
    alarm: str = Field(
        "",
        max_length=MAX_REASON,
        description="the service's last alarm, e.g. a run of refused clock ticks and its cause "
        "(common/clock_guard.py); empty if none",
    )


class ClockTick(Message):
    """Mission time, published by the simulator bridge whenever it advances."""

    mission_time_s: MissionTime


class RoverState(Message):
    """Body and mast state; also published as odometry."""

    VERSION: ClassVar[int] = 2  # v2: camera_position

    time_s: MissionTime
    x: Metres = Field(description="[m]")
    y: Metres = Field(description="[m]")
    z: Metres = Field(description="[m]")
    heading: Angle = Field(description="counter-clockwise from +x [rad]")
    roll: Angle = 0.0
    pitch: Angle = 0.0
    mast_yaw: Angle = Field(0.0, description="pan relative to the body [rad]")
    mast_pitch: Angle = Field(0.0, description="tilt, negative down [rad]")
    odometer_m: Finite = Field(
        0.0, ge=0.0, le=1.0e6, description="distance driven so far [m]; at most 1000 km"
    )
    R_world_body: Rotation = Field(default_factory=lambda: np.eye(3), description="(3,3)")
    camera_position: Vector3 = Field(
        description="camera optical centre in world (3,) [m]; on the mast's pan and tilt axes, "
        "so it depends on the body pose only"
    )


class DriveRequest(Message):
    x: Metres = Field(description="waypoint [m]")
    y: Metres = Field(description="waypoint [m]")
    timeout_s: Finite = Field(
        120.0,
        gt=0.0,
        le=LONGEST_REQUEST_S,
        description="mission-time budget [s]; at most 600 s (a coarse step is <= 5.5 m at "
        "0.3 m/s, ~20 s; clock followers refuse jumps over 900 s)",
    )


class DriveReply(Message):
    VERSION: ClassVar[int] = 2  # v2: flipped, at_edge

    state: RoverState
    reached: Flag
    flipped: Flag = Field(
        False, description="the body tipped over (beyond the simulator's flip limit): for good"
    )
    at_edge: Flag = Field(
        False, description="stopped at the geofence: the terrain's edge is a footprint away"
    )
    distance_m: Finite = Field(ge=0.0, le=1.0e4, description="driven for this request [m]")
    elapsed_s: Duration = Field(description="mission time spent [s]")
    tracking_error_m: Finite = Field(0.0, ge=0.0, le=1.0e4, description="max cross-track [m]")


class PointCameraRequest(Message):
    yaw: Finite = Field(
        ge=-np.pi, le=np.pi, description="mast pan relative to the body [rad], within +-pi"
    )
    pitch: Finite = Field(
        ge=-np.pi / 2, le=np.pi / 2, description="mast tilt [rad], negative down, within +-pi/2"
    )


class PointCameraReply(Message):
    yaw: Angle
    pitch: Angle
    error_rad: Finite = Field(ge=0.0, le=10.0, description="tracking error after the slew [rad]")
    elapsed_s: Duration = Field(description="mission time spent slewing [s]")
    time_s: MissionTime


class AdvanceRequest(Message):
    """Let mission time pass with the rover parked (e.g. charged planning time)."""

    seconds: Finite = Field(
        ge=0.0,
        le=LONGEST_REQUEST_S,
        description="[s]; at most 600 s (the longest charge is a plan, tens of seconds; clock "
        "followers refuse jumps over 900 s)",
    )
    reason: Text = ""


class AdvanceReply(Message):
    time_s: MissionTime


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


# ---------------------------------------------------------------------------------------------
# Perception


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


# ---------------------------------------------------------------------------------------------
# Maps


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


# ---------------------------------------------------------------------------------------------
# Planners

#: Longest coarse horizon a plan may carry [steps] (paper T = 48; the scaling study 192).
MAX_HORIZON = 1000


class CoarsePlanRequest(Message):
    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # Phi_c (<= 2 MB) plus the visited track
    VERSION: ClassVar[int] = 2  # v2: visited

    phi: PhiC = Field(description="(100, 100) Phi_c, any positive array (normalised inside)")
    start: tuple[Metres, Metres, Angle] = Field(description="(x [m], y [m], heading [rad])")
    steps_executed: Count = Field(
        0, le=MAX_HORIZON, description="steps of the previous plan executed since (warm start)"
    )
    visited: Annotated[
        np.ndarray, *array((None, 2), max_size=2 * 100_000, bound=1.0e4)
    ] | None = Field(
        None,
        description="(n, 2) body positions at the past coarse steps, oldest first [m]; the "
        "planner keeps its last memory_steps in c_k",
    )


PlannerStatus = Literal["solved", "acceptable", "max_iter", "failed"]
"""Outcome of a planner's IPOPT solve (`common.ipopt.solve_status`); on "max_iter" and
"failed" the plan is the planner's best feasible one."""


class CoarsePlanReply(Message):
    VERSION: ClassVar[int] = 2  # v2: status is a PlannerStatus

    states: Annotated[
        np.ndarray, *array((None, 3), max_size=3 * (MAX_HORIZON + 1), bound=1.0e4)
    ] = Field(
        description="(T+1, 3) x, y, heading"
    )
    controls: Annotated[
        np.ndarray, *array((None, 2), max_size=2 * MAX_HORIZON, bound=1.0e4)
    ] = Field(
        description="(T, 2) speed [m/step], turn [rad/step]"
    )
    ergodic_metric: Finite = Field(ge=0.0)
    status: PlannerStatus
    iterations: Count
    solve_ms: Duration


class FinePlanRequest(Message):
    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # Phi_f (<= 2 MB) plus the poses imaged

    phi: PhiF = Field(description="(270, 180) Phi_f")
    start: tuple[Angle, Angle] = Field(description="(yaw, pitch) [rad]")
    steps: Count = Field(5, ge=1, le=50, description="camera steps left in the sweep")
    visited: Annotated[np.ndarray, *array((None, 2), max_size=2 * 1000, bound=50.0)] | None = Field(
        None, description="(k, 2) poses imaged so far this sweep [rad]"
    )
    footprint_deg: tuple[Finite, Finite] | None = Field(
        None,
        description="the image's extent in (yaw, pitch) [deg] (its fields of view): the "
        "metric compares the time average of the images' footprints with Phi_f (bl-eto+); "
        "None: of the poses as points (the paper's Eq. 3)",
    )

    max_slew_deg: Finite | None = Field(
        None,
        gt=0.0,
        le=360.0,
        description="largest slew per image and axis for this plan [deg]; None: the "
        "planner's configured bound (40 deg)",
    )

    @model_validator(mode="after")
    def _footprint_positive(self) -> FinePlanRequest:
        if self.footprint_deg is not None and not all(0.0 < w <= 180.0 for w in self.footprint_deg):
            raise ValueError("footprint_deg must lie in (0, 180] deg on both axes")
        return self


class FinePlanReply(Message):
    VERSION: ClassVar[int] = 2  # v2: status is a PlannerStatus

    states: Annotated[np.ndarray, *array((None, 2), max_size=2 * 50, bound=50.0)] = Field(
        description="(steps, 2) yaw, pitch [rad] to image at"
    )
    ergodic_metric: Finite = Field(ge=0.0)
    status: PlannerStatus
    solve_ms: Duration


# ---------------------------------------------------------------------------------------------
# Executive and mission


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


# ---------------------------------------------------------------------------------------------
# Evaluation and the Earth-Mars link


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


class LinkFrame(Message):
    """A message handed to the Earth-Mars link together with its send time.

    The link delivers the inner message (``payload``, an encoded message) one light time after
    ``sent_s``; a plain message on a link key counts as sent when the link receives it. A send
    time before the mission start (negative) models e.g. the science prior uplinked one light
    time before the mission; a send time in the future is clamped to the link's present.
    """

    MAX_BYTES: ClassVar[int] = 256 * 1024

    sent_s: Finite = Field(
        ge=-1.0e6,
        le=1.0e10,
        description="mission time the ground/rover sent it [s]; may be < 0 (before the start)",
    )
    payload: Annotated[bytes, BeforeValidator(_bytes)] = Field(
        max_length=200 * 1024, description="encode(<message>)"
    )


# ---------------------------------------------------------------------------------------------
# Durable history: what a service has published, read again (common/durable.py)

#: Most entries one `HistoryReply` carries [count].
MAX_HISTORY_PAGE = 1000


class HistoryRequest(Message):
    """A page of what a service has published on one of its keys since the mission began.

    ``topic`` is the key's name in the wiring table (e.g. ``odometry``); entries are numbered
    from 0 in publication order and the page starts at ``start``.
    """

    topic: Name
    start: Count = 0
    limit: Count = Field(MAX_HISTORY_PAGE, ge=1, le=MAX_HISTORY_PAGE)


class HistoryEntry(Message):
    """One publication: when (the publisher's mission time), where, and the message itself."""

    t_s: MissionTime
    key: str = Field(min_length=1, max_length=256, description="the key it was published on")
    payload: Annotated[bytes, BeforeValidator(_bytes)] = Field(
        max_length=256 * 1024, description="encode(<message>)"
    )


class HistoryReply(Message):
    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # a page is cut at ~2 MB of payloads

    topic: Name
    start: Count = Field(description="number of the first entry of this page")
    entries: list[HistoryEntry] = Field(default_factory=list, max_length=MAX_HISTORY_PAGE)
    total: Count = Field(description="entries logged on this topic so far")
