"""Fuzz cases and their bytes (pure): what is sent, and what the contract says about it.

A `Case` is a recipe, not bytes: arrays are `ArrayRecipe`s built when the case is sent, so
ten thousand cases of megabyte images cost nothing until each is sent. `Case.payload` packs
it (`common.codec.pack`), `Case.attachment` gives its request metadata, and `verdict` asks
the contract itself (`common.messages.decode`, `common.requests.RequestMeta`) what the answer
must be: ``too_large`` over the port's limit, ``decode`` for a malformed payload or
attachment, ``expired`` past its deadline, else the handler decides (``ok``, ``invalid`` or
``unavailable``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import msgpack
import numpy as np

from common.codec import DecodeError, pack
from common.messages import Message, decode
from common.requests import RequestMeta, new_request_id

#: Codes a contract-valid request may get: the handler decides.
HANDLER_CODES = frozenset({"ok", "invalid", "unavailable"})


@dataclass(frozen=True)
class ArrayRecipe:
    """An ndarray to build at send time: ``fill`` says how, ``seed`` makes it reproducible.

    Fills: ``uniform`` in [lo, hi]; ``rotation`` (a random proper rotation); ``constant``
    (every element ``value``); ``special`` (uniform with one element set to ``value``, e.g.
    NaN); ``scaled`` (uniform [0, 1] times ``value``, e.g. 1e300 or 1e-300); ``columns``
    (uniform per last-axis column in ``columns``).
    """

    dtype: str
    shape: tuple[int, ...]
    fill: str = "uniform"
    lo: float = 0.0
    hi: float = 1.0
    value: float = 0.0
    seed: int = 0
    columns: tuple[tuple[float, float], ...] = ()  # ``columns``: (lo, hi) per last-axis column

    @property
    def size(self) -> int:
        return math.prod(self.shape)

    def build(self) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        dtype = np.dtype(self.dtype)
        if self.fill == "rotation":
            q, r = np.linalg.qr(rng.normal(size=(3, 3)))
            q = q * np.sign(np.diag(r))
            if np.linalg.det(q) < 0:
                q[:, 0] = -q[:, 0]
            return q.astype(dtype).reshape(self.shape)
        if self.fill == "constant":
            return np.full(self.shape, self.value, dtype=dtype)
        if dtype.kind == "b":
            return rng.integers(0, 2, size=self.shape).astype(bool)
        if dtype.kind in "iu":
            info = np.iinfo(dtype)
            lo, hi = max(info.min, math.ceil(self.lo)), min(info.max, math.floor(self.hi))
            return rng.integers(lo, max(lo, hi), size=self.shape, dtype=dtype, endpoint=True)
        if dtype.kind == "c":
            return (rng.uniform(self.lo, self.hi, self.shape) * (1 + 1j)).astype(dtype)
        if dtype.kind != "f":  # strings, voids, dates: bytes as they come
            return np.frombuffer(rng.bytes(self.size * dtype.itemsize), dtype=dtype).reshape(
                self.shape
            ).copy()
        if self.fill == "columns":
            lows = np.array([c[0] for c in self.columns])
            highs = np.array([c[1] for c in self.columns])
            return (lows + rng.uniform(0.0, 1.0, self.shape) * (highs - lows)).astype(dtype)
        if self.fill == "scaled":  # as large (or small) as the dtype holds finitely
            scale = min(self.value, float(np.finfo(dtype).max) / 2.0)
            return (rng.uniform(0.0, 1.0, self.shape) * scale).astype(dtype)
        with np.errstate(over="ignore"):
            a = rng.uniform(self.lo, self.hi, self.shape).astype(dtype)
        if self.fill == "special" and a.size:
            a.flat[int(rng.integers(0, a.size))] = self.value
        return a


def materialize(obj: Any) -> Any:
    """``obj`` with every `ArrayRecipe` built (for packing)."""
    if isinstance(obj, ArrayRecipe):
        return obj.build()
    if isinstance(obj, dict):
        return {k: materialize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [materialize(v) for v in obj]
    return obj


def envelope(schema: Any, version: Any, body: Any) -> dict[str, Any]:
    return {"schema": schema, "v": version, "body": body}


@dataclass(frozen=True)
class Attachment:
    """Request metadata: ``normal`` (fresh id, deadline now + timeout), ``none`` (no
    attachment, as from a zenoh CLI), ``late`` (deadline ``late_s`` ago), ``meta`` (this dict,
    msgpack-packed) or ``raw`` (these bytes)."""

    kind: str = "normal"
    meta: dict[str, Any] | None = None
    raw: bytes | None = None
    late_s: float = 1.0

    def build(self, request_id: str, timeout_s: float) -> bytes | None:
        if self.kind == "none":
            return None
        if self.kind == "late":
            return RequestMeta(request_id, time.time() - self.late_s).pack()
        if self.kind == "meta":
            return msgpack.packb(self.meta)
        if self.kind == "raw":
            return self.raw
        return RequestMeta(request_id, time.time() + timeout_s).pack()


@dataclass(frozen=True)
class Case:
    """One fuzz input for one port.

    ``wire`` is the object packed as the payload (an envelope, or anything), ``raw`` bytes
    sent as they are, ``pad_to`` makes the payload exactly that long (oversized cases);
    ``then`` is a second case sent with the same request id (a replay).
    """

    category: str
    detail: str
    wire: Any = None
    raw: bytes | None = None
    pad_to: int | None = None
    attachment: Attachment = field(default_factory=Attachment)
    then: Case | None = None
    schema: str | None = None  # the message type the body was drawn for

    def payload(self) -> bytes:
        if self.pad_to is not None:
            return _raw_to(self.raw, self.pad_to) if self.raw is not None else _padded(
                self.wire, self.pad_to
            )
        return self.raw if self.raw is not None else pack(materialize(self.wire))

    def with_wire(self, wire: Any) -> Case:
        return replace(self, wire=wire)


def _raw_to(data: bytes, size: int) -> bytes:
    return (data * (size // max(1, len(data)) + 1))[:size] if data else b"\x00" * size


def _padded(wire: Any, size: int) -> bytes:
    """The envelope ``wire`` with a ``pad`` bytes field in its body, exactly ``size`` bytes
    long (a well-formed message that is only too big)."""
    base = materialize(wire)
    body = dict(base.get("body") or {}) if isinstance(base, dict) else {}
    outer = dict(base) if isinstance(base, dict) else envelope("Pad", 1, {})
    n = max(0, size - len(pack({**outer, "body": body})) - 8)
    for _ in range(4):  # the bin header grows with n: settle in a few steps
        data = pack({**outer, "body": {**body, "pad": b"\x00" * n}})
        if len(data) == size:
            return data
        n = max(0, n + size - len(data))
    return _raw_to(data, size)


@dataclass(frozen=True)
class Verdict:
    """What the contract says about one request: the codes it may get and why."""

    codes: frozenset[str]
    reason: str
    contract_valid: bool  # the payload decodes to one of the port's types
    message: Message | None = None


_UNREAD: Any = object()


def verdict(
    payload: bytes,
    attachment: bytes | None,
    types: tuple[type[Message], ...],
    limit: int,
    relay: bool = False,
    message: Message | None = _UNREAD,
) -> Verdict:
    """The answer the intake must give, checked cheapest first as the bus does.

    ``message``: the payload as `contract_message` read it, when the caller already has it.
    """
    if len(payload) > limit:
        return Verdict(frozenset({"too_large"}), f"{len(payload)} > {limit} bytes", False)
    if message is _UNREAD:
        message = contract_message(payload, types, relay)
    try:
        meta = RequestMeta.unpack(attachment)
    except DecodeError as exc:
        return Verdict(frozenset({"decode"}), f"attachment: {exc}", message is not None)
    if meta.expired():
        return Verdict(frozenset({"expired"}), "deadline passed", message is not None, message)
    if message is None:
        return Verdict(frozenset({"decode"}), "not a valid message for this port", False)
    return Verdict(HANDLER_CODES, "contract-valid", True, message)


def contract_message(
    payload: bytes, types: tuple[type[Message], ...], relay: bool = False
) -> Message | None:
    """The message ``payload`` is by the contract, if it is one of ``types`` (any registered
    message when ``relay``), else None."""
    try:
        msg = decode(payload)
    except DecodeError:
        return None
    if relay or isinstance(msg, types):
        return msg
    return None


def request_id() -> str:
    return new_request_id()
