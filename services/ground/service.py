"""The ground station's service shell (``python -m services.ground``, `GroundService`).

It uplinks the science prior (the regions of interest known from orbit, from the simulator's
``orbital`` queryable) and logs what the rover downlinks, as the ground hears it one light time
later: a line per status (mission minute, position, images, detections) and per detection. The
rover never waits on the ground. The prior must be on board at mission start (Table I
conditions), so by default it counts as sent one light time before the mission
(``prior_sent_at_s`` unset: minus ``[common.workspace] light_time_s``, -720 s): the ground hands
the link (`services.link`) a `LinkFrame` with that send time and the link delivers it at
``max(0, prior_sent_at_s + light_time_s)``, at 0.

Durable (issue #14). The ground station logs what it sent (``ground_history``) and rebuilds
what it heard from the link's log (``link_history``) at every start; it takes each message
once, as the link may deliver one again after a restart. Pure logic: `services.ground.station`.
"""

from __future__ import annotations

import asyncio
import time

from pydantic import Field, model_validator

from common.bus import Subscription
from common.durable import (
    Checkpoint,
    PublicationLog,
    Receipts,
    read_history,
)
from common.messages import (
    Detection,
    Empty,
    HistoryReply,
    HistoryRequest,
    LinkFrame,
    Message,
    MissionStatus,
    OrbitalData,
    decode,
    encode,
)
from common.requests import BusError
from common.service import Service, ServiceConfig
from common.wiring import GroundPorts as G
from common.workspace import WORKSPACE
from services.ground.station import GroundLedger, prior_from_orbital


class GroundConfig(ServiceConfig):
    send_prior: bool = Field(True, description="uplink the science prior at start")
    prior_scale: float = Field(50.0, gt=0.0, description="Phi_c factor in the regions (paper x50)")
    prior_sent_at_s: float = Field(
        -WORKSPACE.light_time_s,
        description="mission time the prior counts as sent [s]; unset: minus [common.workspace] "
        "light_time_s, so it is on board at 0",
    )
    link_wait_s: float = Field(
        120.0, ge=0.0, description="wall time to wait for the link before uplinking anyway [s]"
    )
    orbital_timeout_s: float = Field(
        180.0, gt=0.0, description="wall time to keep asking the simulator for orbital data [s]"
    )

    @model_validator(mode="after")
    def _prior_one_light_time_early(self) -> GroundConfig:
        """Unless set, the prior counts as sent one light time before the mission starts."""
        if "prior_sent_at_s" not in self.model_fields_set:
            self.prior_sent_at_s = -self.workspace.light_time_s
        return self


class GroundService(Service):
    """Earth side of the mission: one uplink at start, a log of every downlink."""

    name = "ground"
    config_type = GroundConfig

    async def start(self) -> None:
        cfg: GroundConfig = self.config  # type: ignore[assignment]
        self.ledger = GroundLedger()
        self.receipts = Receipts()
        marker = Checkpoint(self.state_path("ground.checkpoint"), cfg.mission_id)
        restarted = marker.load() is not None
        if not restarted:
            marker.save({"started": True})
        self.history = PublicationLog(
            self.state_path("published.journal"), cfg.mission_id, ("ground_prior",)
        )
        self.serve(G.ground_history, self._history)
        heard = self.subscribe(G.ground_received_all)  # declared first, taken after the catch-up
        await self._catch_up(restarted)
        self.spawn(self._listen(heard), "downlink listener")
        sent = self.history.entries["ground_prior"]
        if sent:  # sent before a restart: again, at least once (the link takes it once)
            for entry in sent:
                self.publish(G.ground_prior, decode(entry.payload, LinkFrame))
            self.log.info("restarted: the prior was uplinked before, sent again (taken once)")
        elif cfg.send_prior:
            self.spawn(self._uplink_prior(cfg), "prior uplink")

    async def shutdown(self) -> None:
        if hasattr(self, "ledger"):
            self.log.info(
                "heard %d statuses and %d detections",
                self.ledger.statuses,
                len(self.ledger.detections),
            )
            self.history.close()

    async def _history(self, req: HistoryRequest) -> HistoryReply:
        return self.history.page(req)

    async def _catch_up(self, restarted: bool) -> None:
        """What the link delivered to the ground so far (its log): at a first start only if the
        link is up already, after a restart waiting for it (bounded)."""
        cfg: GroundConfig = self.config  # type: ignore[assignment]
        token = self.keys.alive("link")
        up: list[str] | bool = await self.bus.alive(token)
        if not up and restarted:
            up = not await self.bus.wait_alive([token], cfg.link_wait_s)
        if not up:
            return

        async def page(req: HistoryRequest) -> HistoryReply:
            return await self.call(G.link_history, req, timeout=10.0)

        try:
            entries = await read_history(page, "ground_received_all")
        except BusError as exc:
            self.log.error("could not read what the link delivered: %s", exc)
            return
        for entry in entries:
            self._on_heard(entry.key, decode(entry.payload), entry.t_s)
        if entries:
            self.log.info("read %d messages the link had delivered", len(entries))

    async def _orbital(self, timeout_s: float) -> OrbitalData:
        deadline = time.monotonic() + timeout_s
        delay = 0.2
        while True:
            try:
                return await self.call(G.orbital, Empty(), timeout=5.0)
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
        frame = LinkFrame(sent_s=cfg.prior_sent_at_s, payload=encode(prior))
        self.history.record("ground_prior", self.keys.ground_prior, frame, self.clock.now)
        self.history.sync()
        self.publish(G.ground_prior, frame)
        self.log.info(
            "uplinked prior: %s x%g (counts as sent at %.1f min)",
            ", ".join(r.name for r in prior.regions),
            prior.scale,
            cfg.prior_sent_at_s / 60.0,
        )

    async def _listen(self, sub: Subscription[Message]) -> None:
        async for key, msg in sub:
            self._on_heard(key, msg, self.clock.now)

    def _on_heard(self, key: str, msg: Message, now: float) -> None:
        """A downlinked message, taken once (the link may deliver one again after a restart)."""
        if not self.receipts.first(msg, key):
            return
        if isinstance(msg, MissionStatus):
            self.log.info(self.ledger.on_status(msg, now))
        elif isinstance(msg, Detection):
            self.log.info(self.ledger.on_detection(msg, now))
        else:
            self.ledger.other += 1
            self.log.info("received %s on %s at %.1f min", msg.SCHEMA, key, now / 60.0)
