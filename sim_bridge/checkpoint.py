"""The simulator bridge's checkpoint: the world's dynamic state at every request boundary.

The world is rebuilt from its seed (`World.generate` and the `Simulation` build are
bit-identical); what a restarted bridge needs besides is the rover, its wheels and the mast,
and the mission clock (`Simulation.snapshot`), the bridge's image counter (image ids), and the
answer to the last request with its id: a retry of that request after a restart gets the first
answer instead of being done twice. A request the bridge died in was never committed, so its
retry is redone from the last checkpoint, and comes out the same (the physics restore is
bit-identical); what it had published before dying is published again, identically (the
publication log, whose position is checkpointed too, recognises it).

Committed after each request that changes the world (drive, point, capture, advance) is done
and its messages are published, fsynced, before its reply is sent.
"""

from __future__ import annotations

import os
import time
from typing import Any

from common.durable import Checkpoint
from common.messages import Message, decode, encode
from sim_bridge.simulation import Simulation


class SimCheckpoint:
    """Checkpoint file of one simulator bridge (see the module docstring)."""

    def __init__(self, path: str | os.PathLike[str], mission_id: str) -> None:
        self.file = Checkpoint(path, mission_id)
        self.images = 0  # images captured so far (the next image's number - 1)
        self._physics: bytes | None = None  # physics state since the last drive
        self._last: tuple[str, str, bytes] | None = None  # request id, key, encoded reply
        self.commits = 0
        self.commit_s = 0.0  # wall time spent committing [s]

    def restore(self, sim: Simulation) -> dict[str, Any] | None:
        """Put ``sim`` (freshly built from the seed) into the committed state; the state, or
        None when nothing was committed yet (``sim`` stays as built)."""
        state = self.file.load()
        if state is None:
            return None
        sim.restore(state["sim"])
        self._physics = state["sim"]["physics"]
        self.images = int(state["images"])
        last = state.get("last")
        self._last = (last["id"], last["key"], last["reply"]) if last else None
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
        position of the publication log (`PublicationLog.position`) it goes with."""
        t0 = time.perf_counter()
        if moved or self._physics is None:
            self._physics = sim.physics_state()
        self._last = (request_id, key, encode(reply)) if request_id else None
        last = None
        if self._last is not None:
            last = {"id": self._last[0], "key": self._last[1], "reply": self._last[2]}
        self.file.save(
            {
                "sim": sim.snapshot(self._physics),
                "images": self.images,
                "last": last,
                "published": published,
            }
        )
        self.commits += 1
        self.commit_s += time.perf_counter() - t0

    def answer(self, request_id: str | None, key: str) -> Message | None:
        """The committed reply to request ``request_id`` on ``key``, if it was the last one."""
        if request_id is None or self._last is None or self._last[:2] != (request_id, key):
            return None
        return decode(self._last[2])
