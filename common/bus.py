"""asyncio façade over zenoh-python (the only module that imports zenoh).

zenoh-python 1.x has no asyncio API: its callbacks run on zenoh threads, must not block and must
not call zenoh. Here they only hand bytes to the event loop: subscriptions append to a deque and
wake the loop once per batch (measured on these machines: one hand-off per message caps at
~22k msg/s, batching reached ~205k msg/s); queries are handed over one by one and answered
from the loop.

- `Bus.publish` puts a message with congestion control BLOCK (nothing lost under load).
- `Bus.subscribe` returns an async iterator of ``(key, message)``; undecodable payloads are
  logged with the key and the reason and skipped.
- `Bus.serve` declares a queryable whose async handler returns a reply message. A payload that
  fails to decode, or a handler raising `ValueError`, gets an error reply (`ErrorReply`) naming
  the reason; any other exception is logged with its traceback and answered as "internal". The
  service never dies of a bad request and its state is whatever the handler left (handlers
  validate before they mutate).
- `Bus.request` sends a query and returns the decoded reply or raises `RequestTimeout`,
  `NoResponder` or `RemoteError` (with the remote code and reason). It takes the reply only
  from the session that holds the serving role's claim (`ClaimBook`, issue 28 item 4): a
  second session with the role's key is ignored and alarmed (`Bus.alarms`).

Sessions are always closed (`async with Bus(...)`), since an open session's threads keep the
interpreter from exiting.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import contextvars
import json
import logging
import math
import secrets
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar

import msgpack
import zenoh
from pydantic import BaseModel, Field, model_validator

from common.codec import DecodeError, safe_text
from common.keys import RoverKeys
from common.messages import MAX_REASON, ErrorCode, ErrorReply, Message, decode, encode
from common.security import (
    DEFAULT_ROVER,
    ROUTER_ROLE,
    Credentials,
    SecurityError,
    acl_config,
    claim_key,
    claims_of,
    credentials,
    identity_credentials,
    probe,
    serving_identity,
    tls_connect_config,
    tls_listen_config,
)

log = logging.getLogger("bus")

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)
V = TypeVar("V")

_zenoh_log_initialised = False


def _init_zenoh_log(directives: str = "error") -> None:
    """zenoh's log (to stdout) with ``directives`` unless RUST_LOG is set; once a process."""
    global _zenoh_log_initialised
    if not _zenoh_log_initialised:
        zenoh.init_log_from_env_or(directives)
        _zenoh_log_initialised = True


def init_zenoh_log(directives: str) -> None:
    """Initialise zenoh's log with ``directives`` (e.g. `common.audit.LOG_DIRECTIVES`) before
    the first session of the process opens; later calls change nothing."""
    _init_zenoh_log(directives)


class BusSecurity(BaseModel):
    """How a process proves who it is (docs/security.md)."""

    mode: Literal["mtls", "insecure"] = Field(
        "mtls",
        description="mtls: TLS with a client certificate per role, access control at the "
        "router (the default); insecure: plain tcp, no authentication (explicit opt-out)",
    )
    pki_dir: str = Field(
        "runs/pki", description="directory of the deployment's CA and role credentials"
    )
    role: str | None = Field(
        None, description="the role to authenticate as; default: the service's own name"
    )
    rover: str | None = Field(
        None,
        description="the rover of the identity (CN <role>.<rover>); default: the service's "
        "rover_id (r1 for tools)",
    )
    identity_dir: str | None = Field(
        None,
        description="this process's own identity directory (ca.pem, cert.pem, key.pem), as "
        "up.py passes it: the only credentials path the process gets; pki_dir is then unused",
    )


class BusConfig(BaseModel):
    """How a process joins the Zenoh network."""

    mode: Literal["client", "peer"] = Field("client", description="zenoh session mode")
    connect: list[str] = Field(
        default_factory=lambda: ["tls/127.0.0.1:7447"],
        description="router endpoints; several for redundancy or multi-host setups",
    )
    listen: list[str] = Field(
        default_factory=list, description="endpoints to listen on (peer mode only)"
    )
    lease_ms: int = Field(
        3000, gt=0, description="transport lease [ms]: how fast a frozen peer is dropped"
    )
    connect_timeout_ms: int = Field(
        -1, description="how long to wait for a router at start [ms]; -1 waits forever"
    )
    security: BusSecurity = Field(default_factory=BusSecurity)
    vouched: dict[str, str] = Field(
        default_factory=dict,
        max_length=256,
        description="service -> zenoh id of its session, as the launcher that started them "
        "knows it: a role that two sessions claim when this process first looks is trusted "
        "to the vouched one (`ClaimBook`)",
    )
    reply_window: int = Field(
        64,
        ge=0,
        le=4096,
        description="answers remembered per served key for repeated request ids [count]",
    )

    @model_validator(mode="after")
    def _endpoints_match_security(self) -> BusConfig:
        """mtls: only tls/ endpoints (a tcp/ one would be a silent downgrade). insecure (an
        explicit opt-out): a tls/ endpoint means the same host and port over tcp/."""
        if self.security.mode == "insecure":
            self.connect = [_as_tcp(e) for e in self.connect]
            self.listen = [_as_tcp(e) for e in self.listen]
        want = "tls/" if self.security.mode == "mtls" else "tcp/"
        for endpoint in [*self.connect, *self.listen]:
            if not endpoint.startswith(want):
                hint = (
                    "mutual TLS needs tls/ endpoints (or security.mode = insecure)"
                    if want == "tls/"
                    else "an insecure bus uses tcp/ endpoints"
                )
                raise ValueError(f"endpoint {endpoint!r}: {hint}")
        return self

    def credentials(self, role: str | None, rover: str | None = None) -> Credentials | None:
        """The credentials of the role on the rover (None when insecure): the identity
        directory if one is given, else the PKI's; `SecurityError` if they are missing."""
        if self.security.mode == "insecure":
            return None
        if self.security.identity_dir:
            return identity_credentials(self.security.identity_dir)
        who = self.security.role or role
        if not who:
            raise SecurityError("mutual TLS: no role to authenticate as (security.role)")
        where = self.security.rover or rover or DEFAULT_ROVER
        return credentials(self.security.pki_dir, who, where)

    def zenoh_config(self, cred: Credentials | None = None) -> zenoh.Config:
        conf: dict[str, Any] = {
            "mode": self.mode,
            "connect": {"endpoints": self.connect, "timeout_ms": self.connect_timeout_ms},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tx": {"lease": self.lease_ms}}},
            "queries_default_timeout": ROUTER_QUERY_TIMEOUT_MS,  # each request sets its own
        }
        if cred is not None:
            conf["transport"]["link"]["tls"] = tls_connect_config(cred)
        if self.mode == "peer":
            default = "tls/127.0.0.1:0" if cred is not None else "tcp/127.0.0.1:0"
            conf["listen"] = {"endpoints": self.listen or [default]}
        return zenoh.Config.from_json5(json.dumps(conf))


def _as_tcp(endpoint: str) -> str:
    return "tcp/" + endpoint.removeprefix("tls/") if endpoint.startswith("tls/") else endpoint


async def wait_for_router(config: BusConfig, cred: Credentials) -> None:
    """Return once a router accepts ``cred`` on one of the endpoints; raise `SecurityError` if
    one refuses it, `TimeoutError` after ``connect_timeout_ms`` with nothing listening."""
    deadline = (
        None
        if config.connect_timeout_ms < 0
        else time.monotonic() + config.connect_timeout_ms / 1000.0
    )
    delay = 0.05
    while True:
        for endpoint in config.connect:
            if await asyncio.to_thread(probe, endpoint, cred):
                return
        if deadline is not None and time.monotonic() > deadline:
            raise TimeoutError(f"no router listening at {', '.join(config.connect)}")
        await asyncio.sleep(delay)
        delay = min(2 * delay, 0.5)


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
#: A query that zenoh ends with no reply after this fraction of its timeout timed out (zenoh's
#: timer fired); earlier, nobody serves the key.
NO_REPLY_AS_TIMEOUT = 0.9


#: `Bus.request`'s default holder: the service of the wiring table that serves the key.
AUTO = "auto"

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


def reply_handler(
    on_reply: Callable[[Any], None], on_drop: Callable[[], None]
) -> zenoh.handlers.Callback:
    """The handler of a query's replies, run on the zenoh thread that receives them.

    zenoh-python's default (``indirect=True``) starts a new Python thread for every query to
    run the callbacks in, which cost more than the rest of a 1 KB request's round trip
    (``python -m deploy.bench bus``: docs/results/bench/bus.json). These callbacks only copy
    the payload and hand off to the loop, and every zenoh call that can block releases the
    GIL, so running them directly is safe; a process holding the GIL in C code (a render, an
    NLP) delays its own replies either way. Subscriptions and queryables keep the default:
    one long-lived thread each, whose queue absorbs bursts (measured no faster direct).
    """
    return zenoh.handlers.Callback(on_reply, on_drop, indirect=False)


def _error(code: ErrorCode, reason: str) -> bytes:
    return encode(ErrorReply(code=code, reason=safe_text(reason, MAX_REASON)))


class _Inbox:
    """Thread -> loop hand-off: zenoh threads append, the loop drains in batches."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._items: collections.deque[Any] = collections.deque()
        self._event = asyncio.Event()
        self._armed = False
        self.closed = False

    def put(self, item: Any) -> None:  # zenoh thread
        self._items.append(item)
        if not self._armed:
            self._armed = True
            try:
                self._loop.call_soon_threadsafe(self._event.set)
            except RuntimeError:  # loop already closed during shutdown
                pass

    def close(self) -> None:
        self.closed = True
        self._event.set()

    async def batches(self) -> AsyncIterator[collections.deque[Any]]:
        while not self.closed:
            if self._items:
                yield self._items
                continue
            self._armed = False
            if self._items:
                continue
            await self._event.wait()
            self._event.clear()


class Subscription(AsyncIterator[tuple[str, M]]):
    """Async iterator over ``(key, message)``; close it (or the bus) to end the iteration."""

    def __init__(
        self, bus: Bus, key: str, msg_type: type[M] | None, max_bytes: int | None = None
    ) -> None:
        self.key = key
        self._type = msg_type
        assert bus.loop is not None and bus.session is not None, "the bus is not open"
        self._inbox = _Inbox(bus.loop)
        self.max_bytes = max_bytes
        self.dropped_too_large = 0

        def on_sample(sample: Any) -> None:  # zenoh thread: size check before any copy
            if max_bytes is not None and len(sample.payload) > max_bytes:
                self.dropped_too_large += 1
                return
            self._inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

        self._sub = bus.session.declare_subscriber(key, on_sample)
        self._gen = self._iterate()
        bus._closables.append(self)

    async def _iterate(self) -> AsyncIterator[tuple[str, M]]:
        async for batch in self._inbox.batches():
            while batch:
                key, payload = batch.popleft()
                try:
                    msg = decode(payload, self._type)
                except DecodeError as exc:
                    log.error("dropped message on %s: %s", key, safe_text(str(exc)))
                    continue
                yield key, msg  # type: ignore[misc]

    def __aiter__(self) -> Subscription[M]:
        return self

    async def __anext__(self) -> tuple[str, M]:
        return await self._gen.__anext__()

    def close(self) -> None:
        if not self._inbox.closed:
            self._inbox.close()
            try:
                self._sub.undeclare()
            except Exception:  # session already closed
                pass


Handler = Callable[[Any], Awaitable[Message]]


class Bus:
    """One zenoh session per process, driven from one asyncio loop."""

    def __init__(
        self, config: BusConfig | None = None, role: str | None = None, rover: str | None = None
    ) -> None:
        self.config = config or BusConfig()
        self.role = self.config.security.role or role
        self.rover = rover
        self.zid = ""  # this session's zenoh id, once open
        #: what this session saw of another session in a role's place (a rival claim, a
        #: reply from a session that holds no claim): ``what -> text``, for the heartbeat
        self.alarms: dict[str, str] = {}
        self._books: dict[str, ClaimBook] = {}
        self._claimed: set[str] = set()
        self._foreign: dict[str, set[str]] = {}  # holder -> sessions whose replies were ignored
        self.session: zenoh.Session | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._publishers: dict[str, Any] = {}
        self._closables: list[Any] = []
        self._tokens: list[Any] = []
        self._tasks: set[asyncio.Task[Any]] = set()

    # lifecycle -------------------------------------------------------------------------
    async def open(self) -> Bus:
        _init_zenoh_log()
        self.loop = asyncio.get_running_loop()
        cred = self.config.credentials(self.role, self.rover)  # SecurityError: no fallback
        if cred is not None:
            await wait_for_router(self.config, cred)
        conf = self.config.zenoh_config(cred)
        self.session = await asyncio.to_thread(zenoh.open, conf)
        self.zid = str(self.session.zid())
        log.info("session %s as %s", self.zid, cred.role if cred is not None else "(insecure)")
        return self

    async def close(self) -> None:
        for task in list(self._tasks):
            task.cancel()
        for c in self._closables:
            c.close()
        for tok in self._tokens:
            with contextlib.suppress(Exception):
                tok.undeclare()
        self._tokens.clear()
        self._closables.clear()
        self._books.clear()
        self._claimed.clear()
        if self.session is not None and not self.session.is_closed():
            self.session.close()
        self.session = None

    async def __aenter__(self) -> Bus:
        return await self.open()

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    # pub/sub ---------------------------------------------------------------------------
    def publish(self, key: str, msg: Message) -> None:
        """Publish reliably (congestion control BLOCK)."""
        self.publish_raw(key, encode(msg))

    def declare_publisher(self, key: str) -> None:
        """Declare the publisher of ``key`` now (a service does so for its ports before it
        raises its token, so matching subscriptions are known before its first message)."""
        if key not in self._publishers:
            assert self.session is not None, "the bus is not open"
            self._publishers[key] = self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK
            )

    async def wait_matching(self, key: str, timeout: float = 5.0) -> bool:
        """Until a subscriber of ``key`` is known to this session's publisher (zenoh's matching
        status): a route exists, so what is published next reaches it. False on timeout.
        Under the access rules a role learns only of subscriptions it may publish to."""
        self.declare_publisher(key)
        return await _poll(lambda: self._publishers[key].matching_status.matching, timeout)

    async def wait_queryable(self, key: str, timeout: float = 5.0) -> bool:
        """Until a queryable of ``key`` is known to this session (a querier's matching
        status); False on timeout."""
        assert self.session is not None, "the bus is not open"
        querier = self.session.declare_querier(key)
        try:
            # zenoh's stub types matching_status as bool; it is a MatchingStatus
            return await _poll(
                lambda: querier.matching_status.matching,  # type: ignore[attr-defined]
                timeout,
            )
        finally:
            querier.undeclare()

    async def probe(self, key: str, timeout: float = 5.0, period: float = 0.2) -> bool:
        """Until a query on ``key`` reaches its queryable and a reply (any: the probe is not a
        message, so a server answers it with its ``decode`` error and changes nothing) comes
        back; False on timeout. Stronger than `wait_queryable`: the route is proven by use,
        not by a matching status that can be stale right after a server restarts."""
        assert self.session is not None, "the bus is not open"
        loop = asyncio.get_running_loop()
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            fut: asyncio.Future[bool] = loop.create_future()
            got: list[bool] = []

            def on_reply(_reply: Any, got: list[bool] = got) -> None:  # zenoh thread
                got.append(True)

            def on_drop(fut: asyncio.Future[bool] = fut, got: list[bool] = got) -> None:
                def resolve() -> None:
                    if not fut.done():
                        fut.set_result(bool(got))

                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(resolve)

            wait = min(2.0, max(0.1, left))
            meta = RequestMeta(new_request_id(), time.time() + wait)
            self.session.get(
                key,
                reply_handler(on_reply, on_drop),
                payload=PROBE_PAYLOAD,
                attachment=meta.pack(),
                timeout=wait,
                target=zenoh.QueryTarget.BEST_MATCHING,
            )
            try:
                if await asyncio.wait_for(fut, wait + 1.0):
                    return True
            except TimeoutError:
                pass
            await asyncio.sleep(period)

    def publish_raw(self, key: str, payload: bytes) -> None:
        self.declare_publisher(key)
        self._publishers[key].put(payload)

    def subscribe(
        self, key: str, msg_type: type[M] | None = None, max_bytes: int | None = None
    ) -> Subscription[M]:
        """Messages on ``key``; payloads over ``max_bytes`` are dropped before decoding."""
        return Subscription(self, key, msg_type, max_bytes)

    # queries ---------------------------------------------------------------------------
    def serve(
        self,
        key: str,
        handler: Callable[[M], Awaitable[Message]],
        request_type: type[M] | tuple[type[Message], ...],
        max_bytes: int | None = None,
    ) -> None:
        """Declare a queryable; queries on it are handled one at a time, in arrival order.

        Intake, cheapest check first (docs/architecture.md, "Requests"): a payload over
        ``max_bytes`` is answered ``too_large`` on the zenoh thread, before it is copied or
        queued; on the loop, a request past its deadline is answered ``expired``, a repeated
        request id gets the first answer again, then the payload is decoded and validated
        (``decode``), and only then does the handler run.
        """
        assert self.loop is not None and self.session is not None, "the bus is not open"
        served = serving_identity(key)
        if served is not None:  # serving a service's key is holding its role: claim it
            self.declare_claim(_alive_key(*served))
        inbox = _Inbox(self.loop)
        limit = max_bytes

        def on_query(query: Any) -> None:  # zenoh thread: constant cost for an oversized one
            size = len(query.payload) if query.payload is not None else 0
            if limit is not None and size > limit:
                try:
                    query.reply_err(
                        _error("too_large", f"payload of {size} bytes, this key takes {limit}")
                    )
                finally:
                    query.drop()
                return
            inbox.put(query)

        queryable = self.session.declare_queryable(key, on_query)

        class _Closer:
            def close(self_inner) -> None:
                inbox.close()
                with contextlib.suppress(Exception):
                    queryable.undeclare()

        self._closables.append(_Closer())
        types = request_type if isinstance(request_type, tuple) else (request_type,)
        cache: ReplyCache[tuple[bool, bytes]] = ReplyCache(self.config.reply_window)
        self._spawn(self._serve_loop(key, inbox, handler, types, cache))

    async def _serve_loop(
        self,
        key: str,
        inbox: _Inbox,
        handler: Callable[[Any], Awaitable[Message]],
        types: tuple[type[Message], ...],
        cache: ReplyCache[tuple[bool, bytes]],
    ) -> None:
        async for batch in inbox.batches():
            while batch:
                query = batch.popleft()
                await self._answer(query, handler, types, cache)

    async def _answer(
        self,
        query: Any,
        handler: Callable[[Any], Awaitable[Message]],
        types: tuple[type[Message], ...],
        cache: ReplyCache[tuple[bool, bytes]],
    ) -> None:
        qkey = str(query.key_expr)
        try:
            try:
                meta = RequestMeta.unpack(
                    query.attachment.to_bytes() if query.attachment is not None else None
                )
            except DecodeError as exc:
                query.reply_err(_error("decode", str(exc)))
                return
            if meta.expired():
                log.warning("expired request on %s (%.2f s late)", qkey, meta.late_s())
                query.reply_err(_error("expired", f"{meta.late_s():.2f} s past its deadline"))
                return
            seen = cache.get(meta.request_id)
            if seen is not None:  # a retry: the first answer again, nothing is redone
                ok, payload = seen
                if ok:
                    query.reply(qkey, payload)
                else:
                    query.reply_err(payload)
                return
            raw = query.payload.to_bytes() if query.payload is not None else b""
            if raw == PROBE_PAYLOAD:  # expected traffic (`Bus.probe`): answered, not logged
                query.reply_err(_error("decode", "readiness probe: not a message"))
                return
            try:
                request = decode(raw)
                if not isinstance(request, types):
                    names = ", ".join(t.SCHEMA for t in types)
                    raise DecodeError(f"expected schema {names}, got {request.SCHEMA}")
            except DecodeError as exc:
                log.warning("rejected request on %s: %s", qkey, safe_text(str(exc)))
                answer = _error("decode", str(exc))
                cache.put(meta.request_id, (False, answer))
                query.reply_err(answer)
                return
            token = _DEADLINE.set(meta.deadline)
            id_token = _REQUEST_ID.set(meta.request_id)
            try:
                reply = await handler(request)
            except HandlerError as exc:  # transient (expired, unavailable): not remembered
                log.warning("%s on %s: %s", exc.code, qkey, safe_text(str(exc)))
                query.reply_err(_error(exc.code, str(exc)))
                return
            except ValueError as exc:
                log.warning("invalid request on %s: %s", qkey, safe_text(str(exc)))
                answer = _error("invalid", str(exc))
                cache.put(meta.request_id, (False, answer))
                query.reply_err(answer)
                return
            except asyncio.CancelledError:
                query.reply_err(_error("unavailable", "shutting down"))
                raise
            except Exception as exc:
                log.exception("handler for %s failed", qkey)
                query.reply_err(_error("internal", f"{type(exc).__name__}: {exc}"))
                return
            finally:
                _DEADLINE.reset(token)
                _REQUEST_ID.reset(id_token)
            payload = encode(reply)
            cache.put(meta.request_id, (True, payload))
            query.reply(qkey, payload)
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("could not answer query on %s", qkey)
        finally:
            query.drop()

    async def request(
        self,
        key: str,
        msg: Message,
        reply_type: type[R],
        timeout: float = 10.0,
        request_id: str | None = None,
        holder: str | None = AUTO,
    ) -> R:
        """Query ``key`` and return the reply of the session that holds the service's claim.

        The request carries an id (``request_id``, or a fresh one) and its deadline (now +
        ``timeout``, wall clock): a server answers a repeated id with its first answer and
        drops work whose deadline has passed, so a retry after a timeout is safe only with
        the same id (`RequestTimeout.request_id`).

        ``holder`` is the liveliness key of the role whose replies count (default: the
        service of the wiring table serving ``key``; None: the first reply of anyone, for
        keys no service of the table serves). Every queryable gets the query; a reply counts
        only if zenoh says it comes from the session this bus trusts for the role
        (`ClaimBook.trusted`): a second session holding the role's key is ignored and
        reported in `alarms` (issue 28, item 4). The first request to a role also waits for
        the first look at its claims (`ClaimBook.ready`, 0.3 s to 2.3 s) before it is sent;
        ``timeout`` runs from the sending.
        """
        if holder == AUTO:
            served = serving_identity(key)
            holder = None if served is None else _alive_key(*served)
        trusted: str | None = None
        if holder is not None:
            book = await self.claims(holder)
            trusted = await book.wait_trusted(holder, min(1.0, timeout))
            if trusted is None:
                role = holder.rsplit("/", 1)[-1]
                live = book.live.get(holder, {})
                why = (f"{len(live)} sessions claim it, none trusted ({', '.join(live)})"
                       if live else "no session claims it")
                raise NoResponder(f"{key}: no trusted {role} ({why})")
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[list[Any]] = loop.create_future()
        replies: list[Any] = []
        foreign: list[str] = []
        meta = RequestMeta(request_id or new_request_id(), time.time() + timeout)

        def resolve(found: list[Any]) -> None:
            if not fut.done():
                fut.set_result(found)

        def on_reply(reply: Any) -> None:  # zenoh thread
            got = (("ok", reply.ok.payload.to_bytes()) if reply.ok is not None
                   else ("err", reply.err.payload.to_bytes()))
            if trusted is None:
                replies.append(got)
                return
            source = reply.replier_id
            zid = str(source.zid) if source is not None else None
            if zid == trusted:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(resolve, [got])
            elif zid is None and got[0] == "err":
                replies.append(got)  # zenoh's own (a timeout): no session's answer
            else:
                foreign.append(zid or "?")

        def on_drop() -> None:  # zenoh thread
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(resolve, list(replies))

        assert self.session is not None, "the bus is not open"
        sent = time.monotonic()
        self.session.get(
            key,
            reply_handler(on_reply, on_drop),
            payload=encode(msg),
            attachment=meta.pack(),
            timeout=timeout,
            target=zenoh.QueryTarget.BEST_MATCHING if trusted is None else zenoh.QueryTarget.ALL,
            consolidation=None if trusted is None else zenoh.ConsolidationMode.NONE,
        )
        def timed_out() -> RequestTimeout:
            return RequestTimeout(f"{key}: no answer within {timeout:.1f} s", meta.request_id)

        try:
            results = await asyncio.wait_for(fut, timeout + 2.0)
        except TimeoutError as exc:
            raise timed_out() from exc
        finally:
            if foreign and holder is not None:
                self._foreign_replies(key, holder, trusted, foreign)
        if not results:
            # zenoh ends a query that nobody serves at once; one it ends at its timeout
            # usually carries a "Timeout" error reply, but not always (a query queued behind
            # a busy server got none in one CI run): that is a timeout, not a missing server
            if time.monotonic() - sent >= NO_REPLY_AS_TIMEOUT * timeout:
                raise timed_out()
            if foreign:
                raise NoResponder(f"{key}: no reply from the trusted session ({trusted}), only "
                                  f"from {', '.join(sorted(set(foreign)))}")
            raise NoResponder(f"{key}: no service answers this key")
        kind, payload = results[0]
        if kind == "err":
            try:
                err = decode(payload, ErrorReply)
            except DecodeError:
                text = payload.decode(errors="replace")
                if "timeout" in text.lower():
                    raise timed_out() from None
                raise RemoteError(key, "unknown", safe_text(text)) from None
            if err.code == "timeout":
                raise RequestTimeout(f"{key}: {err.reason}", meta.request_id)
            raise RemoteError(key, err.code, err.reason)
        try:
            return decode(payload, reply_type)
        except DecodeError as exc:
            raise RemoteError(key, "decode", f"bad reply: {exc}") from exc

    def _foreign_replies(
        self, key: str, holder: str, trusted: str | None, zids: list[str]
    ) -> None:
        """Replies from sessions that do not hold the role's claim were ignored: an error in
        the log and an alarm on this process's heartbeat, once per such session."""
        role = holder.rsplit("/", 1)[-1]
        seen = self._foreign.setdefault(holder, set())
        if set(zids) <= seen:
            return
        seen |= set(zids)
        text = (f"ignored replies to {role}'s keys ({key}) from session "
                f"{', '.join(sorted(seen))}, not the {role} this process trusts ({trusted}): "
                f"a second session holds {role}'s key")
        log.error("%s", text)
        self.alarms[f"replies:{holder}"] = text

    # claims ----------------------------------------------------------------------------
    async def claims(self, alive_key: str) -> ClaimBook:
        """The claims on the role of ``alive_key`` (`ClaimBook`, one per role and bus), its
        present state read before it returns."""
        book = self._books.get(alive_key)
        if book is None:
            book = ClaimBook(self, claims_of(alive_key), own=self.zid,
                             vouched=self.config.vouched)
            self._books[alive_key] = book
        await book.ready()
        return book

    def declare_claim(self, alive_key: str) -> None:
        """Hold this session's claim on the role of ``alive_key`` (once)."""
        if alive_key not in self._claimed:
            self._claimed.add(alive_key)
            self.declare_token(claim_key(alive_key, self.zid))

    async def claim(self, alive_key: str, wait_s: float = 0.0) -> list[str]:
        """Claim the role of ``alive_key`` for this session; returns the other sessions that
        still claimed it after waiting up to ``wait_s`` for them to go (a killed
        predecessor's session lingers until its lease ends). Those are alarmed at once, and
        any later one as it appears (`alarms`): two live sessions in one role are an
        impostor or a second copy."""
        book = await self.claims(alive_key)
        deadline = time.monotonic() + wait_s
        while book.others(alive_key) and time.monotonic() < deadline:
            await book.changed(deadline - time.monotonic())
        others = book.others(alive_key)
        book.watch_rivals(alive_key, self._rival)
        self.declare_claim(alive_key)
        if others:
            self._rival(alive_key, others)
        return others

    def _rival(self, alive_key: str, zids: list[str]) -> None:
        role = alive_key.rsplit("/", 1)[-1]
        what = f"claim:{alive_key}"
        text = (f"another session holds {role}'s identity: {', '.join(zids)} besides this "
                f"one ({self.zid}): an impostor with {role}'s key, or a second copy")
        if self.alarms.get(what) != text:
            log.error("%s", text)
            self.alarms[what] = text

    def alarm_text(self) -> str:
        """Every alarm of this session, one line (for the heartbeat)."""
        return "; ".join(self.alarms[k] for k in sorted(self.alarms))

    # liveliness ------------------------------------------------------------------------
    def declare_token(self, key: str) -> None:
        assert self.session is not None, "the bus is not open"
        self._tokens.append(self.session.liveliness().declare_token(key))

    async def alive(self, pattern: str, timeout: float = 2.0) -> list[str]:
        """Keys of the liveliness tokens currently matching ``pattern``."""
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        keys: list[str] = []

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                keys.append(str(reply.ok.key_expr))

        def on_drop() -> None:
            def resolve() -> None:
                if not fut.done():
                    fut.set_result(None)

            loop.call_soon_threadsafe(resolve)

        assert self.session is not None, "the bus is not open"
        self.session.liveliness().get(
            pattern, reply_handler(on_reply, on_drop), timeout=timeout
        )
        await asyncio.wait_for(fut, timeout + 2.0)
        return sorted(keys)

    def watch_alive(self, pattern: str) -> LivelinessWatch:
        """Async iterator of ``(key, alive)`` for tokens matching ``pattern`` (with history)."""
        return LivelinessWatch(self, pattern)

    async def wait_alive(self, keys: list[str], timeout: float) -> list[str]:
        """Wait until every key has a liveliness token; returns those still missing."""
        missing = set(keys)
        deadline = time.monotonic() + timeout
        watch = self.watch_alive(_common_pattern(keys))
        try:
            while missing:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                try:
                    key, up = await asyncio.wait_for(watch.__anext__(), left)
                except TimeoutError:
                    break
                if up:
                    missing.discard(key)
        finally:
            watch.close()
        return sorted(missing)

    # helpers ---------------------------------------------------------------------------
    def _spawn(self, coro: Awaitable[Any]) -> asyncio.Task[Any]:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("bus task failed", exc_info=task.exception())

    def admin_get(self, selector: str, timeout: float = 2.0) -> list[tuple[str, Any]]:
        """Blocking read of the zenoh admin space (``@/...``), JSON-decoded."""
        out = []
        assert self.session is not None, "the bus is not open"
        for reply in self.session.get(selector, timeout=timeout):
            if reply.ok is not None:
                out.append((str(reply.ok.key_expr), json.loads(reply.ok.payload.to_bytes())))
        return out


async def _poll(ready: Callable[[], bool], timeout: float, period: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while not ready():
        if time.monotonic() > deadline:
            return False
        await asyncio.sleep(period)
    return True


def _common_pattern(keys: list[str]) -> str:
    """One key expression matching every key: chunks that differ become ``*`` (keys of one
    depth, e.g. the liveliness tokens ``rover/<id>/alive/<service>``), else a common prefix
    and ``**``. Narrow on purpose: the access rules allow watching ``alive/*``, not more."""
    parts = [k.split("/") for k in keys]
    if parts and all(len(p) == len(parts[0]) for p in parts):
        return "/".join(c[0] if len(set(c)) == 1 else "*" for c in zip(*parts, strict=True))
    prefix = []
    for chunks in zip(*parts, strict=False):
        if len(set(chunks)) != 1:
            break
        prefix.append(chunks[0])
    return "/".join([*prefix, "**"]) if prefix else "**"


class LivelinessWatch(AsyncIterator[tuple[str, bool]]):
    def __init__(self, bus: Bus, pattern: str) -> None:
        assert bus.loop is not None and bus.session is not None, "the bus is not open"
        self._inbox = _Inbox(bus.loop)
        self._sub = bus.session.liveliness().declare_subscriber(
            pattern,
            lambda s: self._inbox.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        self._gen = self._iterate()
        bus._closables.append(self)

    async def _iterate(self) -> AsyncIterator[tuple[str, bool]]:
        async for batch in self._inbox.batches():
            while batch:
                yield batch.popleft()

    def __aiter__(self) -> LivelinessWatch:
        return self

    async def __anext__(self) -> tuple[str, bool]:
        return await self._gen.__anext__()

    def close(self) -> None:
        if not self._inbox.closed:
            self._inbox.close()
            with contextlib.suppress(Exception):
                self._sub.undeclare()


#: A claim book's first look waits until its subscription's history has been quiet this long
#: [s], at most `CLAIM_HISTORY_MAX_S` [s].
CLAIM_HISTORY_QUIET_S = 0.3
CLAIM_HISTORY_MAX_S = 2.0


def _alive_key(role: str, rover: str) -> str:
    return RoverKeys(rover).alive(role)


class ClaimBook:
    """The sessions that claim roles (`common.security.claim_key`), from liveliness.

    A caller trusts, per role, one session: the one the launcher vouched for (it started it
    and read its zid from its log), else the only claimant when it first looked, or the one
    that claimed while no trusted claim was left; a session that claims while a trusted
    one holds the role is a rival and is never trusted by this bus. Two untrusted claimants
    at once are trusted by nobody (refused, not guessed).
    """

    def __init__(
        self, bus: Bus, pattern: str, own: str = "", vouched: dict[str, str] | None = None
    ) -> None:
        assert bus.loop is not None and bus.session is not None, "the bus is not open"
        self._bus = bus
        self.pattern = pattern
        self.own = own
        self.vouched = dict(vouched or {})
        self.live: dict[str, dict[str, None]] = {}  # alive key -> claiming zids, in order
        self.trusted: dict[str, str] = {}
        self.rivals: dict[str, set[str]] = {}
        self._on_rival: dict[str, Callable[[str, list[str]], None]] = {}
        self._ready = asyncio.Event()
        self._changed = asyncio.Event()
        self._events = 0  # claims heard by the subscription
        self._looking: asyncio.Future[None] | None = None
        self._inbox = _Inbox(bus.loop)
        self._sub = bus.session.liveliness().declare_subscriber(
            pattern,
            lambda s: self._inbox.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        self._task = bus._spawn(self._follow())
        bus._closables.append(self)

    async def ready(self) -> None:
        """Until the present claims are known (a liveliness query, then the subscription's
        history); callers at once share one look and resume in the order they came, so
        requests queued behind the first look are sent in the order they were made."""
        if self._ready.is_set():
            return
        if self._looking is None:
            self._looking = self._bus._spawn(self._look())
        await asyncio.shield(self._looking)

    async def _look(self) -> None:
        try:
            present = await self._bus.alive(self.pattern, timeout=2.0)
        except TimeoutError:
            present = []
        if self._ready.is_set():
            return
        for key in present:
            self._add(key, initial=True)
        # right after a session opens, its liveliness query can miss tokens its subscription's
        # history then delivers (measured: 2 of 16 fresh sessions saw 0 or 1 of 2 claims), so
        # wait until that history is quiet before trusting anyone
        deadline = time.monotonic() + CLAIM_HISTORY_MAX_S
        while time.monotonic() < deadline:
            heard = self._events
            await self.changed(CLAIM_HISTORY_QUIET_S)
            if self._events == heard:
                break
        if not self._ready.is_set():
            for alive in self.live:
                self._settle(alive)
            self._ready.set()

    async def _follow(self) -> None:
        async for batch in self._inbox.batches():
            while batch:
                key, up = batch.popleft()
                self._events += 1
                if up:
                    self._add(key, initial=not self._ready.is_set())
                else:
                    alive, _, zid = key.rpartition("/")
                    self.live.get(alive, {}).pop(zid, None)
                    if self.trusted.get(alive) == zid:
                        del self.trusted[alive]
                if self._ready.is_set():
                    self._settle(key.rpartition("/")[0])
                self._changed.set()
                self._changed = asyncio.Event()

    def _add(self, key: str, initial: bool) -> None:
        alive, _, zid = key.rpartition("/")
        claims = self.live.setdefault(alive, {})
        if zid in claims:
            return
        claims[zid] = None
        held = self.trusted.get(alive)
        if not initial and held is not None and held != zid:
            self.rivals.setdefault(alive, set()).add(zid)
        callback = self._on_rival.get(alive)
        others = self.others(alive)
        if callback is not None and others:
            callback(alive, others)

    def _settle(self, alive: str) -> None:
        """When no trusted claimant is left: trust the session the launcher vouched for if it
        claims, else the one claimant that is no rival."""
        if alive in self.trusted:
            return
        live = self.live.get(alive, {})
        vouched = self.vouched.get(alive.rsplit("/", 1)[-1])
        if vouched is not None and vouched in live:
            self.trusted[alive] = vouched
            return
        fair = [z for z in live if z not in self.rivals.get(alive, set())]
        if len(fair) == 1:
            self.trusted[alive] = fair[0]

    def others(self, alive: str) -> list[str]:
        """Claimants of the role other than this bus's own session."""
        return [z for z in self.live.get(alive, {}) if z != self.own]

    def watch_rivals(self, alive: str, callback: Callable[[str, list[str]], None]) -> None:
        """Call ``callback(alive, others)`` whenever another session claims the role."""
        self._on_rival[alive] = callback

    async def changed(self, timeout: float) -> None:
        """Until the claims change, at most ``timeout`` [s]."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._changed.wait(), max(0.0, timeout))

    async def wait_trusted(self, alive: str, timeout: float) -> str | None:
        """The trusted claimant of the role, waiting up to ``timeout`` [s] for one."""
        deadline = time.monotonic() + timeout
        while alive not in self.trusted and time.monotonic() < deadline:
            await self.changed(deadline - time.monotonic())
        return self.trusted.get(alive)

    def close(self) -> None:
        if not self._inbox.closed:
            self._inbox.close()
            with contextlib.suppress(Exception):
                self._sub.undeclare()


#: How long the router lets a query run before it ends it [ms]: longer than any request's
#: own timeout (the executive's longest, a drive, is 120 s).
ROUTER_QUERY_TIMEOUT_MS = 600_000


class RouterSecurity(BaseModel):
    """The router's side of mutual TLS and the access rules it enforces."""

    pki_dir: str = "runs/pki"
    rover_ids: list[str] = Field(default_factory=lambda: ["r1"])
    identity_dir: str | None = Field(
        None, description="the router's own identity directory (up.py passes it); else pki_dir's"
    )


class RouterLimits(BaseModel):
    """What a connection may hold at the router before it is a session (issue 28, item 6).

    Set explicitly, not left to zenoh's defaults (`ZENOH_DEFAULT_LIMITS`). They do not stop a
    flood of connections that never finish TLS: zenoh 1.10's TLS listener sleeps 100 ms after
    every failed handshake (``TLS_ACCEPT_THROTTLE_TIME``, fixed when zenoh is built), so each
    such connection, idle until the handshake timeout or closed at once, stops new sessions
    for 100 ms; docs/security.md has the measurement (`python -m deploy.bench flood`).
    """

    tls_handshake_timeout_ms: int = Field(
        10_000,
        gt=0,
        description="time a new connection has to finish the TLS handshake [ms]; zenoh's "
        "value: a shorter one makes an idle connection fail (and cost its 100 ms) sooner",
    )
    accept_timeout_ms: int = Field(
        5000,
        gt=0,
        description="time a TLS link has to finish zenoh's session handshake [ms]: an honest "
        "client needs milliseconds, a silent authenticated one holds an accept_pending slot",
    )
    accept_pending: int = Field(
        100, gt=0, description="links in zenoh's session handshake at once (after TLS) [count]"
    )
    max_sessions: int = Field(
        256,
        gt=0,
        description="sessions the router holds at once [count]: a deployment has about 15 per "
        "rover (services, recorder, tools)",
    )

    def transport(self) -> dict[str, Any]:
        """``transport/unicast`` of the router's zenoh configuration."""
        return {
            "accept_timeout": self.accept_timeout_ms,
            "accept_pending": self.accept_pending,
            "max_sessions": self.max_sessions,
        }

    def endpoint(self, endpoint: str) -> str:
        """A tls/ listen endpoint with the TLS handshake timeout in its configuration part
        (zenoh reads it per endpoint, after ``#``); one that sets it itself is left alone."""
        if not endpoint.startswith("tls/") or "tls_handshake_timeout_ms" in endpoint:
            return endpoint
        sep = ";" if "#" in endpoint else "#"
        return f"{endpoint}{sep}tls_handshake_timeout_ms={self.tls_handshake_timeout_ms}"


#: zenoh 1.10's own values of `RouterLimits` (its DEFAULT_CONFIG and zenoh-link-tls).
ZENOH_DEFAULT_LIMITS = RouterLimits(
    tls_handshake_timeout_ms=10_000, accept_timeout_ms=10_000, accept_pending=100,
    max_sessions=1000,
)


class Router:
    """An in-process Zenoh router (zenohd is on neither PyPI nor Debian here).

    With ``security`` it listens on tls/ endpoints, demands a client certificate from the
    deployment's CA and enforces the access rules generated from the wiring table
    (`common.security.acl_config`); ``extra_roles`` adds roles beyond the table (tests).
    ``limits`` bound what a connection may hold before it is a session (default
    `RouterLimits()`; `ZENOH_DEFAULT_LIMITS` for comparison in `deploy.benchmarks.flood`).
    """

    def __init__(
        self,
        listen: list[str],
        admin: bool = True,
        security: RouterSecurity | None = None,
        extra_roles: dict[str, Any] | None = None,
        extra_grants: dict[str, Any] | None = None,
        limits: RouterLimits | None = None,
    ) -> None:
        _init_zenoh_log()
        limits = limits or RouterLimits()
        listen = [limits.endpoint(e) for e in listen]
        conf: dict[str, Any] = {
            "mode": "router",
            "listen": {"endpoints": listen},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "adminspace": {"enabled": admin},
            # the router would end a query after its default 10 s with no reply at all: the
            # caller's own timeout (a drive may take minutes on a slow machine) decides
            "queries_default_timeout": ROUTER_QUERY_TIMEOUT_MS,
        }
        if security is not None:
            bad = [e for e in listen if not e.startswith("tls/")]
            if bad:
                raise SecurityError(f"a secured router listens on tls/ endpoints, not {bad}")
            cred = (identity_credentials(security.identity_dir) if security.identity_dir
                    else credentials(security.pki_dir, ROUTER_ROLE))
            conf["transport"] = {"link": {"tls": tls_listen_config(cred)}}
            conf["access_control"] = acl_config(security.rover_ids, extra_roles, extra_grants)
        conf.setdefault("transport", {})["unicast"] = limits.transport()
        self.secured = security is not None
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))

    @property
    def locators(self) -> list[str]:
        """Endpoints the router really listens on (port 0 resolved), from the admin space."""
        zid = str(self.session.zid())
        for reply in self.session.get(f"@/{zid}/router", timeout=2.0):
            if reply.ok is not None:
                return list(json.loads(reply.ok.payload.to_bytes()).get("locators", []))
        return []

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
