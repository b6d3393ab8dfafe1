"""The contracts' field types: strict scalars with physical bounds, bounded strings, arrays
with a spec, and the vocabularies (rock labels, camera methods) every contract shares.

Numbers are numbers (``"1.0"`` and ``True`` are refused), finite, and within a physical bound
stated with its reason; strings have lengths and patterns; arrays have a dtype, a shape and a
size limit (`array`), carried in their JSON schema so the docs and the fuzzer read it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BeforeValidator,
    Field,
    PlainSerializer,
    WithJsonSchema,
)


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
