"""Hypothesis strategies for fuzz cases, built from the message contracts (`deploy.fuzz.schema`).

For a port taking message types ``types`` with payload limit ``limit``, `case_strategy`
draws one valid body and makes a bundle of cases from it, each of a kind drawn by weight
(valid values: `deploy.fuzz.valid`; bad ones: `deploy.fuzz.bad`; one case of each kind:
`deploy.fuzz.cases`):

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
from typing import Any

from hypothesis import HealthCheck, Phase, Verbosity, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

from common.codec import DecodeError, pack
from common.messages import REGISTRY, Message, decode
from deploy.fuzz.bad import outside
from deploy.fuzz.cases import (
    attachment_case,
    body_places,
    bytes_case,
    dotted,
    envelope_case,
    expired_case,
    field_case,
    oversized_case,
    pick,
    set_at,
    valid_case,
)
from deploy.fuzz.payloads import Attachment, Case, envelope, materialize
from deploy.fuzz.schema import Spec, spec_of_model
from deploy.fuzz.valid import number_edges, valid_body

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
        model = pick(draw, types)
        body = draw(valid_body(spec_of_model(model)))
        out = []
        # each kind by its weight: an index into the weighted list (sampled_from would
        # favour its first element)
        for kind in (pick(draw, kinds) for _ in range(BUNDLE)):
            if kind == "replay":
                first, second = (
                    _make(draw, pick(draw, MESSAGE_KINDS),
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
        inside = [(v, f"bound inside {v!r}") for v in number_edges(spec)[:4]]
        inside += [(v, f"{v!r}") for v in (0.0, -0.0)]
        return inside + [(v, f"bound outside {v!r}") for v in outside(spec)[::2]] + [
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
        for path, leaf in body_places(body, spec):
            for value, label in _edges(leaf):
                out.append(Case("boundary", f"{model.__name__}.{dotted(path)}: {label}",
                                envelope(model.SCHEMA, model.VERSION, set_at(body, path, value)),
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
