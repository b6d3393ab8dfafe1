"""Durable append-only journal of dict records (write-ahead log).

Written for the map server's updates, shared by every service with durable state
(`common.durable`).

Each record is framed as

    magic b"BLJ1" | u32 length | u32 crc32(payload) | u32 crc32(first 12 bytes) | payload

(little-endian), payload = msgpack of a dict. :meth:`Journal.append` writes the whole frame
with one ``write`` and ``fsync``s before returning, so an update may be acknowledged once
``append`` returns. :meth:`Journal.append_many` is the group commit: the frames of several
records in one ``write`` and one ``fsync``, every one durable when it returns (a writer that
holds several acknowledgements at once waits for the one fsync, never acknowledges before it).
:meth:`Journal.rewrite` replaces the whole journal atomically (compaction: temporary file,
fsync, rename, fsync of the directory).

Reading (:meth:`Journal.replay`) tolerates the two ways a log goes bad:
- a torn tail (crash mid-write): an incomplete last frame is ignored, and truncated away the
  first time the journal is opened for writing;
- corruption: a frame whose payload CRC fails is skipped with a warning; a frame whose header
  CRC fails is skipped by scanning forward for the next valid header, with a warning.
"""

from __future__ import annotations

import logging
import os
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

import msgpack

log = logging.getLogger(__name__)

MAGIC = b"BLJ1"
_HEAD = struct.Struct("<4sIII")
HEADER_SIZE = _HEAD.size  # 16 bytes
MAX_RECORD_BYTES = 16 * 1024 * 1024


class JournalError(Exception):
    """A record cannot be journalled (not a dict, not serialisable, too large)."""


def encode_record(record: dict[str, Any]) -> bytes:
    """One framed record."""
    if not isinstance(record, dict):
        raise JournalError(f"a journal record must be a dict, got {type(record).__name__}")
    try:
        payload = msgpack.packb(record, use_bin_type=True)
    except (TypeError, ValueError, OverflowError) as e:
        raise JournalError(f"record is not msgpack-serialisable: {e}") from e
    if len(payload) > MAX_RECORD_BYTES:
        raise JournalError(f"record of {len(payload)} bytes exceeds {MAX_RECORD_BYTES}")
    head = struct.pack("<4sII", MAGIC, len(payload), zlib.crc32(payload))
    return head + struct.pack("<I", zlib.crc32(head)) + payload


def _valid_header(buf: bytes | memoryview, pos: int) -> tuple[int, int] | None:
    """(length, payload crc) of a valid header at pos, else None."""
    magic, length, crc, hcrc = _HEAD.unpack_from(buf, pos)
    if magic != MAGIC or zlib.crc32(buf[pos : pos + 12]) != hcrc or length > MAX_RECORD_BYTES:
        return None
    return length, crc


def scan(data: bytes) -> tuple[list[dict[str, Any]], int]:
    """Decode every readable record of a journal image.

    Returns:
        (records, end): the good records in order, and the offset just past the last complete
        frame (everything after it is a torn tail or unreadable garbage).
    """
    records: list[dict[str, Any]] = []
    buf = memoryview(data)
    pos, end, size = 0, 0, len(data)
    while size - pos >= HEADER_SIZE:
        head = _valid_header(buf, pos)
        if head is None:
            nxt = data.find(MAGIC, pos + 1)
            while nxt != -1 and (size - nxt < HEADER_SIZE or _valid_header(buf, nxt) is None):
                nxt = data.find(MAGIC, nxt + 1)
            if nxt == -1:
                log.warning(
                    "journal: unreadable bytes at offset %d to end (%d bytes)", pos, size - pos
                )
                break
            log.warning("journal: corrupt header at offset %d, resynchronised at %d", pos, nxt)
            pos = nxt
            continue
        length, crc = head
        start = pos + HEADER_SIZE
        if start + length > size:
            break  # torn tail: header written, payload incomplete
        payload = bytes(buf[start : start + length])
        pos = end = start + length
        if zlib.crc32(payload) != crc:
            log.warning(
                "journal: CRC mismatch in record at offset %d, skipped", start - HEADER_SIZE
            )
            continue
        try:
            rec = msgpack.unpackb(payload, raw=False)
        except (ValueError, msgpack.UnpackException) as e:
            log.warning("journal: undecodable record at offset %d: %s", start - HEADER_SIZE, e)
            continue
        if not isinstance(rec, dict):
            log.warning("journal: record at offset %d is not a dict, skipped", start - HEADER_SIZE)
            continue
        records.append(rec)
    return records, end


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def fsync_dir(directory: Path) -> None:
    """fsync a directory, so a file created or renamed in it survives a host crash."""
    dfd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


class Journal:
    """Append-only, fsync'd, CRC-checked log of dict records at ``path``.

    The file is opened for writing on the first :meth:`append` (creating it and its directory
    if needed); at that point an incomplete tail left by a crash is truncated. One writer per
    file; :meth:`replay` may be called at any time.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fd: int | None = None

    def _open_for_append(self) -> int:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        created = not self.path.exists()
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o600)
        os.fchmod(fd, 0o600)  # state may hold truth (the simulator's labels): owner only
        try:
            size = os.fstat(fd).st_size
            if size:
                with open(self.path, "rb") as f:
                    data = f.read()
                _, end = scan(data)
                if end < size:
                    log.warning(
                        "journal %s: truncating %d bytes of torn tail", self.path, size - end
                    )
                    os.ftruncate(fd, end)
                    os.fsync(fd)
            os.lseek(fd, 0, os.SEEK_END)
        except BaseException:
            os.close(fd)
            raise
        if created:  # make the new directory entry durable too
            fsync_dir(self.path.parent)
        return fd

    def append(self, record: dict[str, Any], sync: bool = True) -> None:
        """Write one record and, with ``sync``, fsync it: durable when this returns.

        Without ``sync`` the record is in the operating system's hands when this returns: a
        process killed afterwards keeps it, a host that loses power may not (`sync` later).

        Raises:
            JournalError: record not a dict, not msgpack-serialisable or too large.
            OSError: the write or fsync failed (the record may or may not be on disk).
        """
        frame = encode_record(record)
        if self._fd is None:
            self._fd = self._open_for_append()
        _write_all(self._fd, frame)
        if sync:
            os.fsync(self._fd)

    def append_many(self, records: list[dict[str, Any]], sync: bool = True) -> None:
        """Group commit: write ``records`` in order with one ``write`` and, with ``sync``, one
        fsync: every one is durable when this returns, as if each had been `append`ed.

        A crash during the call may leave any of them on disk or none (a torn frame is
        dropped on replay), so none may be acknowledged before this returns.

        Raises:
            JournalError: a record is not a dict, not serialisable or too large (checked for
                every record before anything is written: nothing is written then).
            OSError: the write or fsync failed.
        """
        frames = b"".join(encode_record(r) for r in records)
        if not frames:
            return
        if self._fd is None:
            self._fd = self._open_for_append()
        _write_all(self._fd, frames)
        if sync:
            os.fsync(self._fd)

    def rewrite(self, records: list[dict[str, Any]]) -> None:
        """Replace the journal by ``records`` atomically, durable when this returns: a crash at
        any instant leaves the old journal or the new one, never a mix (temporary file written
        and fsynced, renamed over the old one, the directory fsynced). Appends go on after
        them."""
        frames = b"".join(encode_record(r) for r in records)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)  # owner only
        try:
            os.fchmod(fd, 0o600)
            _write_all(fd, frames)
            os.fsync(fd)
            os.replace(tmp, self.path)
            fsync_dir(self.path.parent)
        except BaseException:
            os.close(fd)
            raise
        self.close()
        self._fd = fd  # at the end of the new journal: the next append follows its records

    def sync(self) -> None:
        """fsync what was appended without ``sync``."""
        if self._fd is not None:
            os.fsync(self._fd)

    def replay(self) -> Iterator[dict[str, Any]]:
        """The good records in append order (torn tail ignored, corrupt records skipped)."""
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            return iter(())
        records, _ = scan(data)
        return iter(records)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Journal:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
