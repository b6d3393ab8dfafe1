"""Hypothesis strategies for fuzz cases, built from the message contracts (`deploy.fuzz.schema`).

For a port taking message types ``types`` with payload limit ``limit``:

- ``valid``: a body drawn from each field's spec (numbers at and just inside their bounds, at
  0 and -0, in between; strings of the field's pattern and length; arrays of an allowed dtype
  and shape, filled uniformly, with zeros, tiny or huge values, or as a rotation); cross-field
  rules the schema cannot state (an image's size matches its intrinsics, a region's corners
  are ordered) are honoured (`REPAIRS`), so most of these pass the contract;
- ``field``: a valid body with one value (at any depth) made bad: just outside a bound, NaN,
  +-inf, huge, a wrong type (string, bool, list, dict, None where a number is expected, ...),
  a string too long or off its pattern, an array of a wrong dtype, shape, size or content, a
  list too long, a missing or extra field;
- ``envelope``: a wrong schema name or version, another port's message, a body or envelope
  that is not a map;
- ``bytes``: garbage, truncated or bit-flipped payloads, trailing bytes, random msgpack,
  deep nesting, msgpack headers that claim gigabytes, malformed ndarray extensions;
- ``oversized``: just over the limit, far over it, and exactly at it (which must be decoded);
- ``attachment`` (requests): malformed request metadata; ``expired``: a deadline already
  passed; ``replay``: the same request id twice with different payloads.

Beside what hypothesis draws, every port gets `anchors`: one case of every kind, and for
every scalar field each bound just inside and just outside, 0, -0, huge, NaN and +-inf
(``boundary``). `draw_cases` runs the strategy through `hypothesis.given` (generation phase
only, seeded: the same code and seed draw the same cases) and mixes the anchors in; nothing
is sent here.
"""

from __future__ import annotations

import functools
import math
import random
import re
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
from hypothesis import HealthCheck, Phase, Verbosity, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

from common.codec import NDARRAY_EXT, DecodeError, pack
from common.mast import FINE_SHAPE
from common.messages import REGISTRY, Detection, Message, MissionStatus, PriorUpdate, decode
from deploy.fuzz.payloads import ArrayRecipe, Attachment, Case, envelope, materialize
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
WIRE_TYPES: list[Any] = ["1.0", "", True, False, None, [], {}, [1.0], {"a": 1}, b"\x00", 0]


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


# ---------------------------------------------------------------------------------------------
# valid values


def _number_edges(spec: Spec) -> list[float]:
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
        return st.one_of(st.sampled_from(_number_edges(spec)), floats, ints)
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


# ---------------------------------------------------------------------------------------------
# bad values


def _outside(spec: Spec) -> list[Any]:
    out: list[Any] = []
    if spec.lo is not None:
        out.append(spec.lo if spec.lo_open else math.nextafter(spec.lo, -math.inf))
        out.append(spec.lo - max(1.0, abs(spec.lo)))
    if spec.hi is not None:
        out.append(spec.hi if spec.hi_open else math.nextafter(spec.hi, math.inf))
        out.append(spec.hi + max(1.0, abs(spec.hi)))
    return out


@functools.cache
def bad_value(spec: Spec) -> st.SearchStrategy[tuple[Any, str]]:
    """(value, label) pairs ``spec`` must refuse."""
    kind = spec.kind
    if kind == "number":
        special: list[tuple[Any, str]] = [(v, f"outside bounds {v!r}") for v in _outside(spec)]
        if not spec.allow_inf_nan:
            special += [(math.nan, "NaN"), (math.inf, "inf"), (-math.inf, "-inf")]
        special += [(1.0e308, "huge"), (-1.0e308, "-huge"), (2**64 - 1, "uint64 max"),
                    (-(2**63), "int64 min")]
        wrong_types = [(v, f"wrong type {type(v).__name__}") for v in WIRE_TYPES if not (
            isinstance(v, int | float) and not isinstance(v, bool))]
        return st.sampled_from(special + wrong_types)
    if kind == "integer":
        edges = []
        if spec.lo is not None:
            edges += [int(spec.lo) - (0 if spec.lo_open else 1), int(spec.lo) - 1000]
        if spec.hi is not None:
            edges += [int(spec.hi) + (0 if spec.hi_open else 1), int(spec.hi) * 2 + 1]
        special = [(v, f"outside bounds {v}") for v in edges if -(2**63) <= v < 2**64]
        special += [(1.5, "fraction"), (2.0, "float for an integer"), (math.nan, "NaN"),
                    (2**64 - 1, "uint64 max"), (-(2**63), "int64 min")]
        wrong_types = [(v, f"wrong type {type(v).__name__}") for v in WIRE_TYPES
                       if not (isinstance(v, int) and not isinstance(v, bool))]
        return st.sampled_from(special + wrong_types)
    if kind == "bool":
        return st.sampled_from([(0, "0"), (1, "1"), ("true", "string"), (None, "None"),
                                ([], "list")])
    if kind == "text":
        hi = spec.max_len if spec.max_len is not None else 200
        values: list[tuple[Any, str]] = [
            ("a" * (hi + 1), "one character too long"),
            ("x" * (hi * 20), "far too long"),
            (1, "integer"), (None, "None"), (b"abc", "bytes"), (["a"], "list"), (True, "bool"),
        ]
        if spec.min_len:
            values.append(("", "empty"))
        if spec.pattern:
            values += [(s, f"off pattern {s!r}") for s in (
                "a/b", "a b", "line\nbreak", "nul\x00", "\u00e9", "\u202eRTL", "*", "../..",
                "$x", "a" * 10 + "#",
            )]
        return st.sampled_from(values)
    if kind == "bytes":
        hi = spec.max_len if spec.max_len is not None else 4096
        return st.sampled_from([
            (b"\x00" * (hi + 1), "one byte too long"), (1, "integer"), (None, "None"),
            ("text", "a string for bytes"), ([1, 2], "list"),
        ])
    if kind == "literal":
        first = str(spec.choices[0]) if spec.choices else "x"
        return st.sampled_from([
            ("", "empty"), (first.upper(), "case"), (first + " ", "trailing space"),
            ("x" * 1000, "long"), (1, "integer"), (None, "None"), (True, "bool"),
        ]) | st.text(max_size=12).filter(lambda s: s not in spec.choices).map(
            lambda s: (s, "other text")
        )
    if kind == "tuple":
        n = len(spec.items)
        return st.sampled_from([
            ([0.0] * (n - 1), "one element short"), ([0.0] * (n + 1), "one element long"),
            ({"0": 0.0}, "map"), (None, "None"), (1.0, "scalar"), ([], "empty"),
        ])
    if kind == "list":
        item = valid_value(spec.items[0])
        out = st.sampled_from([({}, "map"), ("abc", "string"), (None, "None"), (1, "integer")])
        # one drawn item repeated: a list of 10,001 items costs one draw
        if spec.max_len is not None:
            n = spec.max_len + 1
            out = out | item.map(lambda v: ([v] * n, "one item too many"))
        if spec.min_len:
            n = spec.min_len - 1
            out = out | item.map(lambda v: ([v] * n, "one item short"))
        return out
    if kind == "optional":
        return bad_value(spec.items[0]).filter(lambda p: p[0] is not None)
    if kind == "array":
        return bad_array(spec.array or {})
    if kind == "model":
        return st.sampled_from([([], "list for a map"), (None, "None"), ("x", "string"),
                                (1, "integer")])
    return st.nothing()


def _ext(dtype: str, shape: Any, data: bytes) -> msgpack.ExtType:
    return msgpack.ExtType(NDARRAY_EXT, msgpack.packb([dtype, shape]) + data)


def bad_array(nd: dict[str, Any]) -> st.SearchStrategy[tuple[Any, str]]:
    """Arrays the spec refuses: dtype, shape, size, content; non-arrays; bad extensions."""
    dtypes = nd.get("dtypes") or ["float64"]
    shape = nd.get("shape")
    budget = int(nd.get("max_size") or 10_000)
    good = [1 if d is None else d for d in shape] if shape else [3]
    good_dtype = dtypes[0]
    bound = nd.get("bound")
    out: list[tuple[Any, str]] = []
    for dt in ("int64", "uint8", "bool", "float16", "complex128", "<U4", "V8", "<M8[s]"):
        if np.dtype(dt).name not in dtypes:
            out.append((ArrayRecipe(dt, tuple(good), "uniform", 0, 3), f"dtype {dt}"))
    out.append((ArrayRecipe(good_dtype, (*good, 1)), "one dimension too many"))
    if len(good) > 1:
        out.append((ArrayRecipe(good_dtype, tuple(good[:-1])), "one dimension short"))
    out.append((ArrayRecipe(good_dtype, ()), "a 0-d array"))
    if shape:
        for i, d in enumerate(shape):
            if d is not None:
                for wrong in (d - 1, d + 1, 0):
                    s = list(good)
                    s[i] = wrong
                    out.append((ArrayRecipe(good_dtype, tuple(s)), f"dim {i} = {wrong}"))
    if budget < 4_000_000 and math.prod(good) > 0:
        # one element over the budget, along the first free (or the first) dimension
        i = next((k for k, d in enumerate(shape or []) if d is None), 0)
        rest = math.prod(good) // good[i]
        s = list(good)
        s[i] = budget // rest + 1
        out.append((ArrayRecipe("uint8" if "uint8" in dtypes else good_dtype, tuple(s)),
                    "one row over max_size"))
    if np.dtype(good_dtype).kind == "f" and nd.get("finite", True):
        for v, label in ((math.nan, "NaN"), (math.inf, "inf"), (-math.inf, "-inf")):
            out.append((ArrayRecipe(good_dtype, tuple(good), "special", value=v), f"{label} "
                        "inside"))
    if bound is not None:
        out.append((ArrayRecipe(good_dtype, tuple(good), "constant", value=bound * 1.01),
                    "beyond its bound"))
    if nd.get("nonnegative"):
        out.append((ArrayRecipe(good_dtype, tuple(good), "special", value=-1.0),
                    "a negative value"))
    if nd.get("rotation"):
        out += [(ArrayRecipe(good_dtype, (3, 3), "constant", value=0.0), "zero matrix"),
                (np.diag([1.0, 1.0, -1.0]), "a reflection"),
                (np.eye(3) * 2.0, "scaled identity"),
                (np.eye(3) + 1e-3, "nearly a rotation")]
    n = math.prod(good)
    item = np.dtype(good_dtype).itemsize
    out += [
        (np.zeros(good).tolist(), "nested list, not an ndarray"),
        (1.0, "scalar"), (None, "None"), ("array", "string"), (b"\x00" * 24, "raw bytes"),
        (msgpack.ExtType(2, b"\x00" * 8), "extension type 2"),
        (_ext(good_dtype, good, b"\x00" * (n * item + 1)), "byte count one over"),
        (_ext(good_dtype, good, b"\x00" * max(0, n * item - 1)), "byte count one short"),
        (_ext("|O", good, b"\x00" * (n * 8)), "object dtype"),
        (_ext("V0", good, b""), "zero itemsize"),
        (_ext(good_dtype, [-1, *good[1:]], b"\x00" * item), "negative dimension"),
        (_ext(good_dtype, [2**32, 2**32], b""), "shape whose product overflows"),
        (_ext(good_dtype, "abc", b""), "shape a string"),
        (_ext("no-such-dtype", good, b""), "unknown dtype"),
        (msgpack.ExtType(NDARRAY_EXT, b"\xc1"), "header not msgpack"),
        (msgpack.ExtType(NDARRAY_EXT, b""), "empty extension"),
    ]
    return st.sampled_from(out)


# ---------------------------------------------------------------------------------------------
# whole cases


def _targets(value: Any, spec: Spec, path: tuple[Any, ...] = ()) -> list[tuple[tuple, Spec]]:
    """Every place of a concrete body a bad value can go, with the spec that governs it."""
    out = [(path, spec)]
    if spec.kind == "model" and isinstance(value, dict):
        for name, f in spec.fields.items():
            if name in value:
                out += _targets(value[name], f.spec, (*path, name))
            else:
                out.append(((*path, name), f.spec))
    elif spec.kind in ("tuple", "list") and isinstance(value, list):
        for i, item in enumerate(value):
            out += _targets(item, spec.items[min(i, len(spec.items) - 1)], (*path, i))
    elif spec.kind == "optional" and value is not None:
        out += _targets(value, spec.items[0], path)[1:]
    return out


def _set(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, dict):
        return {**value, head: _set(value.get(head), rest, new)}
    items = list(value)
    items[head] = _set(items[head], rest, new)
    return items


def _drop(value: Any, path: tuple[Any, ...]) -> Any:
    """``value`` without the map entry at ``path`` (a field of a model, at any depth)."""
    if len(path) == 1:
        return {k: v for k, v in value.items() if k != path[0]}
    if isinstance(value, dict):
        return {**value, path[0]: _drop(value[path[0]], path[1:])}
    items = list(value)
    items[path[0]] = _drop(items[path[0]], path[1:])
    return items


def _dotted(path: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in path) or "<body>"


@functools.cache
def _index(n: int) -> st.SearchStrategy[int]:
    """Indices 0..n-1 (one strategy per n: building strategies per draw is what costs)."""
    return st.integers(0, max(0, n - 1))


def _pick(draw: st.DrawFn, items: Any) -> Any:
    """One of ``items`` (a sequence), drawn by index."""
    items = items if isinstance(items, list | tuple) else list(items)
    return items[draw(_index(len(items)))]


_TRAILING = st.binary(min_size=1, max_size=16)
_GARBAGE = st.binary(min_size=1, max_size=2048)
_ID_NUMBER = st.integers(0, 2**62)


def field_case(draw: st.DrawFn, model: type[Message], body: dict[str, Any]) -> Case:
    """``body`` with one place made bad (or a field missing, or an extra one)."""
    spec = spec_of_model(model)
    how = _pick(draw, ["value"] * 8 + ["missing", "extra"])
    places = _targets(body, spec)
    if how == "missing":
        required = [(p, s) for p, s in places if p and _is_required(spec, p)]
        if required:
            path, _ = _pick(draw, required)
            return Case("field", f"{model.__name__}.{_dotted(path)}: missing",
                        envelope(model.SCHEMA, model.VERSION, _drop(body, path)),
                        schema=model.SCHEMA)
    candidates = [(p, s) for p, s in places if p and s.kind not in ("any",)]
    if how == "extra" or not candidates:  # a message without fields: only an extra one
        models = [p for p, s in places if s.kind == "model"]
        path = _pick(draw, models)
        extra = _pick(draw, ["zz", "__class__", "", "x" * 300])
        return Case("field", f"{model.__name__}.{_dotted(path)}: extra field {extra[:20]!r}",
                    envelope(model.SCHEMA, model.VERSION, _set(body, (*path, extra), 1.0)),
                    schema=model.SCHEMA)
    path, target = _pick(draw, candidates)
    value, label = draw(bad_value(target))
    return Case("field", f"{model.__name__}.{_dotted(path)}: {label}",
                envelope(model.SCHEMA, model.VERSION, _set(body, path, value)),
                schema=model.SCHEMA)


def _is_required(spec: Spec, path: tuple[Any, ...]) -> bool:
    """Whether the last step of ``path`` names a required model field."""
    node = spec
    for i, step in enumerate(path):
        if node.kind == "optional":
            node = node.items[0]
        if node.kind == "model" and isinstance(step, str) and step in node.fields:
            f = node.fields[step]
            if i == len(path) - 1:
                return f.required
            node = f.spec
        elif node.kind in ("tuple", "list") and isinstance(step, int):
            node = node.items[min(step, len(node.items) - 1)]
        else:
            return False
    return False


def valid_case(model: type[Message], body: dict[str, Any]) -> Case:
    return Case("valid", model.__name__, envelope(model.SCHEMA, model.VERSION, body),
                schema=model.SCHEMA)


@functools.cache
def _encoded_message(model: type[Message]) -> st.SearchStrategy[bytes]:
    """The bytes of a valid-looking ``model`` (for byte fields that carry a message)."""
    return valid_body(spec_of_model(model)).map(
        lambda body: pack(materialize(envelope(model.SCHEMA, model.VERSION, body)))
    )


def envelope_case(
    draw: st.DrawFn, model: type[Message], body: dict[str, Any], accepted: tuple[str, ...]
) -> Case:
    """``body`` in a wrong envelope: schema, version, types, keys."""
    choice = _pick(draw, [
        "other schema", "unknown schema", "schema type", "version", "body type",
        "envelope type", "missing key", "extra key", "nested envelope",
    ])
    schema, version = model.SCHEMA, model.VERSION
    if choice == "other schema":
        other = REGISTRY[_pick(draw, sorted(s for s in REGISTRY if s not in accepted))]
        if _pick(draw, (False, True)):
            body = draw(valid_body(spec_of_model(other)))
        return Case("envelope", f"schema {other.SCHEMA} on this port",
                    envelope(other.SCHEMA, other.VERSION, body), schema=schema)
    if choice == "unknown schema":
        name = _pick(draw, ["", schema + "X", schema.lower(), "../etc", "x" * 300,
                                     "Message", "\x00", "\u202e" + schema])
        return Case("envelope", f"unknown schema {name[:30]!r}", envelope(name, version, body),
                    schema=schema)
    if choice == "schema type":
        name = _pick(draw, [1, None, [schema], b"x", True])
        return Case("envelope", f"schema of type {type(name).__name__}",
                    envelope(name, version, body), schema=schema)
    if choice == "version":
        v = _pick(draw, [version - 1, version + 1, 0, -1, 2**31, 2**64 - 1,
                                  str(version), float(version), None, True])
        return Case("envelope", f"version {v!r}", envelope(schema, v, body), schema=schema)
    if choice == "body type":
        b = _pick(draw, [[], None, "body", 1, b"\x00", [body]])
        return Case("envelope", f"body of type {type(b).__name__}", envelope(schema, version, b),
                    schema=schema)
    if choice == "envelope type":
        e = _pick(draw, [[schema, version, body], None, "envelope", 1])
        return Case("envelope", f"envelope of type {type(e).__name__}", e, schema=schema)
    if choice == "missing key":
        key = _pick(draw, ["schema", "v", "body"])
        e = {k: v for k, v in envelope(schema, version, body).items() if k != key}
        return Case("envelope", f"envelope without {key!r}", e, schema=schema)
    if choice == "extra key":
        e = {**envelope(schema, version, body), "extra": [1, 2, 3]}
        return Case("envelope", "envelope with an extra key", e, schema=schema)
    return Case("envelope", "an envelope inside the body",
                envelope(schema, version, {"body": envelope(schema, version, body)}),
                schema=schema)


_JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(
        max_size=20) | st.binary(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(
        st.text(max_size=8), children, max_size=5),
    max_leaves=20,
)


def bytes_case(draw: st.DrawFn, model: type[Message], body: dict[str, Any]) -> Case:
    """Bytes that are not a message: garbage, damaged payloads, hostile msgpack."""
    choice = _pick(draw, [
        "garbage", "empty", "truncated", "bit flips", "trailing bytes", "random msgpack",
        "deep nesting", "claimed length", "bare extension",
    ])
    if choice in ("truncated", "bit flips", "trailing bytes"):
        valid = pack(materialize(envelope(model.SCHEMA, model.VERSION, body)))
        if choice == "truncated":
            cut = draw(_index(len(valid)))
            return Case("bytes", f"valid payload cut at {cut}/{len(valid)} bytes",
                        raw=valid[:cut])
        if choice == "bit flips":
            data = bytearray(valid)
            for pos in [draw(_index(len(data))) for _ in range(1 + draw(_index(4)))]:
                data[pos] ^= 1 << draw(_index(8))
            return Case("bytes", "valid payload with bits flipped", raw=bytes(data))
        return Case("bytes", "valid payload + trailing bytes",
                    raw=valid + draw(_TRAILING))
    if choice == "garbage":
        return Case("bytes", "random bytes", raw=draw(_GARBAGE))
    if choice == "empty":
        return Case("bytes", "empty payload", raw=b"")
    if choice == "random msgpack":
        obj = draw(_JSONISH)
        return Case("bytes", f"msgpack {type(obj).__name__}", raw=pack(obj))
    if choice == "deep nesting":
        depth = _pick(draw, [100, 1000, 10_000, 60_000])
        return Case("bytes", f"arrays nested {depth} deep", raw=b"\x91" * depth + b"\xc0")
    if choice == "claimed length":
        head = _pick(draw, [b"\xdd", b"\xdf", b"\xdb", b"\xc6", b"\xc9"])
        return Case("bytes", f"header 0x{head[0]:02x} claiming 4 GB",
                    raw=head + b"\xff\xff\xff\xff" + b"\x01" * 8)
    return Case("bytes", "a bare ndarray extension", raw=pack(np.zeros((4, 4))))


def oversized_case(
    draw: st.DrawFn, model: type[Message], body: dict[str, Any], limit: int
) -> Case:
    """Just over the limit, far over it, or exactly at it (which must still be decoded)."""
    size, label = _pick(draw, [
        (limit + 1, "one byte over the limit"),
        (limit + 1, "one byte over the limit"),
        (min(4 * limit, limit + 16 * 2**20), "far over the limit"),
        (limit, "exactly at the limit (must be decoded)"),
    ])
    if _pick(draw, (False, True)):
        return Case("oversized", f"{label}, a padded {model.__name__}",
                    envelope(model.SCHEMA, model.VERSION, body), pad_to=size, schema=model.SCHEMA)
    return Case("oversized", f"{label}, zero bytes", raw=b"\x00", pad_to=size)


_BAD_ATTACHMENTS: list[tuple[Attachment, str]] = [
    (Attachment("raw", raw=b"\xc1\xc1"), "not msgpack"),
    (Attachment("raw", raw=b""), "empty"),
    (Attachment("raw", raw=b"\x00" * 257), "257 bytes"),
    (Attachment("raw", raw=msgpack.packb(["id", 1])), "a list"),
    (Attachment("meta", meta={"id": 1}), "id an integer"),
    (Attachment("meta", meta={"id": ""}), "id empty"),
    (Attachment("meta", meta={"id": "x" * 65}), "id of 65 characters"),
    (Attachment("meta", meta={"id": ["a"]}), "id a list"),
    (Attachment("meta", meta={"deadline": math.nan}), "deadline NaN"),
    (Attachment("meta", meta={"deadline": math.inf}), "deadline inf"),
    (Attachment("meta", meta={"deadline": "soon"}), "deadline a string"),
    (Attachment("meta", meta={"deadline": True}), "deadline a bool"),
]


def attachment_case(draw: st.DrawFn, model: type[Message], body: dict[str, Any]) -> Case:
    """A valid body with malformed request metadata."""
    att, label = _pick(draw, _BAD_ATTACHMENTS)
    if att.kind == "meta" and att.meta is not None and "id" not in att.meta:
        # a distinct id per case, so the reply window does not answer from an earlier one
        att = Attachment("meta", meta={**att.meta, "id": f"fz{draw(_ID_NUMBER)}"})
    return Case("attachment", f"attachment {label}", envelope(model.SCHEMA, model.VERSION, body),
                attachment=att, schema=model.SCHEMA)


def expired_case(draw: st.DrawFn, model: type[Message], body: dict[str, Any]) -> Case:
    """A valid body whose deadline has already passed."""
    late = _pick(draw, [0.001, 1.0, 3600.0, 1.0e9])
    return Case("expired", f"deadline {late:g} s ago",
                envelope(model.SCHEMA, model.VERSION, body),
                attachment=Attachment("late", late_s=late), schema=model.SCHEMA)


# ---------------------------------------------------------------------------------------------
# bundles: one drawn body, several cases made from it (the body is the costly draw)

#: Case kinds, repeated by weight; requests add attachment, expired and replay cases.
MESSAGE_KINDS = ["field"] * 30 + ["valid"] * 24 + ["envelope"] * 10 + ["bytes"] * 10 + [
    "oversized"] * 4  # "field" first: hypothesis draws index 0 more often than the others
REQUEST_KINDS = [*MESSAGE_KINDS, *["attachment"] * 8, *["expired"] * 4, *["replay"] * 6]
#: Cases made from one drawn body.
BUNDLE = 6


def _make(
    draw: st.DrawFn, kind: str, model: type[Message], body: dict[str, Any],
    types: tuple[type[Message], ...], limit: int,
) -> Case:
    if kind == "valid":
        return valid_case(model, body)
    if kind == "field":
        return field_case(draw, model, body)
    if kind == "envelope":
        return envelope_case(draw, model, body, tuple(t.SCHEMA for t in types))
    if kind == "bytes":
        return bytes_case(draw, model, body)
    if kind == "oversized":
        return oversized_case(draw, model, body, limit)
    if kind == "attachment":
        return attachment_case(draw, model, body)
    return expired_case(draw, model, body)


@functools.cache
def case_strategy(
    types: tuple[type[Message], ...], limit: int, serve: bool = True
) -> st.SearchStrategy[list[Case]]:
    """Bundles of `BUNDLE` cases for a port taking ``types`` (requests if ``serve``, else
    published messages) with payload limit ``limit`` [bytes]."""
    kinds = REQUEST_KINDS if serve else MESSAGE_KINDS

    @st.composite
    def bundle(draw: st.DrawFn) -> list[Case]:
        model = _pick(draw, types)
        body = draw(valid_body(spec_of_model(model)))
        out = []
        # each kind by its weight: an index into the weighted list (sampled_from would
        # favour its first element)
        for kind in (_pick(draw, kinds) for _ in range(BUNDLE)):
            if kind == "replay":
                first, second = (
                    _make(draw, _pick(draw, MESSAGE_KINDS),
                          model, body, types, limit)
                    for _ in range(2)
                )
                out.append(Case("replay", f"{first.category} ({first.detail}) then "
                                f"{second.category} ({second.detail})", first.wire,
                                raw=first.raw, pad_to=first.pad_to, then=second,
                                schema=first.schema))
            else:
                out.append(_make(draw, kind, model, body, types, limit))
        return out

    return bundle()


# ---------------------------------------------------------------------------------------------
# anchors: cases every run sends, whatever hypothesis draws


def _edges(spec: Spec) -> list[tuple[Any, str]]:
    """A value's boundary cases: each bound just inside and just outside, 0, -0, huge, NaN,
    +-inf for numbers; the length bounds and the pattern for strings."""
    if spec.kind == "number":
        inside = [(v, f"bound inside {v!r}") for v in _number_edges(spec)[:4]]
        inside += [(v, f"{v!r}") for v in (0.0, -0.0)]
        return inside + [(v, f"bound outside {v!r}") for v in _outside(spec)[::2]] + [
            (math.nan, "NaN"), (math.inf, "inf"), (-math.inf, "-inf"), (1.0e308, "huge")]
    if spec.kind == "integer":
        lo = int(spec.lo) if spec.lo is not None else -(2**63)
        hi = int(spec.hi) if spec.hi is not None else 2**64 - 1
        out = [(lo, f"bound {lo}"), (hi, f"bound {hi}"), (0, "0"), (2.0, "a float"),
               (True, "a bool")]
        return out + [(v, f"bound outside {v}") for v in (lo - 1, hi + 1)
                      if -(2**63) <= v < 2**64]
    if spec.kind == "text":
        hi = spec.max_len if spec.max_len is not None else 200
        return [("a" * hi, "at its longest"), ("a" * (hi + 1), "one too long"), ("", "empty"),
                ("a/b", "off pattern"), (1.0, "a number")]
    if spec.kind in ("literal", "bool"):
        return [(v, repr(v)) for v in spec.choices] + [("", "empty"), (None, "None")]
    return []


def anchors(types: tuple[type[Message], ...], limit: int, serve: bool,
            bodies: dict[str, dict[str, Any]]) -> list[Case]:
    """Deterministic cases: one of every kind, and every boundary of every scalar field of
    ``bodies`` (a valid body per message type, as drawn)."""
    out: list[Case] = []
    for model in types:
        body = bodies.get(model.SCHEMA)
        if body is None:
            continue
        wire = envelope(model.SCHEMA, model.VERSION, body)
        raw = pack(materialize(wire))
        out += [
            Case("valid", model.__name__, wire, schema=model.SCHEMA),
            Case("oversized", "one byte over the limit, zero bytes", raw=b"\x00",
                 pad_to=limit + 1),
            Case("oversized", f"one byte over the limit, a padded {model.__name__}", wire,
                 pad_to=limit + 1, schema=model.SCHEMA),
            Case("oversized", "far over the limit, zero bytes", raw=b"\x00",
                 pad_to=min(4 * limit, limit + 16 * 2**20)),
            Case("oversized", "exactly at the limit (must be decoded)", raw=b"\x00",
                 pad_to=limit),
            Case("bytes", "empty payload", raw=b""),
            Case("bytes", f"valid payload cut at {len(raw) // 2}/{len(raw)} bytes",
                 raw=raw[: len(raw) // 2]),
            Case("envelope", f"version {model.VERSION + 1}",
                 envelope(model.SCHEMA, model.VERSION + 1, body), schema=model.SCHEMA),
            Case("envelope", "unknown schema", envelope(model.SCHEMA + "X", model.VERSION, body),
                 schema=model.SCHEMA),
        ]
        if serve:
            out += [
                Case("expired", "deadline 1 s ago", wire, attachment=Attachment(
                    "late", late_s=1.0), schema=model.SCHEMA),
                Case("attachment", "attachment not msgpack", wire,
                     attachment=Attachment("raw", raw=b"\xc1"), schema=model.SCHEMA),
                Case("replay", "valid then empty", wire, then=Case("bytes", "empty", raw=b""),
                     schema=model.SCHEMA),
            ]
        spec = spec_of_model(model)
        for path, leaf in _targets(body, spec):
            for value, label in _edges(leaf):
                out.append(Case("boundary", f"{model.__name__}.{_dotted(path)}: {label}",
                                envelope(model.SCHEMA, model.VERSION, _set(body, path, value)),
                                schema=model.SCHEMA))
    return out


def draw_cases(
    types: tuple[type[Message], ...], limit: int, n: int, seed: int = 0, serve: bool = True,
    anchor_share: float = 0.25,
) -> list[Case]:
    """``n`` cases for a port taking ``types``: the `anchors` (at most ``anchor_share`` of
    ``n``, evenly chosen), then cases drawn by hypothesis (generation only, seeded, no
    example database), shuffled together deterministically."""
    drawn = _draw(case_strategy(types, limit, serve), n, seed)
    bodies: dict[str, dict[str, Any]] = {}  # the first drawn body the contract accepts
    for case in drawn:
        if case.category == "valid" and case.schema not in bodies:
            assert case.schema is not None, "a valid case names the schema it was drawn for"
            try:
                decode(case.payload(), REGISTRY[case.schema])
            except DecodeError:
                continue
            bodies[case.schema] = case.wire["body"]
    fixed = anchors(types, limit, serve, bodies)
    kinds = [c for c in fixed if c.category != "boundary"]  # one of each kind: always
    edges = [c for c in fixed if c.category == "boundary"]
    room = max(0, min(len(edges), int(anchor_share * n) - len(kinds)))
    if room < len(edges):  # evenly over the fields
        edges = [edges[i * len(edges) // room] for i in range(room)]
    fixed = (kinds + edges)[:n]
    out = fixed + drawn[: n - len(fixed)]
    rng = random.Random(seed)
    rng.shuffle(out)
    return out


def _draw(strategy: st.SearchStrategy[list[Case]], n: int, seed: int = 0) -> list[Case]:
    """``n`` cases drawn by hypothesis (generation only, seeded, no example database)."""
    out: list[Case] = []
    attempt = 0
    while len(out) < n and attempt < 10:

        @hypothesis_seed(seed * 1000 + attempt)
        @settings(
            max_examples=max(1, (n - len(out) + BUNDLE - 1) // BUNDLE),
            database=None,
            deadline=None,
            phases=[Phase.generate],
            suppress_health_check=list(HealthCheck),
            verbosity=Verbosity.quiet,
        )
        @given(strategy)
        def collect(bundle: list[Case]) -> None:
            out.extend(bundle)

        collect()
        attempt += 1
    return out[:n]
