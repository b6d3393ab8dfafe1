"""Valid values for fuzz cases, drawn from a field's `Spec` (`deploy.fuzz.schema`).

Numbers at and just inside their bounds, at 0 and -0, in between; strings of the field's
pattern and length; arrays of an allowed dtype and shape, filled uniformly, with zeros, tiny or
huge values, or as a rotation. Where the services really work is drawn more often
(`TYPICAL_SHAPES`, `TYPICAL_RANGES`), and cross-field rules the schema cannot state (an image's
size matches its intrinsics, a region's corners are ordered) are honoured (`REPAIRS`), so most
of these pass the contract.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable
from typing import Any

from hypothesis import strategies as st

from common.codec import pack
from common.mast import FINE_SHAPE
from common.messages import Detection, Message, MissionStatus, PriorUpdate
from deploy.fuzz.payloads import ArrayRecipe, envelope, materialize
from deploy.fuzz.schema import Spec, spec_of_model

#: Shapes the services really exchange, for free array dimensions (the rest are drawn).
TYPICAL_SHAPES: dict[tuple[str, str], tuple[int, ...]] = {
    ("CoarsePlanRequest", "phi"): (100, 100),
    ("CoarsePlanRequest", "visited"): (12, 2),
    ("FinePlanRequest", "phi"): FINE_SHAPE,
    ("FinePlanRequest", "visited"): (2, 2),
    ("Image", "rgb"): (128, 128, 3),
    ("PlanEvent", "states"): (49, 3),
}
#: Where the services really work, for numbers that the contract bounds far wider (a
#: workspace of 100 m inside the +-10 km of `Metres`): half the valid draws of these fields
#: come from here, so valid requests also reach the handlers' own checks and beyond.
TYPICAL_RANGES: dict[tuple[str, str], tuple[tuple[float, float], ...]] = {
    ("CoarsePlanRequest", "start"): ((0.0, 100.0), (0.0, 100.0), (-math.pi, math.pi)),
    ("FinePlanRequest", "start"): ((-2.3, 2.3), (-1.3, 0.3)),
    ("Detection", "position"): ((0.0, 100.0), (0.0, 100.0), (-5.0, 5.0)),
    ("Region", "x_min"): ((0.0, 100.0),),
    ("Region", "x_max"): ((0.0, 100.0),),
    ("Region", "y_min"): ((0.0, 100.0),),
    ("Region", "y_max"): ((0.0, 100.0),),
    ("CameraPose", "position"): ((20.0, 80.0), (20.0, 80.0), (0.5, 2.0)),
    ("SweepRequest", "camera_position"): ((20.0, 80.0), (20.0, 80.0), (0.5, 2.0)),
    ("CoarsePlanRequest", "visited"): ((0.0, 100.0),),
}
#: Widest free dimension drawn for an array [elements] (its element budget bounds it too).
MAX_FREE_DIM = 1024
#: Byte fields that carry an encoded message, and which messages they carry today.
BYTES_CARRY: dict[tuple[str, str], list[type[Message]]] = {
    ("LinkFrame", "payload"): [PriorUpdate, MissionStatus, Detection],
}


def _repair_image(body: dict[str, Any]) -> dict[str, Any]:
    rgb, intr = body.get("rgb"), body.get("intrinsics")
    if isinstance(rgb, ArrayRecipe) and len(rgb.shape) == 3 and isinstance(intr, dict):
        intr = {**intr, "height": rgb.shape[0], "width": rgb.shape[1]}
        return {**body, "intrinsics": intr}
    return body


def _repair_region(body: dict[str, Any]) -> dict[str, Any]:
    out = dict(body)
    for a, b in (("x_min", "x_max"), ("y_min", "y_max")):
        lo, hi = out.get(a), out.get(b)
        if isinstance(lo, int | float) and isinstance(hi, int | float):
            lo, hi = sorted((float(lo), float(hi)))
            if lo == hi:
                hi = math.nextafter(hi, math.inf) if hi < 1.0e4 else hi
                lo = lo if lo < hi else math.nextafter(lo, -math.inf)
            out[a], out[b] = lo, hi
    return out


#: Cross-field rules of model validators, which no field schema states.
REPAIRS: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] = {
    "Image": _repair_image,
    "Region": _repair_region,
}


def number_edges(spec: Spec) -> list[float]:
    """Values at and just inside a number's bounds, 0 and -0 when allowed."""
    lo = -1.0e300 if spec.lo is None else spec.lo
    hi = 1.0e300 if spec.hi is None else spec.hi
    lo_in = math.nextafter(lo, math.inf) if spec.lo_open else lo
    hi_in = math.nextafter(hi, -math.inf) if spec.hi_open else hi
    out = [lo_in, math.nextafter(lo_in, math.inf), hi_in, math.nextafter(hi_in, -math.inf)]
    out += [v for v in (0.0, -0.0, 1.0, -1.0, (lo + hi) / 2) if lo_in <= v <= hi_in]
    return out


@functools.cache
def valid_value(spec: Spec, owner: str = "", name: str = "") -> st.SearchStrategy[Any]:
    """Values ``spec`` accepts (as they travel: tuples as lists, models as maps)."""
    typical = TYPICAL_RANGES.get((owner, name))
    drawn = _valid_value(spec, owner, name)
    if typical is None:
        return drawn
    inner = spec.items[0] if spec.kind == "optional" else spec
    if inner.kind == "array":
        return drawn | drawn.map(lambda r: _in_ranges(r, typical))
    ranges = [st.floats(lo, hi) for lo, hi in typical]
    near = ranges[0] if spec.kind == "number" else st.tuples(*ranges).map(list)
    return drawn | near


def _in_ranges(recipe: Any, ranges: tuple[tuple[float, float], ...]) -> Any:
    """An array recipe redrawn within ``ranges`` (one per last-axis column, or one for all)."""
    if not isinstance(recipe, ArrayRecipe) or recipe.fill in ("rotation",):
        return recipe
    if len(ranges) == 1 or not recipe.shape or recipe.shape[-1] != len(ranges):
        lo, hi = ranges[0]
        return ArrayRecipe(recipe.dtype, recipe.shape, "uniform", lo, hi, seed=recipe.seed)
    return ArrayRecipe(recipe.dtype, recipe.shape, "columns", seed=recipe.seed,
                       columns=tuple(ranges))


@functools.cache
def _valid_value(spec: Spec, owner: str, name: str) -> st.SearchStrategy[Any]:
    kind = spec.kind
    if kind == "number":
        floats = st.floats(
            min_value=spec.lo, max_value=spec.hi, exclude_min=spec.lo_open and spec.lo is not None,
            exclude_max=spec.hi_open and spec.hi is not None, allow_nan=False,
            allow_infinity=False,
        )
        lo = math.ceil(spec.lo + (1 if spec.lo_open else 0)) if spec.lo is not None else -(2**53)
        hi = math.floor(spec.hi - (1 if spec.hi_open else 0)) if spec.hi is not None else 2**53
        ints = st.integers(lo, hi) if lo <= hi else floats
        return st.one_of(st.sampled_from(number_edges(spec)), floats, ints)
    if kind == "integer":
        lo = int(spec.lo) if spec.lo is not None else -(2**63)
        hi = int(spec.hi) if spec.hi is not None else 2**63 - 1
        return st.one_of(st.sampled_from(sorted({lo, hi, min(hi, lo + 1), max(lo, hi - 1)})),
                         st.integers(lo, hi), st.integers(max(lo, 0), min(hi, 64)))
    if kind == "bool":
        return st.booleans()
    if kind == "text":
        lo, hi = spec.min_len or 0, min(spec.max_len or 64, 256)
        alphabet = _alphabet(spec.pattern) if spec.pattern else None
        if alphabet:  # one character class repeated: text of it, short and at full length
            return st.text(alphabet=alphabet, min_size=max(lo, 1), max_size=min(hi, 12)) | (
                st.text(alphabet=alphabet, min_size=hi, max_size=hi))
        if spec.pattern:
            return st.from_regex(spec.pattern, fullmatch=True).filter(
                lambda s: lo <= len(s) <= hi
            )
        return st.text(min_size=lo, max_size=hi)
    if kind == "bytes":
        hi = spec.max_len if spec.max_len is not None else 4096
        raw = st.binary(min_size=spec.min_len or 0, max_size=min(hi, 512))
        carried = BYTES_CARRY.get((owner, name))
        if carried:
            return raw | st.sampled_from(carried).flatmap(_encoded_message)
        return raw
    if kind == "literal":
        return st.sampled_from(list(spec.choices))
    if kind == "tuple":
        return st.tuples(*(valid_value(s) for s in spec.items)).map(list)
    if kind == "list":
        lo = spec.min_len or 0
        hi = spec.max_len if spec.max_len is not None else 8
        item = valid_value(spec.items[0])
        short = st.lists(item, min_size=lo, max_size=max(lo, min(hi, 4)))
        return short | st.lists(item, min_size=hi, max_size=hi) if hi <= 64 else short
    if kind == "optional":
        return st.none() | valid_value(spec.items[0], owner, name)
    if kind == "union":
        return st.one_of(*(valid_value(s) for s in spec.items))
    if kind == "array":
        return valid_array(spec.array or {}, TYPICAL_SHAPES.get((owner, name)))
    if kind == "model":
        return valid_body(spec)
    return st.just(None)


def _alphabet(pattern: str) -> str | None:
    """The characters of a ``^[class]+$`` pattern (ranges expanded), else None."""
    match = re.fullmatch(r"\^\[([^\]^]+)\]\+\$", pattern)
    if not match:
        return None
    chars, body, i = [], match.group(1), 0
    while i < len(body):
        if i + 2 < len(body) and body[i + 1] == "-":
            chars += [chr(c) for c in range(ord(body[i]), ord(body[i + 2]) + 1)]
            i += 3
        else:
            chars.append(body[i])
            i += 1
    return "".join(dict.fromkeys(chars))


@functools.cache
def valid_body(spec: Spec) -> st.SearchStrategy[dict[str, Any]]:
    """A model's body: every required field, each optional one present or left out."""
    assert spec.model is not None
    owner = spec.model.__name__
    required = {n: valid_value(f.spec, owner, n) for n, f in spec.fields.items() if f.required}
    optional = {n: valid_value(f.spec, owner, n) for n, f in spec.fields.items() if not f.required}
    body = st.fixed_dictionaries(required, optional=optional)
    together = [n for n in spec.fields if (owner, n) in TYPICAL_RANGES
                and spec.fields[n].spec.kind == "number"]
    if len(together) > 1:  # all of them typical at once, else one would rarely be valid
        near = {n: st.floats(*TYPICAL_RANGES[(owner, n)][0]) for n in together}
        body = body | st.tuples(body, st.fixed_dictionaries(near)).map(lambda b: {**b[0],
                                                                                  **b[1]})
    repair = REPAIRS.get(owner)
    return body.map(repair) if repair else body


@functools.cache
def _free_dims(
    shape: tuple[int | None, ...], budget: int, typical: tuple[int, ...] | None
) -> st.SearchStrategy[tuple[int, ...]]:
    free = sum(d is None for d in shape)
    fixed = math.prod(d for d in shape if d is not None) or 1
    cap = max(1, min(MAX_FREE_DIM, int((budget // fixed) ** (1.0 / max(free, 1)))))

    def build(dims: list[int]) -> tuple[int, ...]:
        it = iter(dims)
        return tuple(next(it) if d is None else d for d in shape)

    drawn = st.lists(
        st.integers(0, 4) | st.integers(1, cap), min_size=free, max_size=free
    ).map(build)
    if typical is not None and len(typical) == len(shape):
        return st.just(typical) | st.just(typical) | drawn
    return drawn


def valid_array(nd: dict[str, Any], typical: tuple[int, ...] | None) -> st.SearchStrategy[Any]:
    """An `ArrayRecipe` within the x-ndarray spec: dtype, shape, size, bound, sign, rotation."""
    dtypes = nd.get("dtypes") or ["float64"]
    shape = nd.get("shape")
    budget = int(nd.get("max_size") or 10_000)
    bound = nd.get("bound")
    hi = float(bound) if bound is not None else 1.0e3
    lo = 0.0 if nd.get("nonnegative") else -hi
    if shape is None:
        shapes = st.lists(st.integers(0, 16), min_size=0, max_size=3).map(tuple)
    else:
        shapes = _free_dims(tuple(shape), budget, typical)
    if nd.get("rotation"):
        fills = st.just(("rotation", 0.0))
    else:
        fills = st.sampled_from(
            [("uniform", 0.0), ("uniform", 0.0), ("constant", 0.0), ("constant", hi)]
            + ([("scaled", 1.0e-300), ("scaled", 1.0e300)] if bound is None else [])
        )
    return st.builds(
        lambda dtype, shp, fill, seed: ArrayRecipe(
            dtype, shp, fill[0], lo=lo, hi=hi, value=fill[1], seed=seed
        ),
        st.sampled_from(dtypes),
        shapes.filter(lambda s: math.prod(s) <= budget),
        fills,
        st.integers(0, 2**31),
    )


@functools.cache
def _encoded_message(model: type[Message]) -> st.SearchStrategy[bytes]:
    """The bytes of a valid-looking ``model`` (for byte fields that carry a message)."""
    return valid_body(spec_of_model(model)).map(
        lambda body: pack(materialize(envelope(model.SCHEMA, model.VERSION, body)))
    )
