"""Perception service: classify camera images (gamma) and publish detections (gamma^-1).

Serves ``classify`` (Image -> Classification) and publishes every image's label on
``image_labels`` (for the evaluator) and every reply on ``classifications`` (for observers).
For a rock classified with confidence at or above ``confidence_threshold`` the reply carries a
`Detection` (pixel, terrain point, mast-space bearing, camera pose), which is also published on
``detections``. The terrain DEM is fetched once from the simulator bridge at start (``dem``),
retried with a patient backoff until it answers (`common.fetch`); the service only declares
itself alive once it has the DEM or ``dem_wait_s`` passed (then it logs a warning, keeps
retrying in the background and publishes detections with position None meanwhile). Every
label, reply and detection carries the SHA-256 of the image bytes it was computed from
(`common.messages.image_sha256`): the evaluator scores a detection only if that hash is the
simulator's record of the image.

Bad input (wrong shape or dtype, empty image, invalid pose) raises ValueError naming the
problem, which the bus turns into an "invalid" error reply; the service keeps running. Weights
whose metadata does not match the model are refused at start (exit code 2).

Inference (~1 ms) and the single ray cast run directly on the event loop: cheaper than a thread
hop and the bus answers queries one at a time anyway. Labels and detections are logged before
they are published (``perception_history``), for a subscriber that was down; a restarted
perception service answers a retried image again, identically (inference is deterministic).
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Literal, TypeVar

from pydantic import Field

from common.durable import PublicationLog
from common.fetch import DemRetryConfig, fetch_retrying
from common.geometry import DEM
from common.messages import (
    Classification,
    Empty,
    HistoryReply,
    HistoryRequest,
    Image,
    ImageLabel,
    Message,
    image_sha256,
)
from common.requests import BusError
from common.service import Service, ServiceConfig
from common.wiring import PerceptionPorts as P
from common.wiring import Pub
from services.perception.registry import WEIGHTS_DIR

if TYPE_CHECKING:
    from common.bus import Bus

M = TypeVar("M", bound=Message)


class PerceptionConfig(ServiceConfig, DemRetryConfig):
    """Parameters of the perception service."""

    weights_dir: str = Field(
        str(WEIGHTS_DIR),
        description="directory with the weights, <model>.pt + <model>.json (default: committed)",
    )
    confidence_threshold: float = Field(
        0.6, ge=0.0, le=1.0, description="smallest rock probability that yields a detection [-]"
    )
    input_size: int | None = Field(
        None, gt=0, description="network input side the weights must have; None: any [px]"
    )
    torch_threads: int = Field(1, ge=1, description="torch intra-op threads [-]")
    localise_method: Literal["peak", "cam", "colour"] = Field(
        "cam", description="how the rock pixel is found (see localise.py)"
    )
    v_quantile: float = Field(
        0.85, ge=0.0, le=1.0, description="row quantile of the rock mask used as its pixel [-]"
    )
    max_range_m: float = Field(60.0, gt=0.0, description="farthest terrain hit accepted [m]")
    self_view_filter: bool = Field(
        True,
        description="drop a rock whose ray meets the rover's own body (localise.perceive): "
        "the deck and wheels seen from the mast are not rocks",
    )
    self_view_margin_m: float = Field(
        0.05, ge=0.0, le=1.0, description="the body box grown by this for the filter [m]"
    )
    rotation_tolerance: float = Field(
        1e-3, gt=0.0, description="max |R^T R - I| accepted in a pose [-]"
    )
    dem_wait_s: float = Field(
        60.0, ge=0.0, description="how long start waits for the DEM before going live [s]"
    )


class PerceptionService(Service):
    name = "perception"
    config_type = PerceptionConfig

    config: PerceptionConfig

    def __init__(self, config: ServiceConfig, bus: Bus) -> None:
        super().__init__(config, bus)
        self.dem: DEM | None = None  # until the simulator bridge answers (`_fetch_dem`)
        self.history: PublicationLog | None = None  # opened in start()
        self.images = 0
        self.detections = 0

    async def start(self) -> None:
        import torch

        from services.perception.localise import LocaliseParams
        from services.perception.registry import WeightsMismatchError, load_classifier

        cfg = self.config
        torch.set_num_threads(cfg.torch_threads)
        try:
            self.classifier = load_classifier(cfg.weights_dir, cfg.input_size)
        except (WeightsMismatchError, FileNotFoundError) as exc:
            self.log.error("refusing weights in %s: %s", cfg.weights_dir, exc)
            raise SystemExit(2) from exc
        meta = self.classifier.metadata
        self.log.info(
            "weights %s (trained %s, val accuracy %.4f, input %d px)",
            meta.get("architecture_hash"),
            meta.get("date"),
            meta.get("val_accuracy", float("nan")),
            self.classifier.input_size,
        )
        self.params = LocaliseParams(method=cfg.localise_method, v_quantile=cfg.v_quantile)
        self.history = PublicationLog(
            self.state_path("published.journal"),
            cfg.mission_id,
            ("image_labels", "detections"),
        )
        self.serve(P.classify, self._classify)
        self.serve(P.perception_history, self._history)
        fetch = self.spawn(self._fetch_dem(), "DEM fetch")
        done, _ = await asyncio.wait({fetch}, timeout=cfg.dem_wait_s)
        if not done:
            self.log.warning(
                "no DEM from the simulator bridge after %.0f s; going live without "
                "it (detections have position None) and still retrying",
                cfg.dem_wait_s,
            )

    async def shutdown(self) -> None:
        if self.history is not None:
            self.history.close()

    def _log(self) -> PublicationLog:
        if self.history is None:
            raise RuntimeError("perception used before start()")
        return self.history

    async def _history(self, req: HistoryRequest) -> HistoryReply:
        return self._log().page(req)

    def _publish_logged(self, port: Pub[M], msg: M, t_s: float) -> None:
        self._log().record(port.key, self.keys.key(port.key), msg, t_s)
        self.publish(port, msg)

    async def _fetch_dem(self) -> None:
        """The terrain model from the simulator bridge, asked again with a patient backoff
        until it comes (a malformed one too); meanwhile detections have position None."""
        cfg = self.config

        async def ask() -> DEM:
            reply = await self.call(P.dem, Empty(), timeout=cfg.dem_retry_s)
            return DEM(reply.heights, reply.size_m)

        got = await fetch_retrying(
            ask,
            what="the DEM from the simulator bridge",
            log=self.log,
            retry_on=(BusError, ValueError),
            first_delay_s=cfg.dem_retry_s,
            max_delay_s=cfg.dem_retry_cap_s,
        )
        self.dem = dem = got.value
        self.log.info(
            "DEM %dx%d over %.0f m received after %.1f s (%d attempts)",
            dem.n,
            dem.n,
            dem.size_m,
            got.elapsed_s,
            got.attempts,
        )

    async def _classify(self, msg: Image) -> Classification:
        from services.perception.localise import perceive

        cfg = self.config
        reply = perceive(
            self.classifier,
            msg,
            self.dem,
            cfg.confidence_threshold,
            self.params,
            cfg.max_range_m,
            cfg.rotation_tolerance,
            cfg.self_view_margin_m if cfg.self_view_filter else None,
        )
        digest = image_sha256(msg.rgb)  # the evidence this answer is of this image's bytes
        detection = reply.detection
        if detection is not None:
            detection = detection.model_copy(update={"image_sha256": digest})
        reply = reply.model_copy(update={"image_sha256": digest, "detection": detection})
        self.images += 1
        self._publish_logged(
            P.image_labels,
            ImageLabel(
                image_id=msg.image_id,
                image_sha256=digest,
                label=reply.label,
                confidence=reply.confidence,
                time_s=msg.time_s,
            ),
            msg.time_s,
        )
        self.publish(P.classifications, reply)  # for observers: the answer as the caller gets it
        if reply.detection is not None:
            self.detections += 1
            self._publish_logged(P.detections, reply.detection, msg.time_s)
            self.log.info(
                "%s: %s %.2f at %s",
                msg.image_id,
                reply.label,
                reply.confidence,
                reply.detection.position,
            )
        return reply
