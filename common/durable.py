"""Durable state of a service, scoped to its mission: checkpoints, publication logs, receipts.

Issue #14: any process may die mid-mission and nothing is lost. A service keeps what it must not
lose under its state directory (`Service.state_path`), every file tagged with the mission id
(`ServiceConfig.mission_id`, set by deploy/up.py): a fresh mission never reads another
mission's state, and state of another mission is refused with `ForeignState`, which names both.

- `common.journal.Journal`: the append-only, CRC-framed, fsynced log (the map server's updates,
  the link's queue, the ground station's ledger).
- `Checkpoint`: a service's latest state as one framed record, replaced atomically (a
  temporary file written and fsynced, renamed over the old one, the directory fsynced): a
  process killed at any instant finds the old state or the new one, never a mix.
- `PublicationLog`: every message a service published on the keys that must not be lost, in
  order, read back in pages (`HistoryRequest` -> `HistoryReply`): a subscriber that was down
  (the evaluator, the link) reads what it missed from the publisher, where each publication is
  recorded once. A message is written to the log before it is published (not fsynced: a killed
  process keeps what it wrote; `sync` at the service's own commit points covers a host crash).
- `Receipts`: at-least-once in, exactly-once taken: a message heard twice (a restarted
  publisher redoing its work, a history page overlapping what was heard live) is taken once,
  known by its encoding.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Awaitable, Callable, Iterable
from pathlib import Path
from typing import Any

from common.journal import Journal, encode_record, fsync_dir, scan
from common.messages import (
    MAX_HISTORY_PAGE,
    HistoryEntry,
    HistoryReply,
    HistoryRequest,
    Message,
    encode,
)

log = logging.getLogger("durable")

#: A history page is cut when its payloads reach this size [bytes] (`HistoryReply.MAX_BYTES`).
PAGE_BYTES = 2 * 1024 * 1024


def current_request_id() -> str | None:
    """The id of the request being handled, inside a handler (None outside one): the bus's
    `common.requests.current_request_id`. A durable server stores it with its committed answer, so
    the retry of a request it committed and died before answering gets that answer again (a
    request it died in before committing is redone from the last checkpoint, which is the same
    as doing it once)."""
    from common import requests

    return requests.current_request_id()


class ForeignState(RuntimeError):
    """The state directory holds another mission's state."""


class StateError(RuntimeError):
    """A state file exists but cannot be read (no intact record)."""


def check_mission(path: Path, found: Iterable[Any], mission_id: str) -> None:
    """Raise `ForeignState` unless every mission id in ``found`` is ``mission_id``."""
    foreign = {m for m in found} - {mission_id}
    if foreign:
        raise ForeignState(
            f"{path} holds mission {sorted(map(str, foreign))}, this is mission "
            f"{mission_id!r}: use a fresh state directory (or resume that mission)"
        )


class Checkpoint:
    """The latest state of a service at ``path``, one record replaced atomically."""

    def __init__(self, path: str | os.PathLike[str], mission_id: str) -> None:
        self.path = Path(path)
        self.mission_id = mission_id

    def load(self) -> dict[str, Any] | None:
        """The saved state, or None if there is none.

        Raises:
            ForeignState: it is another mission's.
            StateError: the file exists but holds no intact record.
        """
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return None
        records, _ = scan(data)
        if not records or not isinstance(records[-1].get("state"), dict):
            raise StateError(f"{self.path}: no intact checkpoint record ({len(data)} bytes)")
        check_mission(self.path, [records[-1].get("mission")], self.mission_id)
        return records[-1]["state"]

    def save(self, state: dict[str, Any]) -> None:
        """Replace the saved state; durable when this returns."""
        frame = encode_record({"mission": self.mission_id, "state": state})
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # owner only
        try:
            view = memoryview(frame)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)
        fsync_dir(self.path.parent)


class PublicationLog:
    """What a service published on ``topics`` (`common.wiring.KEYS` names), durably and in order.

    Each entry keeps the mission time of its publication [s], its concrete key and the encoded
    message. All entries are also kept in memory (a mission publishes a few MB at most) so a
    page is served without reading the file.
    """

    def __init__(
        self, path: str | os.PathLike[str], mission_id: str, topics: Iterable[str]
    ) -> None:
        self.journal = Journal(path)
        self.mission_id = mission_id
        self.entries: dict[str, list[HistoryEntry]] = {t: [] for t in topics}
        records = list(self.journal.replay())
        check_mission(self.journal.path, [r.get("mission") for r in records], mission_id)
        for r in records:
            topic = r.get("topic")
            if topic in self.entries:
                self.entries[topic].append(
                    HistoryEntry(t_s=r["t"], key=r["key"], payload=r["msg"])
                )
        self._redo: dict[str, int] = {}  # topic -> next logged entry a redo should repeat
        if records:
            counts = ", ".join(f"{t} {len(e)}" for t, e in self.entries.items())
            log.info("publication log %s: %s", self.journal.path, counts)

    def position(self) -> dict[str, int]:
        """Entries published per topic as of now: checkpoint it with the state it goes with
        (during a redo, the entries it has published again so far)."""
        return {t: self._redo.get(t, len(e)) for t, e in self.entries.items()}

    def rewind(self, position: dict[str, int]) -> None:
        """The service restored a checkpoint taken at ``position`` and redoes its work from
        there: what it publishes again is recognised, entry by entry, as already logged."""
        self._redo = {
            t: min(int(position.get(t, len(e))), len(e))
            for t, e in self.entries.items()
            if position.get(t, len(e)) < len(e)
        }
        if self._redo:
            again = {t: len(self.entries[t]) - n for t, n in self._redo.items()}
            log.info("publication log: a redo will publish again %s", again)

    def record(self, topic: str, key: str, msg: Message, t_s: float) -> None:
        """Log ``msg`` as published on ``key`` (of ``topic``) at mission time ``t_s`` [s];
        call it just before publishing. After `rewind` a message equal to the next logged one
        is that one published again (at least once): it is not logged twice."""
        payload = encode(msg)
        entries = self.entries[topic]
        redo = self._redo.get(topic)
        if redo is not None:
            if entries[redo].payload == payload and entries[redo].key == key:
                self._redo[topic] = redo + 1
                if redo + 1 == len(entries):
                    del self._redo[topic]
                return
            log.warning(
                "publication log: the redo of %s differs from entry %d logged before the "
                "restart; both are kept",
                topic,
                redo,
            )
            del self._redo[topic]
        self.journal.append(
            {"mission": self.mission_id, "topic": topic, "t": t_s, "key": key, "msg": payload},
            sync=False,
        )
        entries.append(HistoryEntry(t_s=t_s, key=key, payload=payload))

    def sync(self) -> None:
        self.journal.sync()

    def close(self) -> None:
        self.journal.close()

    def page(self, req: HistoryRequest) -> HistoryReply:
        """Entries ``req.start`` onwards, at most ``req.limit`` and about `PAGE_BYTES`.

        Raises:
            ValueError: the topic is not logged here (an ``invalid`` reply).
        """
        entries = self.entries.get(req.topic)
        if entries is None:
            raise ValueError(f"topic {req.topic!r} is not logged here ({', '.join(self.entries)})")
        out: list[HistoryEntry] = []
        size = 0
        for entry in entries[req.start : req.start + min(req.limit, MAX_HISTORY_PAGE)]:
            if out and size + len(entry.payload) > PAGE_BYTES:
                break
            out.append(entry)
            size += len(entry.payload)
        return HistoryReply(topic=req.topic, start=req.start, entries=out, total=len(entries))


async def read_history(
    call: Callable[[HistoryRequest], Awaitable[HistoryReply]], topic: str
) -> list[HistoryEntry]:
    """Every entry of ``topic`` logged so far, page by page, through ``call``."""
    entries: list[HistoryEntry] = []
    while True:
        reply = await call(HistoryRequest(topic=topic, start=len(entries)))
        entries += reply.entries
        if not reply.entries or len(entries) >= reply.total:
            return entries


class Receipts:
    """Which messages were taken already, known by a digest of their key and encoding.

    A republished message is byte for byte the first one (the same seed gives the same mission;
    a restored publisher redoes its work identically), so its encoding names it; the same
    message on another key is another message.
    """

    def __init__(self) -> None:
        self._seen: set[bytes] = set()
        self.duplicates = 0

    @staticmethod
    def digest(msg: Message | bytes, key: str = "") -> bytes:
        """The name of ``msg`` (a message or its encoding) heard on ``key``."""
        payload = msg if isinstance(msg, bytes) else encode(msg)
        return hashlib.blake2b(key.encode() + b"\0" + payload, digest_size=16).digest()

    def mark(self, digest: bytes) -> None:
        """Count as seen the message of ``digest`` (one taken before a restart)."""
        self._seen.add(digest)

    def take(self, digest: bytes) -> bool:
        """True the first time ``digest`` is seen."""
        if digest in self._seen:
            self.duplicates += 1
            return False
        self._seen.add(digest)
        return True

    def first(self, msg: Message | bytes, key: str = "") -> bool:
        """True the first time ``msg`` is seen on ``key``."""
        return self.take(self.digest(msg, key))
