"""Map server: owns Phi_c (durably) and the frozen Phi_f of the current camera sweep.

Every accepted update is validated, appended to the journal (fsynced) and only then applied and
acknowledged, so a map server killed -9 and restarted replays the journal to the same map
version and the same detections. Phi_f lives for one sweep (paper Sec. III-C: the camera's
information is frozen during a sweep) and is rebuilt when a new sweep id arrives.
"""

from __future__ import annotations

import asyncio
import logging
from typing import ClassVar

import numpy as np
from pydantic import Field

from common.bus import BusError, Subscription
from common.geometry import DEM, PinholeIntrinsics
from common.mast import fine_cell_bearing
from common.messages import (
    DemReply,
    DetectionUpdate,
    Empty,
    GroundImaged,
    MapEvent,
    MapEventKind,
    MapUpdateReply,
    PhiCReply,
    PhiCRequest,
    PhiFReply,
    PriorUpdate,
    SweepRequest,
)
from common.service import Port, Service, ServiceConfig
from services.map_server.journal import Journal
from services.map_server.maps import (
    FineSweep,
    MapConfig,
    MapState,
    imaged_cells,
)

log = logging.getLogger("map_server")


class MapServerConfig(ServiceConfig):
    maps: MapConfig = Field(default_factory=MapConfig, description="map parameters")
    journal_name: str = Field("map.journal", description="journal file under state_dir")
    dem_timeout_s: float = Field(60.0, gt=0.0, description="wall time to wait for the DEM [s]")


class MapServer(Service):
    name = "map_server"
    config_type = MapServerConfig
    ports: ClassVar = (
        Port("serve", "map_update", (PriorUpdate, DetectionUpdate, GroundImaged), MapUpdateReply),
        Port("serve", "phi_c", PhiCRequest, PhiCReply),
        Port("serve", "phi_f", SweepRequest, PhiFReply),
        Port("pub", "map_events", MapEvent),
        Port("sub", "uplink_prior", PriorUpdate),
        Port("call", "dem", Empty, DemReply),
    )

    config: MapServerConfig

    async def start(self) -> None:
        self.journal = Journal(self.state_path(self.config.journal_name))
        records = list(self.journal.replay())
        self.state = MapState.from_records(records, self.config.maps)
        self.sweep_id: str | None = None
        self.sweep: FineSweep | None = None
        self._dem: DEM | None = None
        if records:
            self.log.info(
                "recovered map version %d with %d detections from %d journal records",
                self.state.version,
                len(self.state.detections),
                len(records),
            )
            self.publish(
                "map_events",
                MapEvent(
                    version=self.state.version, kind="recovered", detail=f"{len(records)} records"
                ),
            )
        self.serve("map_update", self._on_update)
        self.serve("phi_c", self._on_phi_c)
        self.serve("phi_f", self._on_phi_f)
        # declared before the liveliness token, so a peer that sees the token can publish
        uplink = self.subscribe("uplink_prior")
        self.spawn(self._follow_uplink(uplink), "uplink listener")

    async def shutdown(self) -> None:
        self.journal.close()

    # updates -------------------------------------------------------------------------------
    def _commit(self, record: dict, kind: MapEventKind, detail: str) -> MapUpdateReply:
        """Validate, journal, then apply: the write-ahead rule."""
        update = self.state.validate(record)  # MapUpdateError is a ValueError -> error reply
        self.journal.append(update.model_dump(mode="python"))
        applied = self.state.apply(update)
        event_kind = kind if applied else "clipped"
        self.publish(
            "map_events",
            MapEvent(
                version=self.state.version, kind=event_kind, detail=detail, time_s=self.clock.now
            ),
        )
        return MapUpdateReply(version=self.state.version, applied=applied, detail=detail)

    async def _on_update(
        self, msg: PriorUpdate | DetectionUpdate | GroundImaged
    ) -> MapUpdateReply:
        if isinstance(msg, PriorUpdate):
            return self._apply_prior(msg)
        if isinstance(msg, GroundImaged):
            return await self._apply_imaged(msg)
        det = msg.detection
        if det.position is None:
            raise ValueError("detection has no world position (its ray missed the terrain)")
        x, y, _z = det.position
        record = {"kind": "detection", "x": x, "y": y, "label": det.label, "stamp_s": det.time_s}
        reply = self._commit(record, "detection", f"{det.label} at ({x:.1f}, {y:.1f}) m")
        if msg.sweep_id is not None and msg.sweep_id == self.sweep_id and self.sweep is not None:
            yaw, pitch = fine_cell_bearing(det.bearing_yaw, det.bearing_pitch)
            reply.fine_applied = self.sweep.apply_detection(
                yaw, pitch, known_rock=not reply.applied
            )
            reply.detail += "; phi_f raised" if reply.fine_applied else "; phi_f clipped"
        if reply.applied:
            self.log.info("detection %s -> version %d", reply.detail, reply.version)
        return reply

    async def _apply_imaged(self, msg: GroundImaged) -> MapUpdateReply:
        """A classified image: lower Phi_c on the ground it shows (journaled like any update)."""
        maps = self.config.maps
        if maps.miss_factor >= 1.0:
            return MapUpdateReply(version=self.state.version, applied=False, detail="misses off")
        pos, rot = msg.pose.position, msg.pose.R_world_cam
        if pos.shape != (3,) or rot.shape != (3, 3):
            raise ValueError("pose.position must be (3,) and pose.R_world_cam (3, 3)")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(rot))):
            raise ValueError("camera pose must be finite")
        intr = PinholeIntrinsics.from_dict(msg.intrinsics.model_dump())
        cells = imaged_cells(await self._dem_model(), pos, rot, intr, maps)
        if not cells:
            return MapUpdateReply(
                version=self.state.version, applied=False, detail="no ground in range"
            )
        record = {"kind": "imaged", "cells": cells, "stamp_s": msg.time_s}
        return self._commit(record, "imaged", f"{msg.image_id}: {len(cells)} cells")

    def _apply_prior(self, msg: PriorUpdate) -> MapUpdateReply:
        regions = [(r.x_min, r.x_max, r.y_min, r.y_max) for r in msg.regions]
        record = {"kind": "prior", "regions": regions, "scale": msg.scale}
        names = ", ".join(r.name for r in msg.regions)
        reply = self._commit(record, "prior", f"x{msg.scale:g} in {names}")
        self.log.info("science prior applied (%s) -> version %d", reply.detail, reply.version)
        return reply

    async def _follow_uplink(self, uplink: Subscription[PriorUpdate]) -> None:
        async for _key, prior in uplink:
            try:
                self._apply_prior(prior)
            except ValueError as exc:
                self.log.error("uplinked prior rejected: %s", exc)

    # queries -------------------------------------------------------------------------------
    async def _on_phi_c(self, req: PhiCRequest) -> PhiCReply:
        dets = [(d.x, d.y, d.label) for d in self.state.detections if d.applied]
        return PhiCReply(version=self.state.version, phi=self.state.phi_c.copy(), detections=dets)

    async def _dem_model(self) -> DEM:
        if self._dem is None:
            deadline = asyncio.get_running_loop().time() + self.config.dem_timeout_s
            while True:
                try:
                    reply = await self.call("dem", Empty(), timeout=10.0)
                    break
                except BusError as exc:
                    if asyncio.get_running_loop().time() > deadline:
                        raise RuntimeError(f"no DEM from the simulator bridge: {exc}") from exc
                    self.log.warning("waiting for the DEM: %s", exc)
                    await asyncio.sleep(1.0)
            self._dem = DEM(reply.heights, reply.size_m)
        return self._dem

    async def _on_phi_f(self, req: SweepRequest) -> PhiFReply:
        if req.sweep_id != self.sweep_id or self.sweep is None:
            pos = req.camera_position
            rot = req.R_world_body
            if pos.shape != (3,) or rot.shape != (3, 3):
                raise ValueError("camera_position must be (3,) and R_world_body (3, 3)")
            dem = await self._dem_model()
            phi_c = self.state.phi_c
            self.sweep = await asyncio.to_thread(
                FineSweep.build, phi_c, dem, pos, rot, self.config.maps
            )
            self.sweep_id = req.sweep_id
        return PhiFReply(
            sweep_id=self.sweep_id, phi=self.sweep.phi_f.copy(), phi_c_version=self.state.version
        )
