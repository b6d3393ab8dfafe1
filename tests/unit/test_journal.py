"""Unit tests for common.journal and journal-based recovery of MapState."""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.journal import HEADER_SIZE, Journal, JournalError, encode_record
from services.map_server.maps import MapState, MapUpdateError

RECORDS = [{"kind": "detection", "x": float(i), "y": 2.0 * i, "label": "igneous"} for i in range(5)]


def _write(path: Path, records: list[dict]) -> None:
    with Journal(path) as j:
        for r in records:
            j.append(r)


def _frame_offsets(records: list[dict]) -> list[int]:
    offs, pos = [], 0
    for r in records:
        offs.append(pos)
        pos += len(encode_record(r))
    return offs


def test_append_replay_round_trip(tmp_path):
    path = tmp_path / "sub" / "map.journal"
    assert list(Journal(path).replay()) == []  # missing file: empty
    _write(path, RECORDS)
    assert list(Journal(path).replay()) == RECORDS
    # Reopening appends after the existing records.
    _write(path, [{"kind": "prior", "regions": [[0.0, 10.0, 0.0, 10.0]]}])
    got = list(Journal(path).replay())
    assert got[:5] == RECORDS and got[5]["kind"] == "prior"


def test_bad_records_rejected(tmp_path):
    j = Journal(tmp_path / "j")
    with pytest.raises(JournalError):
        j.append(["not", "a", "dict"])  # type: ignore[arg-type]
    with pytest.raises(JournalError):
        j.append({"x": object()})
    j.close()


@pytest.mark.parametrize("cut", [1, HEADER_SIZE - 3, HEADER_SIZE, HEADER_SIZE + 5])
def test_torn_tail_ignored_then_truncated_on_append(tmp_path, caplog, cut):
    path = tmp_path / "j"
    _write(path, RECORDS)
    last = _frame_offsets(RECORDS)[-1]
    with path.open("r+b") as f:  # crash mid-write of the last record: keep `cut` bytes of it
        f.truncate(last + cut)
    assert list(Journal(path).replay()) == RECORDS[:-1]
    with caplog.at_level(logging.WARNING, logger="common.journal"):
        _write(path, [{"kind": "after-crash"}])
    assert "truncating" in caplog.text
    assert path.stat().st_size == last + len(encode_record({"kind": "after-crash"}))
    assert list(Journal(path).replay()) == [*RECORDS[:-1], {"kind": "after-crash"}]


def test_corrupted_payload_byte_skipped_with_warning(tmp_path, caplog):
    path = tmp_path / "j"
    _write(path, RECORDS)
    off = _frame_offsets(RECORDS)[2] + HEADER_SIZE + 3
    data = bytearray(path.read_bytes())
    data[off] ^= 0x40
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="common.journal"):
        got = list(Journal(path).replay())
    assert got == [RECORDS[i] for i in (0, 1, 3, 4)]
    assert "CRC mismatch" in caplog.text
    # Appending keeps the complete (if corrupt) frame and adds after it.
    _write(path, [{"kind": "new"}])
    assert list(Journal(path).replay())[-1] == {"kind": "new"}


@pytest.mark.parametrize("byte", [0, 5, 13])  # magic, length, header CRC
def test_corrupted_header_resynchronises(tmp_path, caplog, byte):
    path = tmp_path / "j"
    _write(path, RECORDS)
    data = bytearray(path.read_bytes())
    data[_frame_offsets(RECORDS)[1] + byte] ^= 0xFF
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="common.journal"):
        got = list(Journal(path).replay())
    assert got == [RECORDS[i] for i in (0, 2, 3, 4)]
    assert "corrupt header" in caplog.text


def test_garbage_tail_truncated(tmp_path):
    path = tmp_path / "j"
    _write(path, RECORDS[:2])
    with path.open("ab") as f:
        f.write(b"\x00" * 40)
    assert list(Journal(path).replay()) == RECORDS[:2]
    _write(path, [{"kind": "z"}])
    assert list(Journal(path).replay()) == [*RECORDS[:2], {"kind": "z"}]


# ---- Recovery: replay into a fresh MapState equals the live state ---------------------------

_coord = st.floats(min_value=0.0, max_value=100.0, allow_nan=False)
_detection = st.builds(
    lambda x, y, label: {"kind": "detection", "x": x, "y": y, "label": label},
    _coord,
    _coord,
    st.sampled_from(["igneous", "sedimentary"]),
)
_near_repeat = st.builds(  # a cluster around (50, 50) that exercises the clip
    lambda x: {"kind": "detection", "x": x, "y": 50.0, "label": "igneous"},
    st.floats(min_value=46.0, max_value=54.0),
)
_bad = st.sampled_from(
    [
        {"kind": "detection", "x": float("nan"), "y": 1.0, "label": "igneous"},
        {"kind": "detection", "x": 150.0, "y": 1.0, "label": "igneous"},
        {"kind": "detection", "x": 1.0, "y": 1.0, "label": "background"},
        {"kind": "prior", "regions": [[10.0, 5.0, 0.0, 10.0]]},
        {"kind": "nonsense"},
    ]
)
_prior = st.builds(
    lambda x0, y0, w, h, s: {
        "kind": "prior",
        "regions": [[x0, min(100.0, x0 + w), y0, min(100.0, y0 + h)]],
        "scale": s,
    },
    st.floats(min_value=0.0, max_value=90.0),
    st.floats(min_value=0.0, max_value=90.0),
    st.floats(min_value=2.0, max_value=30.0),
    st.floats(min_value=2.0, max_value=30.0),
    st.one_of(st.none(), st.floats(min_value=1.0, max_value=100.0)),
)


@settings(
    max_examples=25,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(st.lists(st.one_of(_detection, _near_repeat, _bad, _prior), max_size=12))
def test_replay_equals_live_state(updates):
    live = MapState()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "map.journal"
        with Journal(path) as j:
            for u in updates:  # service order: validate, journal (fsync), apply, acknowledge
                try:
                    parsed = live.validate(u)
                except MapUpdateError:
                    continue
                j.append(parsed.model_dump())
                live.apply(parsed)
        recovered = MapState.from_records(Journal(path).replay())
    assert recovered.version == live.version
    assert recovered.detections == live.detections
    np.testing.assert_array_equal(recovered.phi_c, live.phi_c)
    assert recovered.snapshot() == live.snapshot()


def test_replay_skips_invalid_records_with_warning(caplog):
    good = {"kind": "detection", "x": 10.0, "y": 10.0, "label": "igneous"}
    bad = {"kind": "detection", "x": 10.0, "y": 1e3, "label": "igneous"}
    with caplog.at_level(logging.WARNING, logger="services.map_server.maps"):
        state = MapState.from_records([good, bad, {"kind": "?"}])
    assert state.version == 1 and len(state.detections) == 1
    assert caplog.text.count("skipping journal record") == 2


def test_group_commit_writes_every_record_or_none(tmp_path, monkeypatch):
    """`append_many`: the records in order, one write and one fsync for all of them; a record
    that cannot be journalled stops the group before anything is written."""
    import os

    path = tmp_path / "group.journal"
    fsyncs: list[int] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (fsyncs.append(fd), real_fsync(fd))[1])
    with Journal(path) as j:
        j.append(RECORDS[0])
        before = len(fsyncs)
        j.append_many(RECORDS[1:])
        assert len(fsyncs) == before + 1
        with pytest.raises(JournalError):
            j.append_many([RECORDS[0], {"bad": object()}])
        j.append_many([])
    assert list(Journal(path).replay()) == RECORDS


def test_rewrite_replaces_the_journal_and_appends_follow(tmp_path):
    path = tmp_path / "compact.journal"
    _write(path, RECORDS)
    with Journal(path) as j:
        j.append(RECORDS[0])
        j.rewrite(RECORDS[3:])
        j.append(RECORDS[0])
    assert list(Journal(path).replay()) == [*RECORDS[3:], RECORDS[0]]
    assert not (tmp_path / "compact.journal.tmp").exists()
    assert path.stat().st_mode & 0o777 == 0o600
    with Journal(path) as fresh:  # a journal never opened for appending may be rewritten too
        fresh.rewrite([])
    assert list(Journal(path).replay()) == []
