"""Ground segment shells: the ground station and the Earth-Mars link (two services).

**Ground station** (``python -m services.ground``, `GroundService`): uplinks the science prior
(the regions of interest known from orbit, from the simulator's ``orbital`` queryable) and logs
what the rover downlinks, as the ground hears it one light time later: a line per status
(mission minute, position, images, detections) and per detection. The rover never waits on the
ground. The prior must be on board at mission start (Table I conditions), so by default it
counts as sent ``prior_sent_at_s = -720`` s, one light time before the mission: the ground hands
the link a `LinkFrame` with that send time and the link delivers it at
``max(0, -720 + light_time)``. Keep ``prior_sent_at_s = -light_time_s`` if you change the light
time.

**Link** (``python -m services.ground.link``, `LinkService`): carries every message between
the ground's key space and the rover's with a one-way light time in MISSION time
(`services.ground.lighttime`):

- uplink:   ``ground/<id>/uplink/<suffix>``  -> ``rover/<id>/uplink/<suffix>``
- downlink: ``rover/<id>/downlink/<suffix>`` -> ``ground/<id>/received/<suffix>``

A plain message counts as sent when the link hears it (mission clock now); a `LinkFrame`
carries its own send time (clamped to now) and the link delivers its inner message. Messages
are held in a queue ordered by arrival time and released as the mission clock passes it.
Blackout windows hold (default) or drop what is sent inside them. Rover-side deliveries wait
(wall-time bounded) until the services in ``wait_for`` are alive, so nothing due at t = 0
reaches a key before its subscriber exists. The queue is not persisted: messages in flight are
lost if the link restarts.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import Any, Literal

from pydantic import Field

from common.bus import BusError
from common.codec import DecodeError
from common.messages import (
    Detection,
    Empty,
    LinkFrame,
    MissionStatus,
    OrbitalData,
    decode,
    encode,
)
from common.service import Service, ServiceConfig
from services.ground.lighttime import LightTimeQueue, LinkError
from services.ground.station import GroundLedger, prior_from_orbital


class GroundConfig(ServiceConfig):
    send_prior: bool = Field(True, description="uplink the science prior at start")
    prior_scale: float = Field(50.0, gt=0.0, description="Phi_c factor in the regions (paper x50)")
    prior_sent_at_s: float = Field(
        -720.0, description="mission time the prior counts as sent [s]; -light time = on board at 0"
    )
    link_wait_s: float = Field(
        120.0, ge=0.0, description="wall time to wait for the link before uplinking anyway [s]"
    )
    orbital_timeout_s: float = Field(
        180.0, gt=0.0, description="wall time to keep asking the simulator for orbital data [s]"
    )


class GroundService(Service):
    """Earth side of the mission: one uplink at start, a log of every downlink."""

    name = "ground"
    config_type = GroundConfig

    async def start(self) -> None:
        self.ledger = GroundLedger()
        self.spawn(self._listen(self.subscribe("ground_received_all")), "downlink listener")
        cfg: GroundConfig = self.config  # type: ignore[assignment]
        if cfg.send_prior:
            self.spawn(self._uplink_prior(cfg), "prior uplink")

    async def _orbital(self, timeout_s: float) -> OrbitalData:
        deadline = time.monotonic() + timeout_s
        delay = 0.2
        while True:
            try:
                return await self.call("orbital", Empty(), timeout=5.0)
            except BusError as exc:
                if time.monotonic() + delay > deadline:
                    raise
                self.log.debug("orbital data not available yet (%s), retrying", exc)
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, 2.0)

    async def _uplink_prior(self, cfg: GroundConfig) -> None:
        orbital = await self._orbital(cfg.orbital_timeout_s)
        prior = prior_from_orbital(orbital, cfg.prior_scale)
        if await self.bus.wait_alive([self.keys.alive("link")], cfg.link_wait_s):
            self.log.warning("link not alive after %.0f s: uplinking anyway", cfg.link_wait_s)
        self.publish("ground_prior", LinkFrame(sent_s=cfg.prior_sent_at_s, payload=encode(prior)))
        self.log.info(
            "uplinked prior: %s x%g (counts as sent at %.1f min)",
            ", ".join(r.name for r in prior.regions),
            prior.scale,
            cfg.prior_sent_at_s / 60.0,
        )

    async def _listen(self, sub: Any) -> None:
        async for key, msg in sub:
            now = self.clock.now
            if isinstance(msg, MissionStatus):
                self.log.info(self.ledger.on_status(msg, now))
            elif isinstance(msg, Detection):
                self.log.info(self.ledger.on_detection(msg, now))
            else:
                self.ledger.other += 1
                self.log.info("received %s on %s at %.1f min", msg.SCHEMA, key, now / 60.0)

    async def shutdown(self) -> None:
        if hasattr(self, "ledger"):
            self.log.info(
                "heard %d statuses and %d detections",
                self.ledger.statuses,
                len(self.ledger.detections),
            )


# -------------------------------------------------------------------------------------------
# Earth-Mars link


class LinkConfig(ServiceConfig):
    light_time_s: float = Field(720.0, ge=0.0, description="one-way light time [s] (12 min)")
    blackouts: list[tuple[float, float]] = Field(
        default_factory=list, description="[start_s, end_s] mission-time windows with no link [s]"
    )
    blackout_policy: Literal["hold", "drop"] = Field(
        "hold", description="messages sent in a blackout: hold until it ends, or drop"
    )
    max_in_flight: int = Field(100_000, gt=0, description="bound on queued messages [count]")
    wait_for: list[str] = Field(
        default_factory=lambda: ["map_server"],
        description="rover services that must be alive before anything is delivered on board",
    )
    wait_for_timeout_s: float = Field(
        120.0, ge=0.0, description="wall time to wait for them before delivering anyway [s]"
    )


class LinkService(Service):
    """Store-and-forward relay with a light-time delay in both directions."""

    name = "link"
    config_type = LinkConfig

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
        for direction, key_attr in (("uplink", "ground_uplink_all"), ("downlink", "downlink_all")):
            sub = self.subscribe(key_attr)  # wildcard, any message type
            self.spawn(self._receive(direction, sub), f"{direction} receiver")
        self.spawn(self._open_uplink(cfg), "waiting for on-board services")
        self.log.info(
            "light time %.1f min, %d blackout window(s) (%s)",
            cfg.light_time_s / 60.0,
            len(self.queue["uplink"].blackouts),
            cfg.blackout_policy,
        )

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

    async def _receive(self, direction: str, sub: object) -> None:
        async for key, msg in sub:  # type: ignore[attr-defined]
            now = self.clock.now
            sent, inner = now, msg
            if isinstance(msg, LinkFrame):
                try:
                    inner = decode(msg.payload)
                except DecodeError as exc:
                    self.log.error("%s on %s: bad LinkFrame payload: %s", direction, key, exc)
                    continue
                sent = min(msg.sent_s, now)
            out = self._out_key(direction, key)
            try:
                arrival = self.queue[direction].push(sent, out, inner)
            except LinkError as exc:
                self.log.error("%s: %s dropped: %s", direction, inner.SCHEMA, exc)
                continue
            if arrival is None:
                self.log.warning(
                    "%s: %s sent at %.1f s lost in a blackout", direction, inner.SCHEMA, sent
                )
                continue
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

    async def run(self) -> None:
        """Release due messages whenever the mission clock moves or a message comes in."""
        while True:
            self._wake.clear()
            now = self.clock.now
            directions = ["downlink"] + (["uplink"] if self._uplink_open.is_set() else [])
            for direction in directions:
                out = "uplink_all" if direction == "uplink" else "ground_received_all"
                for d in self.queue[direction].due(now):
                    self.publish(out, d.payload, key=d.key)
                    self.log.log(
                        logging.INFO if direction == "uplink" else logging.DEBUG,
                        "%s: delivered %s on %s at %.1f s (sent %.1f s)",
                        direction,
                        d.payload.SCHEMA,
                        d.key,
                        now,
                        d.sent_s,
                    )
            pending = [self.queue[d].next_due() for d in directions]
            nxt = min((t for t in pending if t is not None), default=None)
            waiters = [asyncio.ensure_future(self._wake.wait())]
            if nxt is not None:
                waiters.append(asyncio.ensure_future(self.clock.wait_until(nxt)))
            try:
                await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for w in waiters:
                    w.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await w

    async def shutdown(self) -> None:
        for direction, q in getattr(self, "queue", {}).items():
            self.log.info(
                "%s: %d delivered, %d dropped, %d still in flight (lost)",
                direction,
                q.delivered,
                q.dropped,
                len(q),
            )
