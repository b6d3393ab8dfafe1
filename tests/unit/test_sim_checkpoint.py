"""The simulator bridge's checkpoint as a base and deltas (issue 33): a restore gives the state
of the last commit, a capture's delta carries no physics, a new step writes a base again, and a
missing delta is an error, never a silent older state."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from common.durable import ForeignState, StateError
from common.journal import Journal, encode_record, scan
from common.messages import AdvanceReply
from sim_bridge.checkpoint import MAX_DELTAS, SimCheckpoint


class FakeSim:
    """What the checkpoint reads of a `Simulation`: its physics, its snapshot, its restore."""

    def __init__(self) -> None:
        self.t = 0.0
        self.body = b"at rest"
        self.mast = [0.0, 0.0]
        self.physics_reads = 0
        self.restored: dict[str, Any] | None = None

    def physics_state(self) -> bytes:
        self.physics_reads += 1
        return self.body

    def snapshot(self, physics: bytes | None = None) -> dict[str, Any]:
        return {"physics": physics if physics is not None else self.body, "steps": self.t,
                "mast": list(self.mast)}

    def restore(self, snap: dict[str, Any]) -> None:
        self.restored = snap


def _records(path: Path) -> list[dict[str, Any]]:
    return scan(path.read_bytes())[0]


def _commit(ck: SimCheckpoint, sim: FakeSim, moved: bool, rid: str) -> None:
    reply = AdvanceReply(time_s=sim.t)
    ck.commit(sim, moved, rid, "advance", reply, {"odometry": int(sim.t)})  # type: ignore[arg-type]


def test_a_restore_is_the_last_commit_through_its_deltas(tmp_path: Path) -> None:
    path = tmp_path / "sim.checkpoint"
    sim = FakeSim()
    ck = SimCheckpoint(path, "m")
    sim.t, sim.body = 1.0, b"drove to A"
    _commit(ck, sim, True, "m:s1:1")  # a drive: the base
    sim.t, sim.mast = 2.0, [0.5, -0.1]
    _commit(ck, sim, False, "m:s1:2")  # a slew
    ck.images = 1
    sim.t = 3.0
    _commit(ck, sim, False, "m:s1:3")  # a capture
    records = _records(path)
    assert [sorted(r) for r in records] == [["mission", "state"], ["delta", "mission"],
                                            ["delta", "mission"]]
    assert all("physics" not in r["delta"]["sim"] for r in records[1:])  # no body moved
    assert sim.physics_reads == 1 and ck.bases == 1 and ck.commits == 3

    again, fresh = SimCheckpoint(path, "m"), FakeSim()
    state = again.restore(fresh)  # type: ignore[arg-type]
    assert state is not None and state["published"] == {"odometry": 3}
    assert fresh.restored == {"physics": b"drove to A", "steps": 3.0, "mast": [0.5, -0.1]}
    assert again.images == 1
    assert [again.answer(f"m:s1:{n}", "advance") for n in (1, 2, 3)] == [
        AdvanceReply(time_s=t) for t in (1.0, 2.0, 3.0)
    ]
    sim2 = FakeSim()
    sim2.t, sim2.body = 4.0, b"drove to B"
    _commit(again, sim2, True, "m:s1:4")  # appended after the restored deltas
    assert [r["delta"]["n"] for r in _records(path)[1:]] == [1, 2, 3]
    assert _records(path)[-1]["delta"]["sim"]["physics"] == b"drove to B"
    last, restored = SimCheckpoint(path, "m"), FakeSim()
    last.restore(restored)  # type: ignore[arg-type]
    assert restored.restored is not None and restored.restored["physics"] == b"drove to B"


def test_a_new_step_writes_a_base_with_its_answers_only(tmp_path: Path) -> None:
    path = tmp_path / "sim.checkpoint"
    sim = FakeSim()
    ck = SimCheckpoint(path, "m")
    for n in (1, 2, 3):
        sim.t = float(n)
        _commit(ck, sim, False, f"m:s1:{n}")
    sim.t = 4.0
    _commit(ck, sim, False, "m:s2:1")
    (record,) = _records(path)  # the base alone: the file holds one step
    assert [a["id"] for a in record["state"]["answers"]] == ["m:s2:1"]
    assert record["state"]["sim"]["physics"] == b"at rest"
    for n in range(2, MAX_DELTAS + 3):  # a long step writes a base again, bounded
        _commit(ck, sim, False, f"m:s2:{n}")
    assert ck.bases == 3 and len(_records(path)) < MAX_DELTAS
    again = SimCheckpoint(path, "m")
    again.restore(FakeSim())  # type: ignore[arg-type]
    assert again.answer(f"m:s2:{MAX_DELTAS + 2}", "advance") is not None
    assert again.answer("m:s1:3", "advance") is None


def test_a_torn_delta_is_not_committed_and_a_missing_one_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "sim.checkpoint"
    sim = FakeSim()
    ck = SimCheckpoint(path, "m")
    for n in (1, 2, 3, 4):
        sim.t = float(n)
        _commit(ck, sim, False, f"m:s1:{n}")
    ck.close()
    data = path.read_bytes()
    path.write_bytes(data[:-5])  # killed mid-append: request 4 was never answered
    torn, restored = SimCheckpoint(path, "m"), FakeSim()
    torn.restore(restored)  # type: ignore[arg-type]
    assert torn.answer("m:s1:3", "advance") is not None
    assert torn.answer("m:s1:4", "advance") is None  # redone from the state before it
    assert restored.restored is not None and restored.restored["steps"] == 3.0

    records = _records(path)
    del records[1]  # a delta lost in the middle (a corrupt frame is skipped on replay)
    path.write_bytes(b"".join(encode_record(r) for r in records))
    with pytest.raises(StateError, match="delta 1"):
        SimCheckpoint(path, "m").restore(FakeSim())  # type: ignore[arg-type]
    path.write_bytes(encode_record(_records(path)[-1]))  # deltas without a base
    with pytest.raises(StateError, match="no intact"):
        SimCheckpoint(path, "m").restore(FakeSim())  # type: ignore[arg-type]


def test_another_missions_checkpoint_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "sim.checkpoint"
    _commit(SimCheckpoint(path, "m"), FakeSim(), True, "m:s1:1")
    with Journal(path) as j:  # a delta of another mission appended
        j.append({"mission": "other", "delta": {"n": 1}})
    with pytest.raises(ForeignState):
        SimCheckpoint(path, "m").restore(FakeSim())  # type: ignore[arg-type]
    assert SimCheckpoint(tmp_path / "none", "m").restore(FakeSim()) is None  # type: ignore[arg-type]
