"""What a request means, apart from how it travels: ids, deadlines, errors, remembered answers.

- A request carries `RequestMeta` (its id and wall-clock deadline) beside its payload; a server
  answers a repeated id with its first answer (`ReplyCache`) and refuses work past the deadline
  (`check_deadline`, `Expired`).
- A caller gets the reply or one of the typed `BusError`s: `RequestTimeout` (retry with its
  ``request_id``), `NoResponder`, `RemoteError` (the remote code and reason).
- A handler refuses transiently with a `HandlerError` (`Unavailable`, `Expired`): answered with
  its code, not remembered for the id.

Pure module (no zenoh, no asyncio): `common.bus` applies it to zenoh's queries, and a server
that rebuilds its answers from a journal (the map server's `AnswerWindow`) uses it without a bus.
"""

from __future__ import annotations

import collections
import contextlib
import contextvars
import math
import secrets
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

import msgpack

from common.codec import DecodeError, safe_text
from common.messages import MAX_REASON, ErrorCode, ErrorReply, encode

V = TypeVar("V")


class BusError(Exception):
    """Base of the bus's typed errors."""


class RequestTimeout(BusError):
    def __init__(self, text: str, request_id: str | None = None) -> None:
        super().__init__(text)
        self.request_id = request_id  # retry with it: the server answers a repeat only once


class NoResponder(BusError):
    pass


class RemoteError(BusError):
    def __init__(self, key: str, code: str, reason: str) -> None:
        super().__init__(f"{key}: {code}: {reason}")
        self.key, self.code, self.reason = key, code, reason


class HandlerError(Exception):
    """Raised by a handler for a transient refusal; its ``code`` goes into the error reply
    (not remembered for the request id, so a retry may succeed)."""

    code: ErrorCode = "internal"


class Unavailable(HandlerError):
    """A dependency of the handler is missing (answered at once instead of waiting)."""

    code: ErrorCode = "unavailable"


class Expired(HandlerError):
    """The request's deadline passed before the work could be committed."""

    code: ErrorCode = "expired"


_DEADLINE: contextvars.ContextVar[float | None] = contextvars.ContextVar("deadline", default=None)

_REQUEST_ID: contextvars.ContextVar[str | None] = contextvars.ContextVar(
    "request_id", default=None
)


def current_request_id() -> str | None:
    """Inside a handler: the id the request carries (None outside a handler or without one).
    A durable server keeps it with its committed answer, so a retry that reaches it after a
    restart gets that answer instead of the work done twice (`common.durable`)."""
    return _REQUEST_ID.get()


def check_deadline(what: str) -> None:
    """Inside a handler: raise `Expired` if the request's deadline has passed (call it just
    before committing a state change, so late work is dropped instead of applied late)."""
    deadline = _DEADLINE.get()
    if deadline is not None and time.time() > deadline:
        raise Expired(f"{what}: {time.time() - deadline:.2f} s past the request's deadline")


@contextlib.contextmanager
def handling(request_id: str | None, deadline: float | None) -> Iterator[None]:
    """Within: `current_request_id` and `check_deadline` see the request being handled (the
    bus wraps each handler call in it)."""
    deadline_token = _DEADLINE.set(deadline)
    id_token = _REQUEST_ID.set(request_id)
    try:
        yield
    finally:
        _DEADLINE.reset(deadline_token)
        _REQUEST_ID.reset(id_token)


def new_request_id() -> str:
    return secrets.token_hex(8)


#: A readiness probe's payload: not msgpack of any message (0xc1 is msgpack's never-used
#: byte), so every server's intake answers it with a decode error before any work.
PROBE_PAYLOAD = b"\xc1readiness-probe"


@dataclass(frozen=True)
class RequestMeta:
    """What travels in a query's attachment: the request id and its deadline (wall clock,
    seconds since the epoch; hosts of one deployment keep their clocks in sync)."""

    request_id: str | None = None
    deadline: float | None = None

    def pack(self) -> bytes:
        return msgpack.packb({"id": self.request_id, "deadline": self.deadline})

    @classmethod
    def unpack(cls, data: bytes | None) -> RequestMeta:
        """None (a client of another kind, e.g. the zenoh CLI) means no id and no deadline."""
        if data is None:
            return cls()
        if len(data) > MAX_ATTACHMENT:
            raise DecodeError(f"attachment of {len(data)} bytes (at most {MAX_ATTACHMENT})")
        try:
            obj = msgpack.unpackb(data, raw=False)
        except Exception as exc:
            raise DecodeError("attachment is not request metadata") from exc
        if not isinstance(obj, dict):
            raise DecodeError("attachment is not request metadata")
        rid, deadline = obj.get("id"), obj.get("deadline")
        if rid is not None and (not isinstance(rid, str) or not 0 < len(rid) <= 64):
            raise DecodeError("request id must be a string of 1 to 64 characters")
        if deadline is not None and (
            isinstance(deadline, bool)
            or not isinstance(deadline, int | float)
            or not math.isfinite(deadline)
        ):
            raise DecodeError("deadline must be a finite number")
        return cls(rid, None if deadline is None else float(deadline))

    def expired(self) -> bool:
        return self.deadline is not None and time.time() > self.deadline

    def late_s(self) -> float:
        return 0.0 if self.deadline is None else time.time() - self.deadline


#: Largest request attachment accepted [bytes] (an id and a deadline need ~40).
MAX_ATTACHMENT = 256


class ReplyCache(Generic[V]):
    """The answers to the last ``size`` request ids (idempotent retries): the bus keeps one per
    served key in memory, the map server rebuilds one from its journal (`AnswerWindow`)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: collections.OrderedDict[str, V] = collections.OrderedDict()

    def get(self, request_id: str | None) -> V | None:
        if request_id is None or request_id not in self._items:
            return None
        self._items.move_to_end(request_id)
        return self._items[request_id]

    def put(self, request_id: str | None, answer: V) -> None:
        if request_id is None or self.size <= 0:
            return
        self._items[request_id] = answer
        self._items.move_to_end(request_id)
        while len(self._items) > self.size:
            self._items.popitem(last=False)

    def __len__(self) -> int:
        return len(self._items)

def error_payload(code: ErrorCode, reason: str) -> bytes:
    """An error reply's payload: `ErrorReply` with the reason cut to `MAX_REASON`."""
    return encode(ErrorReply(code=code, reason=safe_text(reason, MAX_REASON)))

