"""The simulator bridge's checkpoint: the world's dynamic state at every request boundary.

The world is rebuilt from its seed (`World.generate` and the `Simulation` build are
bit-identical); what a restarted bridge needs besides is the rover, its wheels and the mast,
and the mission clock (`Simulation.snapshot`), the bridge's image counter (image ids), and the
answers to the requests of the executive's current step with their ids (`STEP_ANSWERS`): a
retry of one of them after a restart gets the first answer instead of being done twice. That
covers the executive restarting too (killed with the bridge, or alone): it resumes at the start
of the step it checkpointed last and redoes that step's requests with the same ids (its ids are
``<mission>:<step>:<n>``), so the bridge answers those it already did from here and does the
rest, and nothing is captured or driven twice. A request the bridge died in was never
committed, so its retry is redone from the last checkpoint, and comes out the same (the
physics restore is bit-identical); what it had published before dying is published again,
identically (the publication log, whose position is checkpointed too, recognises it).

Committed after each request that changes the world (drive, point, capture, advance) is done
and its messages are published, fsynced, before its reply is sent.

The file is a journal (`common.journal.Journal`, issue 33). Its first record is a base: the
whole state, as `common.durable.Checkpoint` writes it (``{"mission", "state"}``), written by
atomic replace (`Journal.rewrite`) when the first request of a new step is committed (or after
`MAX_DELTAS` deltas). Each other commit appends a delta, one write and one fsync: what that
request changed (the clock, odometer, mast and steering; the physics only after a drive; the
image counter; the publication log's position; its answer). A restore applies the deltas to
the base in order; they are numbered, and a missing one is a `StateError`, never a silent
older state. Before, every request rewrote the whole state (the physics, ~93 KB, and every
answer of the step, a capture's image 49 KB each) to a new file: two fsyncs, a rename and up
to a megabyte per request.

Why every reply still waits for an fsync: against a killed process (``kill -9``, what the
chaos harness does), no fsync is needed at all, since what was written is in the kernel's
page cache, which the restarted process reads. The fsync is for a host crash. After a reply,
the executive may checkpoint its next step (fsynced), holding the pose and the mission time
that reply carried. A bridge that came back older than that would redo the executive's next
step from the wrong state, and the bridge cannot tell which request is the last of a step.
So a reply is sent only after its commit is durable, and the commit is made cheap instead.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from common.durable import StateError, check_mission
from common.journal import Journal, scan
from common.messages import Message, decode, encode
from sim_bridge.simulation import Simulation

#: Answers kept per step (a step is a drive, a sweep's points and captures and the charges: ~20).
STEP_ANSWERS = 64
#: Deltas after a base before a commit writes a base again (bounds the file and a restore).
MAX_DELTAS = 256


def step_of(request_id: str) -> str:
    """The step an executive request id belongs to: ``<mission>:<step>`` of
    ``<mission>:<step>:<n>`` (an id of another form is its own step)."""
    head, sep, _n = request_id.rpartition(":")
    return head if sep else request_id


class SimCheckpoint:
    """Checkpoint file of one simulator bridge (see the module docstring)."""

    def __init__(self, path: str | os.PathLike[str], mission_id: str) -> None:
        self.path = Path(path)
        self.mission_id = mission_id
        self.journal = Journal(self.path)
        self.images = 0  # images captured so far (the next image's number - 1)
        self._physics: bytes | None = None  # physics state since the last drive
        self._answers: dict[str, tuple[str, bytes]] = {}  # this step's id -> key, encoded reply
        self._step: str | None = None
        self._deltas: int | None = None  # deltas after the file's base; None: no base yet
        self.commits = 0
        self.bases = 0  # commits that wrote a base
        self.commit_s = 0.0  # wall time spent committing [s]

    def _keep(self, request_id: str, key: str, reply: bytes) -> bool:
        """Keep the answer to ``request_id``; True when it begins a new step (the executive
        checkpointed the step before: that step's answers are forgotten)."""
        step = step_of(request_id)
        new_step = step != self._step
        if new_step:
            self._answers, self._step = {}, step
        self._answers.pop(request_id, None)
        self._answers[request_id] = (key, reply)
        while len(self._answers) > STEP_ANSWERS:
            self._answers.pop(next(iter(self._answers)))
        return new_step

    def _load(self) -> dict[str, Any] | None:
        """The committed state: the base with its deltas applied (None: no file).

        Raises:
            ForeignState: it is another mission's.
            StateError: no intact base, or a delta missing or out of order.
        """
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return None
        records, _ = scan(data)
        check_mission(self.path, [r.get("mission") for r in records], self.mission_id)
        bases = [i for i, r in enumerate(records) if isinstance(r.get("state"), dict)]
        if not bases:
            raise StateError(f"{self.path}: no intact checkpoint record ({len(data)} bytes)")
        state: dict[str, Any] = dict(records[bases[-1]]["state"])
        answers = state.get("answers")
        if answers is None:  # a checkpoint of before the step's answers: its last one
            answers = [state["last"]] if state.get("last") else []
        self._answers = {a["id"]: (a["key"], a["reply"]) for a in answers}
        self._step = step_of(answers[-1]["id"]) if answers else None
        state["sim"] = dict(state["sim"])
        deltas = records[bases[-1] + 1 :]
        for n, record in enumerate(deltas, start=1):
            delta = record.get("delta")
            if not isinstance(delta, dict) or delta.get("n") != n:
                raise StateError(f"{self.path}: delta {n} after the base is missing")
            state["sim"].update(delta["sim"])  # its physics only if the request drove
            state["images"], state["published"] = delta["images"], delta["published"]
            if delta.get("answer"):
                a = delta["answer"]
                self._keep(a["id"], a["key"], a["reply"])
        self._deltas = len(deltas)
        return state

    def restore(self, sim: Simulation) -> dict[str, Any] | None:
        """Put ``sim`` (freshly built from the seed) into the committed state; the state, or
        None when nothing was committed yet (``sim`` stays as built)."""
        state = self._load()
        if state is None:
            return None
        sim.restore(state["sim"])
        self._physics = state["sim"]["physics"]
        self.images = int(state["images"])
        return state

    def commit(
        self,
        sim: Simulation,
        moved: bool,
        request_id: str | None,
        key: str,
        reply: Message,
        published: dict[str, int],
    ) -> None:
        """The state after a request (``moved``: it stepped the physics), its reply, and the
        position of the publication log (`PublicationLog.position`) it goes with; durable
        when this returns."""
        t0 = time.perf_counter()
        drove = moved or self._physics is None
        if drove:
            self._physics = sim.physics_state()
        answer = None
        new_step = False
        if request_id:
            encoded = encode(reply)
            answer = {"id": request_id, "key": key, "reply": encoded}
            new_step = self._keep(request_id, key, encoded)
        snap = sim.snapshot(self._physics)
        if new_step or self._deltas is None or self._deltas >= MAX_DELTAS:
            answers = [{"id": i, "key": k, "reply": r} for i, (k, r) in self._answers.items()]
            base = {"sim": snap, "images": self.images, "answers": answers, "published": published}
            self.journal.rewrite([{"mission": self.mission_id, "state": base}])
            self._deltas = 0
            self.bases += 1
        else:
            if not drove:
                del snap["physics"]  # the base's or an earlier delta's, unchanged
            self._deltas += 1
            delta = {"n": self._deltas, "sim": snap, "images": self.images,
                     "published": published, "answer": answer}
            self.journal.append({"mission": self.mission_id, "delta": delta})
        self.commits += 1
        self.commit_s += time.perf_counter() - t0

    def answer(self, request_id: str | None, key: str) -> Message | None:
        """The committed reply to request ``request_id`` on ``key``, if it is of this step."""
        found = None if request_id is None else self._answers.get(request_id)
        if found is None or found[0] != key:
            return None
        return decode(found[1])

    def close(self) -> None:
        self.journal.close()
