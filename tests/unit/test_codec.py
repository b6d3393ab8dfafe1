"""Contracts and wire format: arrays as dtype+shape+bytes, schema and version checks."""

from __future__ import annotations

import contextlib

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.codec import NDARRAY_EXT, DecodeError, pack, unpack
from common.messages import (
    REGISTRY,
    ClockTick,
    CoarsePlanRequest,
    DriveRequest,
    PhiCReply,
    decode,
    encode,
)


def test_array_travels_as_extension_not_list() -> None:
    phi = np.random.default_rng(0).random((100, 100))
    payload = encode(PhiCReply(version=3, phi=phi))
    raw = msgpack.unpackb(
        payload, raw=False, strict_map_key=False, ext_hook=lambda c, d: ("ext", c, len(d))
    )
    assert raw["body"]["phi"][0:2] == ("ext", NDARRAY_EXT)
    assert len(payload) < phi.nbytes + 200  # no per-float overhead
    back = decode(payload, PhiCReply)
    assert back.phi.dtype == phi.dtype and np.array_equal(back.phi, phi)


@settings(max_examples=50, deadline=None)
@given(
    shape=st.lists(st.integers(0, 5), min_size=0, max_size=3),
    dtype=st.sampled_from(["<f8", "<f4", "|u1", "<i4", "|b1"]),
)
def test_array_roundtrip_any_shape(shape: list[int], dtype: str) -> None:
    arr = (np.arange(int(np.prod(shape)) if shape else 1) % 3).astype(dtype).reshape(shape)
    out = unpack(pack({"a": arr}))["a"]
    assert out.shape == arr.shape and out.dtype == arr.dtype and np.array_equal(out, arr)


def test_schema_and_version_travel_with_payload() -> None:
    payload = encode(ClockTick(mission_time_s=12.5))
    obj = unpack(payload)
    assert obj["schema"] == "ClockTick" and obj["v"] == ClockTick.VERSION


@pytest.mark.parametrize(
    "payload, reason",
    [
        (b"\xc1\xff\x00garbage", "not a msgpack payload"),
        (pack([1, 2, 3]), "not a message envelope"),
        (pack({"schema": "NoSuchThing", "v": 1, "body": {}}), "unknown schema"),
        (pack({"schema": "ClockTick", "v": 99, "body": {"mission_time_s": 1.0}}), "wrong version"),
        (pack({"schema": "ClockTick", "v": 1, "body": {"mission_time_s": "soon"}}), "invalid"),
        (pack({"schema": "ClockTick", "v": 1, "body": {"mission_time_s": 1, "x": 2}}), "invalid"),
        (pack({"schema": "DriveRequest", "v": 1, "body": {"x": float("nan"), "y": 1}}), "finite"),
    ],
)
def test_malformed_payloads_say_why(payload: bytes, reason: str) -> None:
    with pytest.raises(DecodeError, match=reason):
        decode(payload)


def test_expected_schema_is_enforced() -> None:
    with pytest.raises(DecodeError, match="expected schema 'DriveRequest'"):
        decode(encode(ClockTick(mission_time_s=1.0)), DriveRequest)


def test_wrong_array_byte_count_is_rejected() -> None:
    header = msgpack.packb(["<f8", [10]])
    bad = pack(
        {
            "schema": "CoarsePlanRequest",
            "v": 1,
            "body": {"phi": msgpack.ExtType(NDARRAY_EXT, header + b"\0" * 8), "start": [1, 1, 0]},
        }
    )
    with pytest.raises(DecodeError, match="wrong byte count"):
        decode(bad, CoarsePlanRequest)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash_decode(data: bytes) -> None:
    with contextlib.suppress(DecodeError):
        decode(data)


def test_every_message_has_a_unique_schema() -> None:
    assert len(REGISTRY) == len({cls.SCHEMA for cls in REGISTRY.values()})
