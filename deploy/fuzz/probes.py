"""What the fuzzer watches for change: each domain's state, read from outside the service.

- ``sim_bridge``: the rover's pose and mission clock (the ``pose`` query, read-only);
- ``map_server``: Phi_c, its version and applied detections (the ``phi_c`` query) and the
  journal file (size and sha256) when the fuzzer knows where it is;
- ``perception``: what it published (labels and detections, heard as the observer), each
  tied to the image id of the request that caused it (`Publications`);
- the planners and the other subscribers have no state the fuzzer can read: for them only
  crashes and unanswered requests count.

A `Snapshot` is compared by equality; ``describe`` says what differs.
"""

from __future__ import annotations

import asyncio
import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.bus import Bus
from common.journal import scan
from common.keys import RoverKeys
from common.messages import Detection, Empty, ImageLabel, PhiCReply, PhiCRequest, RoverState, encode


@dataclass(frozen=True)
class Snapshot:
    """A domain's observable state; ``parts`` maps a name to a digest."""

    parts: tuple[tuple[str, str], ...] = ()

    def differs(self, other: Snapshot) -> list[str]:
        mine, theirs = dict(self.parts), dict(other.parts)
        return sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def file_digest(path: Path) -> tuple[int, str]:
    """(size [bytes], sha256 prefix) of a file; (-1, "") if it does not exist."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return -1, ""
    return len(data), _digest(data)


class Probes:
    """Reads each domain's state through the observer's session."""

    def __init__(self, observer: Bus, keys: RoverKeys, journal: Path | None) -> None:
        self.bus = observer
        self.keys = keys
        self.journal = journal
        self.map_version = 0
        self.last_pose: RoverState | None = None

    @property
    def observed(self) -> dict[str, list[str]]:
        return {
            "sim_bridge": ["pose", "mission clock"],
            "map_server": ["phi_c", "phi_c version", "applied detections"]
            + (["journal file"] if self.journal else []),
            "perception": ["published labels", "published detections"],
        }

    async def snapshot(self, domain: str) -> Snapshot | None:
        """The domain's state now; None if it has none the fuzzer can read."""
        if domain == "sim_bridge":
            state = await self.bus.request(self.keys.pose, Empty(), RoverState, timeout=30.0)
            self.last_pose = state
            return Snapshot((("pose and clock", _digest(encode(state))),))
        if domain == "map_server":
            reply = await self.bus.request(self.keys.phi_c, PhiCRequest(), PhiCReply, timeout=30.0)
            self.map_version = reply.version
            parts = [
                ("phi_c", _digest(reply.phi.tobytes())),
                ("phi_c version", str(reply.version)),
                ("applied detections", _digest(repr(reply.detections).encode())),
            ]
            if self.journal is not None:
                size, digest = file_digest(self.journal)
                parts.append(("journal file", f"{size}:{digest}"))
            return Snapshot(tuple(parts))
        return None


@dataclass
class Publications:
    """Perception's labels and detections as heard, by image id (its only visible effect)."""

    labels: dict[str, int] = field(default_factory=dict)
    detections: dict[str, int] = field(default_factory=dict)

    def count(self, image_id: str) -> int:
        return self.labels.get(image_id, 0) + self.detections.get(image_id, 0)

    def ids(self) -> set[str]:
        return set(self.labels) | set(self.detections)

    async def follow(self, observer: Bus, keys: RoverKeys) -> None:
        async def labels() -> None:
            async for _key, msg in observer.subscribe(keys.image_labels, ImageLabel):
                self.labels[msg.image_id] = self.labels.get(msg.image_id, 0) + 1

        async def detections() -> None:
            async for _key, msg in observer.subscribe(keys.detections, Detection):
                self.detections[msg.image_id] = self.detections.get(msg.image_id, 0) + 1

        await asyncio.gather(labels(), detections())


def appended_records(journal: Path, offset: int) -> list[dict[str, Any]]:
    """The journal records written after byte ``offset`` (the map server's frame format)."""
    with open(journal, "rb") as fh:
        fh.seek(offset)
        records, _end = scan(fh.read())
    return records
