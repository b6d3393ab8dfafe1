"""asyncio façade over zenoh-python: the session (with `common.router`, the only modules that
import zenoh).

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

What a request means (ids, deadlines, the typed errors, the reply window) is
`common.requests`; the configuration is `common.bus_config`. Sessions are always closed
(`async with Bus(...)`), since an open session's threads keep the interpreter from exiting.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import zenoh

from common.bus_config import BusConfig
from common.claims import ClaimBook, LivelinessWatch
from common.codec import DecodeError, safe_text
from common.inbox import Inbox
from common.keys import RoverKeys
from common.messages import ErrorCode, ErrorReply, Message, decode, encode
from common.requests import (
    PROBE_PAYLOAD,
    HandlerError,
    NoResponder,
    RemoteError,
    ReplyCache,
    RequestMeta,
    RequestTimeout,
    error_payload,
    handling,
    new_request_id,
)
from common.security import Credentials, claim_key, claims_of, probe, serving_identity

log = logging.getLogger("bus")

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

_zenoh_log_initialised = False


def init_zenoh_log(directives: str = "error") -> None:
    """zenoh's log (to stdout) with ``directives`` (e.g. `common.audit.LOG_DIRECTIVES`) unless
    RUST_LOG is set; the first call of the process decides (a session or router opening calls
    it with the default), later calls change nothing."""
    global _zenoh_log_initialised
    if not _zenoh_log_initialised:
        zenoh.init_log_from_env_or(directives)
        _zenoh_log_initialised = True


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


#: A query that zenoh ends with no reply after this fraction of its timeout timed out (zenoh's
#: timer fired); earlier, nobody serves the key.
NO_REPLY_AS_TIMEOUT = 0.9


#: `Bus.request`'s default holder: the service of the wiring table that serves the key.
AUTO = "auto"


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


class Subscription(AsyncIterator[tuple[str, M]]):
    """Async iterator over ``(key, message)``; close it (or the bus) to end the iteration."""

    def __init__(
        self, bus: Bus, key: str, msg_type: type[M] | None, max_bytes: int | None = None
    ) -> None:
        self.key = key
        self._type = msg_type
        assert bus.loop is not None and bus.session is not None, "the bus is not open"
        self._inbox = Inbox(bus.loop)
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


@dataclass(frozen=True)
class _Answer:
    """A query's answer: a reply (``ok``) or an error reply, encoded. ``remember``: kept for
    the request id so that a retry gets it again (a transient refusal is not)."""

    ok: bool
    payload: bytes
    remember: bool = False

    def send(self, query: Any) -> None:
        if self.ok:
            query.reply(str(query.key_expr), self.payload)
        else:
            query.reply_err(self.payload)


def _refusal(code: ErrorCode, reason: str, remember: bool = False) -> _Answer:
    return _Answer(False, error_payload(code, reason), remember)


def _bytes(zbytes: Any) -> bytes | None:
    """A query's payload or attachment as bytes (None when it has none)."""
    return None if zbytes is None else zbytes.to_bytes()


async def _reply_to(
    query: Any,
    qkey: str,
    handler: Callable[[Any], Awaitable[Message]],
    types: tuple[type[Message], ...],
    cache: ReplyCache[_Answer],
) -> _Answer:
    """The intake of `Bus.serve`, cheapest check first: request metadata, deadline, a repeated
    request id (its first answer again, nothing redone), the readiness probe; then the request
    is decoded and handled (`_handled`), and that answer remembered unless it is transient."""
    try:
        meta = RequestMeta.unpack(_bytes(query.attachment))
    except DecodeError as exc:
        return _refusal("decode", str(exc))
    if meta.expired():
        log.warning("expired request on %s (%.2f s late)", qkey, meta.late_s())
        return _refusal("expired", f"{meta.late_s():.2f} s past its deadline")
    seen = cache.get(meta.request_id)
    if seen is not None:
        return seen
    raw = _bytes(query.payload) or b""
    if raw == PROBE_PAYLOAD:  # expected traffic (`Bus.probe`): answered, not logged
        return _refusal("decode", "readiness probe: not a message")
    answer = await _handled(query, qkey, raw, handler, types, meta)
    if answer.remember:
        cache.put(meta.request_id, answer)
    return answer


async def _handled(
    query: Any,
    qkey: str,
    raw: bytes,
    handler: Callable[[Any], Awaitable[Message]],
    types: tuple[type[Message], ...],
    meta: RequestMeta,
) -> _Answer:
    """The request decoded and handled within its id and deadline (`handling`). A decode error
    or a `ValueError` is the request's fault (remembered); a `HandlerError` is transient and
    any other exception "internal" (neither remembered); on cancellation the caller is told
    "unavailable" before the cancellation goes on."""
    try:
        request = decode(raw)
        if not isinstance(request, types):
            names = ", ".join(t.SCHEMA for t in types)
            raise DecodeError(f"expected schema {names}, got {request.SCHEMA}")
    except DecodeError as exc:
        log.warning("rejected request on %s: %s", qkey, safe_text(str(exc)))
        return _refusal("decode", str(exc), remember=True)
    try:
        with handling(meta.request_id, meta.deadline):
            reply = await handler(request)
    except HandlerError as exc:
        log.warning("%s on %s: %s", exc.code, qkey, safe_text(str(exc)))
        return _refusal(exc.code, str(exc))
    except ValueError as exc:
        log.warning("invalid request on %s: %s", qkey, safe_text(str(exc)))
        return _refusal("invalid", str(exc), remember=True)
    except asyncio.CancelledError:
        _refusal("unavailable", "shutting down").send(query)
        raise
    except Exception as exc:
        log.exception("handler for %s failed", qkey)
        return _refusal("internal", f"{type(exc).__name__}: {exc}")
    return _Answer(True, encode(reply), remember=True)


#: What a query's reply is: a queryable's reply ("ok") or error reply ("err"), or the error
#: reply by which zenoh itself ends the query ("ended": in zenoh 1.10, at its timeout).
ReplyKind = Literal["ok", "err", "ended"]


def _reply_kind(reply: Any) -> ReplyKind:
    """By where the reply comes from, not by its text: zenoh's own error reply comes from no
    queryable, with no replier when the caller's session ends the query and with entity id 0
    when a router's or the server's zenoh runtime does (measured, zenoh 1.10.2: both at the
    query's timeout, payload "Timeout"); a queryable's replies carry its entity id (>= 1)."""
    if reply.ok is not None:
        return "ok"
    source = reply.replier_id
    return "ended" if source is None or source.eid == 0 else "err"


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
        init_zenoh_log()
        self.loop = asyncio.get_running_loop()
        cred = self.config.credentials(self.role, self.rover)  # SecurityError: no fallback
        if cred is not None:
            await wait_for_router(self.config, cred)
        conf = zenoh.Config.from_json5(json.dumps(self.config.zenoh_settings(cred)))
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
        inbox = Inbox(self.loop)
        limit = max_bytes

        def on_query(query: Any) -> None:  # zenoh thread: constant cost for an oversized one
            size = len(query.payload) if query.payload is not None else 0
            if limit is not None and size > limit:
                try:
                    query.reply_err(error_payload(
                        "too_large", f"payload of {size} bytes, this key takes {limit}"
                    ))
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
        cache: ReplyCache[_Answer] = ReplyCache(self.config.reply_window)
        self._spawn(self._serve_loop(key, inbox, handler, types, cache))

    async def _serve_loop(
        self,
        key: str,
        inbox: Inbox,
        handler: Callable[[Any], Awaitable[Message]],
        types: tuple[type[Message], ...],
        cache: ReplyCache[_Answer],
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
        cache: ReplyCache[_Answer],
    ) -> None:
        """Answer one query and drop it (zenoh's final reply) whatever happens: a failure to
        answer is logged, only a cancellation goes on."""
        qkey = str(query.key_expr)
        try:
            answer = await _reply_to(query, qkey, handler, types, cache)
            answer.send(query)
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
            kind = _reply_kind(reply)
            got = (kind, (reply.ok if kind == "ok" else reply.err).payload.to_bytes())
            if trusted is None or kind == "ended":  # "ended" is zenoh's, no session's answer
                replies.append(got)
                return
            source = reply.replier_id
            zid = str(source.zid) if source is not None else None
            if zid == trusted:
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(resolve, [got])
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
            # usually carries its own error reply ("ended"), but not always (a query queued
            # behind a busy server got none in one CI run): that is a timeout, not a missing
            # server
            if time.monotonic() - sent >= NO_REPLY_AS_TIMEOUT * timeout:
                raise timed_out()
            if foreign:
                raise NoResponder(f"{key}: no reply from the trusted session ({trusted}), only "
                                  f"from {', '.join(sorted(set(foreign)))}")
            raise NoResponder(f"{key}: no service answers this key")
        kind, payload = results[0]
        if kind == "ended":
            raise timed_out()
        if kind == "err":
            try:
                err = decode(payload, ErrorReply)
            except DecodeError:  # not a service of ours (the zenoh CLI, a ROS node)
                text = safe_text(payload.decode(errors="replace"))
                raise RemoteError(key, "unknown", text) from None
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


def _alive_key(role: str, rover: str) -> str:
    return RoverKeys(rover).alive(role)
