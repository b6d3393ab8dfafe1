"""The base of every contract (`Message`), the schema registry, the envelope's encode and
decode, and the messages every service uses: error replies, acks, heartbeats.

`Message.__init_subclass__` registers each contract under its class name in `REGISTRY`, the
table `decode` looks a payload's schema up in; a name defined twice is refused.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal, TypeVar, overload

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from common.codec import DecodeError, pack_envelope, safe_text, unpack_envelope
from common.messages.fields import Count, Duration, Flag, Name, Text


class Message(BaseModel):
    """Base of every contract: strict fields, arrays allowed, schema name + version."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True, frozen=False)

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    #: Largest encoded payload [bytes] a receiver accepts before decoding (the bus refuses a
    #: bigger one with ``too_large`` at constant cost); sized from the fields' own bounds.
    MAX_BYTES: ClassVar[int] = 64 * 1024

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.SCHEMA = cls.__name__
        if cls.SCHEMA in REGISTRY:
            raise TypeError(f"duplicate message schema {cls.SCHEMA}")
        REGISTRY[cls.SCHEMA] = cls


REGISTRY: dict[str, type[Message]] = {}

M = TypeVar("M", bound=Message)


def encode(msg: Message) -> bytes:
    """Model -> msgpack envelope bytes."""
    return pack_envelope(msg.SCHEMA, msg.VERSION, msg.model_dump(mode="python"))


@overload
def decode(data: bytes, expected: type[M]) -> M: ...
@overload
def decode(data: bytes, expected: None = None) -> Message: ...
def decode(data: bytes, expected: type[M] | None = None) -> M | Message:
    """Bytes -> validated model. With ``expected`` the schema must match it exactly."""
    schema, version, body = unpack_envelope(data)
    cls = REGISTRY.get(schema)
    if cls is None:
        raise DecodeError(f"unknown schema {safe_text(schema, 80)}")
    if expected is not None and cls is not expected:
        raise DecodeError(f"expected schema {expected.SCHEMA!r}, got {safe_text(schema, 80)}")
    if version != cls.VERSION:
        raise DecodeError(f"schema {schema!r}: wrong version {version}, expected {cls.VERSION}")
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        errors = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '<root>'}: {e['msg']}" for e in exc.errors()
        )
        raise DecodeError(f"{schema} v{version} invalid: {errors}") from exc


def describe(data: bytes) -> dict[str, Any]:
    """Best-effort readable form of a payload for taps: envelope fields, arrays summarised."""
    from common.codec import to_jsonable

    schema, version, body = unpack_envelope(data)
    return {"schema": schema, "v": version, "body": to_jsonable(body)}


# ---------------------------------------------------------------------------------------------
# Generic replies and the heartbeat


ErrorCode = Literal[
    "invalid", "decode", "internal", "unavailable", "timeout", "too_large", "expired"
]
#: Longest error reason sent back [characters].
MAX_REASON = 500


class ErrorReply(Message):
    """Body of every error reply: a machine code and a sentence for the operator.

    Codes: ``too_large`` (payload over the key's limit, refused before decoding), ``decode``
    (not a valid message of the expected schema), ``invalid`` (valid message, refused by the
    service), ``expired`` (its deadline passed first), ``unavailable`` (a dependency is
    missing, try again), ``internal`` (a bug), ``timeout``.
    """

    code: ErrorCode
    reason: str = Field(max_length=MAX_REASON)


class Empty(Message):
    """A request that carries no arguments."""


class Ack(Message):
    ok: Flag = True
    detail: Text = ""


class Heartbeat(Message):
    """A service's event loop is alive (published from the loop every ``heartbeat_s``; the
    launcher kills and restarts a service whose heartbeats stop while its process lives)."""

    VERSION: ClassVar[int] = 2  # v2: alarm

    service: Name
    seq: Count
    loop_lag_ms: Duration = Field(description="how late the loop woke for this beat [ms]")
    uptime_s: Duration = Field(description="wall time since the service went active [s]")
    alarm: str = Field(
        "",
        max_length=MAX_REASON,
        description="the service's last alarm, e.g. a run of refused clock ticks and its cause "
        "(common/clock_guard.py); empty if none",
    )
