"""The Earth-Mars link's service shell (``python -m services.link``, `LinkService`).

It carries every message between the ground's key space and the rover's with a one-way light
time in MISSION time (the delay queue: `services.link.lighttime`):

- uplink:   ``ground/<id>/uplink/<suffix>``  -> ``rover/<id>/uplink/<suffix>``
- downlink: ``rover/<id>/downlink/<suffix>`` -> ``ground/<id>/received/<suffix>``

A plain message counts as sent when the link hears it (mission clock now); a `LinkFrame`
carries its own send time (clamped to now) and the link delivers its inner message. Messages
are held in a queue ordered by arrival time and released as the mission clock passes it.
Blackout windows hold (default) or drop what is sent inside them. Rover-side deliveries wait
(wall-time bounded) until the services in ``wait_for`` are alive, so nothing due at t = 0
reaches a key before its subscriber exists.

Durable (issue #14). The link journals every message it takes before queueing it and every
delivery after publishing it (``link.journal``, fsynced, mission id): a restarted link
re-queues what was in flight and delivers each at its mission time. It takes each message
once (a message heard again, from a restarted sender, is dropped), reads at its start what
the executive and the ground station (`services.ground`) sent while it was down (their
histories; only of those that are up), and logs what it delivers (``link_history``) for the
ground station and the evaluator. A delivery interrupted by a crash is delivered again (at
least once; the receivers take a message once).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any, ClassVar, Literal

from pydantic import Field, model_validator

from common.bus import Subscription
from common.codec import DecodeError
from common.durable import PublicationLog, Receipts, check_mission, read_history
from common.journal import Journal
from common.messages import HistoryReply, HistoryRequest, LinkFrame, Message, decode, encode
from common.requests import BusError
from common.service import Service, ServiceConfig
from common.wiring import Call, server_of
from common.wiring import LinkPorts as L
from common.workspace import WORKSPACE, adopt
from services.link.lighttime import Delivery, LightTimeQueue, LinkError

#: A history query (``link_history`` and the ones it reads).
History = Call[HistoryRequest, HistoryReply]


class LinkConfig(ServiceConfig):
    light_time_s: float = Field(
        WORKSPACE.light_time_s,
        ge=0.0,
        description="one-way light time [s] ([common.workspace] light_time_s)",
    )
    blackouts: list[tuple[float, float]] = Field(
        default_factory=list, description="[start_s, end_s] mission-time windows with no link [s]"
    )
    blackout_policy: Literal["hold", "drop"] = Field(
        "hold", description="messages sent in a blackout: hold until it ends, or drop"
    )
    max_in_flight: int = Field(100_000, gt=0, description="bound on queued messages [count]")
    wait_for: list[str] = Field(
        default_factory=lambda: ["map_server", "evaluator"],
        description="rover services that must be alive before anything is delivered on board "
        "(the prior at t = 0: the map applies it, the evaluator scores against it)",
    )
    wait_for_timeout_s: float = Field(
        120.0, ge=0.0, description="wall time to wait for them before delivering anyway [s]"
    )

    @model_validator(mode="after")
    def _light_time_of_the_workspace(self) -> LinkConfig:
        """The light time is the workspace's ([common.workspace] light_time_s)."""
        adopt(self, {"light_time_s": self.workspace.light_time_s}, "[link]")
        return self


class LinkService(Service):
    """Store-and-forward relay with a light-time delay in both directions."""

    name = "link"
    config_type = LinkConfig

    #: Histories read at start: history query -> (topic, direction) sent while the link was down.
    SOURCES: ClassVar[tuple[tuple[History, tuple[tuple[str, str], ...]], ...]] = (
        (L.executive_history,
         (("downlink_status", "downlink"), ("downlink_detections", "downlink"))),
        (L.ground_history, (("ground_prior", "uplink"),)),
    )

    async def start(self) -> None:
        cfg: LinkConfig = self.config  # type: ignore[assignment]
        self.queue = {
            d: LightTimeQueue(
                cfg.light_time_s, cfg.blackouts, cfg.blackout_policy, cfg.max_in_flight
            )
            for d in ("uplink", "downlink")
        }
        self._wake = asyncio.Event()
        self._uplink_open = asyncio.Event()
        self.receipts = Receipts()
        self.history = PublicationLog(
            self.state_path("published.journal"),
            cfg.mission_id,
            ("uplink_all", "ground_received_all"),
        )
        self.journal = Journal(self.state_path("link.journal"))
        self._messages = self._restore()
        self.serve(L.link_history, self._history)
        subs = {  # wildcards, any message type; declared first, taken after the catch-up
            "uplink": self.subscribe(L.ground_uplink_all),
            "downlink": self.subscribe(L.downlink_all),
        }
        await self._catch_up()
        for direction, sub in subs.items():
            self.spawn(self._receive(direction, sub), f"{direction} receiver")
        self.spawn(self._open_uplink(cfg), "waiting for on-board services")
        self.log.info(
            "light time %.1f min, %d blackout window(s) (%s)",
            cfg.light_time_s / 60.0,
            len(self.queue["uplink"].blackouts),
            cfg.blackout_policy,
        )

    async def shutdown(self) -> None:
        for direction, q in getattr(self, "queue", {}).items():
            self.log.info(
                "%s: %d delivered, %d dropped, %d still in flight (journaled)",
                direction,
                q.delivered,
                q.dropped,
                len(q),
            )
        if hasattr(self, "journal"):
            self.journal.close()
            self.history.close()

    async def _history(self, req: HistoryRequest) -> HistoryReply:
        return self.history.page(req)

    # durable queue -------------------------------------------------------------------------
    def _restore(self) -> int:
        """Re-queue what the journal holds in flight; the number of messages ever taken."""
        records = list(self.journal.replay())
        missions = [r.get("mission") for r in records]
        check_mission(self.journal.path, missions, self.config.mission_id)
        delivered = {r["n"] for r in records if r.get("kind") == "delivered"}
        taken = 0
        for r in records:
            if r.get("kind") != "push":
                continue
            taken = max(taken, r["n"] + 1)
            self.receipts.mark(r["heard"])
            if r["n"] not in delivered:
                try:
                    self.queue[r["dir"]].push(r["sent_s"], r["key"], (r["n"], decode(r["msg"])))
                except LinkError as exc:  # it was dropped before the restart too
                    self.log.error("%s: message %d not re-queued: %s", r["dir"], r["n"], exc)
        if records:
            self.log.warning(
                "restored from the journal: %d messages taken, %d in flight",
                taken,
                sum(len(q) for q in self.queue.values()),
            )
        return taken

    def _take(self, direction: str, key: str, heard: Message, sent: float, inner: Message) -> None:
        """Journal a message heard on ``key`` (sent at ``sent`` [s]), then queue it once."""
        name = self.receipts.digest(heard, key)
        if not self.receipts.take(name):
            self.log.info("%s: %s heard again on %s, taken once", direction, inner.SCHEMA, key)
            return
        out = self._out_key(direction, key)
        queue = self.queue[direction]
        arrival = queue.delivery_time(sent)
        if arrival is None:
            queue.push(sent, out, inner)  # counted as dropped
            self.log.warning(
                "%s: %s sent at %.1f s lost in a blackout", direction, inner.SCHEMA, sent
            )
            return
        n = self._messages
        self.journal.append(
            {
                "mission": self.config.mission_id,
                "kind": "push",
                "n": n,
                "dir": direction,
                "sent_s": sent,
                "key": out,
                "msg": encode(inner),
                "heard": name,
            }
        )
        self._messages += 1
        try:
            queue.push(sent, out, (n, inner))
        except LinkError as exc:
            self.log.error("%s: %s dropped: %s", direction, inner.SCHEMA, exc)
            return
        level = logging.INFO if direction == "uplink" else logging.DEBUG  # uplinks are rare
        self.log.log(
            level,
            "%s: %s sent %.1f s, arrives %.1f s on %s",
            direction,
            inner.SCHEMA,
            sent,
            arrival,
            out,
        )
        self._wake.set()

    async def _catch_up(self) -> None:
        """What the executive and the ground sent while the link was down (those that are up)."""
        for port, topics in self.SOURCES:
            owner = server_of(port.key)
            if not await self.bus.alive(self.keys.alive(owner)):
                continue

            async def page(req: HistoryRequest, port: History = port) -> HistoryReply:
                return await self.call(port, req, timeout=10.0)

            for topic, direction in topics:
                try:
                    entries = await read_history(page, topic)
                except BusError as exc:
                    self.log.error("history of %s from %s: %s", topic, owner, exc)
                    continue
                for entry in entries:
                    self._heard(direction, entry.key, decode(entry.payload), entry.t_s)

    def _heard(self, direction: str, key: str, msg: Message, now: float) -> None:
        sent, inner = now, msg
        if isinstance(msg, LinkFrame):
            try:
                inner = decode(msg.payload)
            except DecodeError as exc:
                self.log.error("%s on %s: bad LinkFrame payload: %s", direction, key, exc)
                return
            sent = min(msg.sent_s, now)
        self._take(direction, key, msg, sent, inner)

    # relay ---------------------------------------------------------------------------------
    def _out_key(self, direction: str, key: str) -> str:
        if direction == "uplink":
            suffix = key.removeprefix(self.keys.ground_uplink("")).lstrip("/")
            return self.keys.uplinked(suffix)
        suffix = key.removeprefix(self.keys.downlink("")).lstrip("/")
        return self.keys.ground_received(suffix)

    async def _open_uplink(self, cfg: LinkConfig) -> None:
        if cfg.wait_for:
            keys = [self.keys.alive(s) for s in cfg.wait_for]
            missing = await self.bus.wait_alive(keys, cfg.wait_for_timeout_s)
            if missing:
                self.log.warning(
                    "delivering on board although not alive: %s",
                    ", ".join(k.rsplit("/", 1)[-1] for k in missing),
                )
        self._uplink_open.set()
        self._wake.set()

    async def _receive(self, direction: str, sub: Subscription[Message]) -> None:
        async for key, msg in sub:
            self._heard(direction, key, msg, self.clock.now)

    def _deliver(self, direction: str, d: Delivery, now: float) -> None:
        """Publish a due message (logged first), then journal its delivery."""
        n, msg = d.payload
        port = L.uplink_all if direction == "uplink" else L.ground_received_all
        self.history.record(port.key, d.key, msg, now)
        self.publish(port, msg, key=d.key)
        self.journal.append({"mission": self.config.mission_id, "kind": "delivered", "n": n})
        self.log.log(
            logging.INFO if direction == "uplink" else logging.DEBUG,
            "%s: delivered %s on %s at %.1f s (sent %.1f s)",
            direction,
            msg.SCHEMA,
            d.key,
            now,
            d.sent_s,
        )

    async def run(self) -> None:
        """Release due messages whenever the mission clock moves or a message comes in."""
        while True:
            self._wake.clear()
            now = self.clock.now
            directions = ["downlink"] + (["uplink"] if self._uplink_open.is_set() else [])
            for direction in directions:
                for d in self.queue[direction].due(now):
                    self._deliver(direction, d, now)
            pending = [self.queue[d].next_due() for d in directions]
            nxt = min((t for t in pending if t is not None), default=None)
            waiters: list[asyncio.Future[Any]] = [asyncio.ensure_future(self._wake.wait())]
            if nxt is not None:
                waiters.append(asyncio.ensure_future(self.clock.wait_until(nxt)))
            try:
                await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for w in waiters:
                    w.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await w
