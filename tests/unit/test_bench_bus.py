"""The bus benchmark's refusals are refusals (deploy/benchmarks/bus.py): its timed "bad" payload
must fail the echo server's schema, or `schema_rejection_ms_p50` times an accepted request."""

from __future__ import annotations

import pytest

from common.codec import DecodeError
from common.messages import decode, encode
from deploy.benchmarks.bus import NOT_A_BLOB, Blob


def test_the_schema_rejection_payload_is_refused_and_a_good_blob_is_not() -> None:
    good = Blob(seq=1, data=b"y" * 1024)
    assert decode(encode(good), Blob) == good
    with pytest.raises(DecodeError, match="seq"):
        decode(NOT_A_BLOB, Blob)
