"""Whole fuzz cases made from one valid body: one kind each (`deploy.fuzz.strategies` lists
the kinds and mixes them).

- ``field``: one value (at any depth) made bad, or a field missing or extra;
- ``envelope``: a wrong schema name or version, another port's message, a body or envelope
  that is not a map;
- ``bytes``: garbage, truncated or bit-flipped payloads, trailing bytes, random msgpack, deep
  nesting, msgpack headers that claim gigabytes, a bare ndarray extension;
- ``oversized``: just over the limit, far over it, and exactly at it;
- ``attachment``: malformed request metadata; ``expired``: a deadline already passed.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from common.codec import pack
from common.messages import REGISTRY, Message
from deploy.fuzz.bad import bad_value
from deploy.fuzz.payloads import Attachment, Case, envelope, materialize
from deploy.fuzz.schema import Spec, spec_of_model
from deploy.fuzz.valid import valid_body


def body_places(value: Any, spec: Spec, path: tuple[Any, ...] = ()) -> list[tuple[tuple, Spec]]:
    """Every place of a concrete body a bad value can go, with the spec that governs it."""
    out = [(path, spec)]
    if spec.kind == "model" and isinstance(value, dict):
        for name, f in spec.fields.items():
            if name in value:
                out += body_places(value[name], f.spec, (*path, name))
            else:
                out.append(((*path, name), f.spec))
    elif spec.kind in ("tuple", "list") and isinstance(value, list):
        for i, item in enumerate(value):
            out += body_places(item, spec.items[min(i, len(spec.items) - 1)], (*path, i))
    elif spec.kind == "optional" and value is not None:
        out += body_places(value, spec.items[0], path)[1:]
    return out


def set_at(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, dict):
        return {**value, head: set_at(value.get(head), rest, new)}
    items = list(value)
    items[head] = set_at(items[head], rest, new)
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


def dotted(path: tuple[Any, ...]) -> str:
    return ".".join(str(p) for p in path) or "<body>"


@functools.cache
def _index(n: int) -> st.SearchStrategy[int]:
    """Indices 0..n-1 (one strategy per n: building strategies per draw is what costs)."""
    return st.integers(0, max(0, n - 1))


def pick(draw: st.DrawFn, items: Any) -> Any:
    """One of ``items`` (a sequence), drawn by index."""
    items = items if isinstance(items, list | tuple) else list(items)
    return items[draw(_index(len(items)))]


_TRAILING = st.binary(min_size=1, max_size=16)
_GARBAGE = st.binary(min_size=1, max_size=2048)
_ID_NUMBER = st.integers(0, 2**62)


def field_case(draw: st.DrawFn, model: type[Message], body: dict[str, Any]) -> Case:
    """``body`` with one place made bad (or a field missing, or an extra one)."""
    spec = spec_of_model(model)
    how = pick(draw, ["value"] * 8 + ["missing", "extra"])
    places = body_places(body, spec)
    if how == "missing":
        required = [(p, s) for p, s in places if p and _is_required(spec, p)]
        if required:
            path, _ = pick(draw, required)
            return Case("field", f"{model.__name__}.{dotted(path)}: missing",
                        envelope(model.SCHEMA, model.VERSION, _drop(body, path)),
                        schema=model.SCHEMA)
    candidates = [(p, s) for p, s in places if p and s.kind not in ("any",)]
    if how == "extra" or not candidates:  # a message without fields: only an extra one
        models = [p for p, s in places if s.kind == "model"]
        path = pick(draw, models)
        extra = pick(draw, ["zz", "__class__", "", "x" * 300])
        return Case("field", f"{model.__name__}.{dotted(path)}: extra field {extra[:20]!r}",
                    envelope(model.SCHEMA, model.VERSION, set_at(body, (*path, extra), 1.0)),
                    schema=model.SCHEMA)
    path, target = pick(draw, candidates)
    value, label = draw(bad_value(target))
    return Case("field", f"{model.__name__}.{dotted(path)}: {label}",
                envelope(model.SCHEMA, model.VERSION, set_at(body, path, value)),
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


def envelope_case(
    draw: st.DrawFn, model: type[Message], body: dict[str, Any], accepted: tuple[str, ...]
) -> Case:
    """``body`` in a wrong envelope: schema, version, types, keys."""
    choice = pick(draw, [
        "other schema", "unknown schema", "schema type", "version", "body type",
        "envelope type", "missing key", "extra key", "nested envelope",
    ])
    schema, version = model.SCHEMA, model.VERSION
    if choice == "other schema":
        other = REGISTRY[pick(draw, sorted(s for s in REGISTRY if s not in accepted))]
        if pick(draw, (False, True)):
            body = draw(valid_body(spec_of_model(other)))
        return Case("envelope", f"schema {other.SCHEMA} on this port",
                    envelope(other.SCHEMA, other.VERSION, body), schema=schema)
    if choice == "unknown schema":
        name = pick(draw, ["", schema + "X", schema.lower(), "../etc", "x" * 300,
                                     "Message", "\x00", "\u202e" + schema])
        return Case("envelope", f"unknown schema {name[:30]!r}", envelope(name, version, body),
                    schema=schema)
    if choice == "schema type":
        name = pick(draw, [1, None, [schema], b"x", True])
        return Case("envelope", f"schema of type {type(name).__name__}",
                    envelope(name, version, body), schema=schema)
    if choice == "version":
        v = pick(draw, [version - 1, version + 1, 0, -1, 2**31, 2**64 - 1,
                                  str(version), float(version), None, True])
        return Case("envelope", f"version {v!r}", envelope(schema, v, body), schema=schema)
    if choice == "body type":
        b = pick(draw, [[], None, "body", 1, b"\x00", [body]])
        return Case("envelope", f"body of type {type(b).__name__}", envelope(schema, version, b),
                    schema=schema)
    if choice == "envelope type":
        e = pick(draw, [[schema, version, body], None, "envelope", 1])
        return Case("envelope", f"envelope of type {type(e).__name__}", e, schema=schema)
    if choice == "missing key":
        key = pick(draw, ["schema", "v", "body"])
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
    choice = pick(draw, [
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
        depth = pick(draw, [100, 1000, 10_000, 60_000])
        return Case("bytes", f"arrays nested {depth} deep", raw=b"\x91" * depth + b"\xc0")
    if choice == "claimed length":
        head = pick(draw, [b"\xdd", b"\xdf", b"\xdb", b"\xc6", b"\xc9"])
        return Case("bytes", f"header 0x{head[0]:02x} claiming 4 GB",
                    raw=head + b"\xff\xff\xff\xff" + b"\x01" * 8)
    return Case("bytes", "a bare ndarray extension", raw=pack(np.zeros((4, 4))))


def oversized_case(
    draw: st.DrawFn, model: type[Message], body: dict[str, Any], limit: int
) -> Case:
    """Just over the limit, far over it, or exactly at it (which must still be decoded)."""
    size, label = pick(draw, [
        (limit + 1, "one byte over the limit"),
        (limit + 1, "one byte over the limit"),
        (min(4 * limit, limit + 16 * 2**20), "far over the limit"),
        (limit, "exactly at the limit (must be decoded)"),
    ])
    if pick(draw, (False, True)):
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
    att, label = pick(draw, _BAD_ATTACHMENTS)
    if att.kind == "meta" and att.meta is not None and "id" not in att.meta:
        # a distinct id per case, so the reply window does not answer from an earlier one
        att = Attachment("meta", meta={**att.meta, "id": f"fz{draw(_ID_NUMBER)}"})
    return Case("attachment", f"attachment {label}", envelope(model.SCHEMA, model.VERSION, body),
                attachment=att, schema=model.SCHEMA)


def expired_case(draw: st.DrawFn, model: type[Message], body: dict[str, Any]) -> Case:
    """A valid body whose deadline has already passed."""
    late = pick(draw, [0.001, 1.0, 3600.0, 1.0e9])
    return Case("expired", f"deadline {late:g} s ago",
                envelope(model.SCHEMA, model.VERSION, body),
                attachment=Attachment("late", late_s=late), schema=model.SCHEMA)
