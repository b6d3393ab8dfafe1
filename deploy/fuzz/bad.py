"""Bad values for fuzz cases: what a field's `Spec` must refuse.

Just outside a bound, NaN, +-inf, huge, a wrong type (string, bool, list, dict, None where a
number is expected, ...), a string too long or off its pattern, an array of a wrong dtype,
shape, size or content, a malformed ndarray extension, a list too long or too short.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from common.codec import NDARRAY_EXT
from deploy.fuzz.payloads import ArrayRecipe
from deploy.fuzz.schema import Spec
from deploy.fuzz.valid import valid_value

WIRE_TYPES: list[Any] = ["1.0", "", True, False, None, [], {}, [1.0], {"a": 1}, b"\x00", 0]


def outside(spec: Spec) -> list[Any]:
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
        special: list[tuple[Any, str]] = [(v, f"outside bounds {v!r}") for v in outside(spec)]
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
