"""Map server: owns Phi_c (durably) and the frozen Phi_f of the current camera sweep.

Every accepted update is checked on a trial copy of the map (nothing non-finite or
non-positive is ever accepted), appended to the journal (fsynced, tagged with the mission id)
and only then adopted and acknowledged, so a map server killed -9 and restarted replays the
journal to the same map version and the same detections; a journal of another mission is
refused. Each record keeps the request id it answered and that answer, so a client's retry
after a restart gets the first answer instead of the update applied twice. A request whose
deadline passed before the commit is dropped (``expired``), a prior is applied once per
``prior_id``, and a request that needs the terrain model before it arrived is answered
``unavailable`` at once. Phi_f lives for one sweep (paper Sec. III-C: the camera's
information is frozen during a sweep) and is rebuilt when a new sweep id arrives. Every map
event is logged before it is published (``map_history``), for a subscriber that was down.

For observers (tap, recorder) every version of Phi_c is published on ``phi_c_versions`` and
every sweep's Phi_f, once, on ``phi_f_sweeps``, as the queries answer them.
"""

from __future__ import annotations

import asyncio
import logging

import numpy as np
from pydantic import Field, model_validator

from common.bus import Subscription
from common.coverage import View, footprint_cells, ground_in_view
from common.durable import Checkpoint, PublicationLog, check_mission
from common.fetch import DemRetryConfig, fetch_retrying
from common.geometry import DEM, PinholeIntrinsics
from common.journal import Journal
from common.mast import fine_cell_bearing
from common.messages import (
    MAX_TEXT,
    DetectionUpdate,
    Empty,
    GroundImaged,
    GroundInView,
    HistoryReply,
    HistoryRequest,
    Intrinsics,
    MapEvent,
    MapEventKind,
    MapUpdateReply,
    PhiCReply,
    PhiCRequest,
    PhiFKind,
    PhiFReply,
    PriorUpdate,
    SweepRequest,
    brief,
)
from common.requests import BusError, Unavailable, check_deadline, current_request_id
from common.service import Service, ServiceConfig
from common.wiring import MapServerPorts as P
from common.workspace import WorkspaceMismatch, settle
from services.map_server.maps import (
    Answer,
    AnswerWindow,
    AnyRecord,
    FineSweep,
    ImagedRecord,
    MapConfig,
    MapState,
    build_unseen_fine_map,
    check_dem_size,
    detection_from_wire,
    imaged_cells,
    journal_record,
    prior_from_wire,
    record_mission,
    sample_grid,
    unseen_coarse_map,
)

log = logging.getLogger("map_server")


class MapServerConfig(ServiceConfig, DemRetryConfig):
    maps: MapConfig = Field(
        default_factory=MapConfig,
        description="map parameters; size_m, n_cells and miss_range_m are [common.workspace]'s "
        "size_m, cells and identification_range_m",
    )
    journal_name: str = Field("map.journal", description="journal file under state_dir")
    dem_wait_s: float = Field(
        30.0,
        ge=0.0,
        description="wall time to wait for the DEM before going live without it [s]; requests "
        "that need it are answered unavailable until it comes",
    )

    @model_validator(mode="after")
    def _maps_in_the_workspace(self) -> MapServerConfig:
        """Phi_c's square, grid and seen range are the workspace's ([common.workspace])."""
        ws = self.workspace
        self.maps = settle(
            self.maps,
            {"size_m": ws.size_m, "n_cells": ws.cells, "miss_range_m": ws.identification_range_m},
            "[map_server.maps]",
        )
        return self


class MapServer(Service):
    name = "map_server"
    config_type = MapServerConfig

    config: MapServerConfig

    async def start(self) -> None:
        self.journal = Journal(self.state_path(self.config.journal_name))
        records = list(self.journal.replay())
        check_mission(self.journal.path, map(record_mission, records), self.config.mission_id)
        self.history = PublicationLog(
            self.state_path("published.journal"), self.config.mission_id, ("map_events",)
        )
        self.state = MapState.from_records(records, self.config.maps)
        self.answers = AnswerWindow.from_records(records, self.config.bus.reply_window)
        self.records = len(records)  # journal records so far: the map's position
        # each sweep query's answer as of the journal position it was built at, by request id:
        # a step redone after a restart (the executive's) gets the Phi_f it got first, not one
        # built on updates made later in that step
        self.phi_f_marks = Checkpoint(self.state_path("phi_f.checkpoint"), self.config.mission_id)
        self.marks: dict[str, int] = dict((self.phi_f_marks.load() or {}).get("marks", []))
        self.redo = dict(self.marks)  # ids answered before this start
        self.sweep_mark = self.records
        self.sweep_state: MapState | None = None  # the map a sweep rebuilt as of before was
        # detections this process applied to the current sweep, by request id: one redone
        # from the journal is applied again only to a sweep that does not hold it yet
        self.parts: tuple[str | None, set[str]] = (None, set())
        self.sweep_id: str | None = None
        self.sweep: FineSweep | None = None
        self.sweep_view: View | None = None  # the ground in view of the sweep ("unseen" kind)
        self.sweep_kind: PhiFKind = "paper"
        self.sweep_stale = False  # an "unseen" sweep whose map a new rock outdated
        self._dem: DEM | None = None
        self._dem_refused: WorkspaceMismatch | None = None  # a DEM of another workspace
        self._refusal = asyncio.Event()
        self._camera: Intrinsics | None = None  # the camera's calibration, with the DEM
        if records:
            self.log.info(
                "recovered map version %d with %d detections from %d journal records",
                self.state.version,
                len(self.state.detections),
                len(records),
            )
            self._publish_event(
                MapEvent(
                    version=self.state.version,
                    kind="recovered",
                    detail=f"{len(records)} records",
                    time_s=self.clock.now,
                )
            )
            self.publish(P.phi_c_versions, self._phi_c_reply())
        self.serve(P.map_update, self._on_update)
        self.serve(P.map_history, self._history)
        self.serve(P.phi_c, self._on_phi_c)
        self.serve(P.phi_f, self._on_phi_f)
        fetch = self.spawn(self._fetch_dem(), "DEM fetch")
        done, _ = await asyncio.wait({fetch}, timeout=self.config.dem_wait_s)
        if not done:
            self.log.warning("no DEM after %.0f s: live without it", self.config.dem_wait_s)
        # declared before the liveliness token, so a peer that sees the token can publish
        uplink = self.subscribe(P.uplink_prior)
        self.spawn(self._follow_uplink(uplink), "uplink listener")

    async def run(self) -> None:
        """Serve until stopped; a DEM of another workspace ends the process (exit code 1)."""
        await self._refusal.wait()
        raise self._dem_refused or WorkspaceMismatch("DEM refused")

    async def shutdown(self) -> None:
        self.journal.close()
        self.history.close()

    def _publish_event(self, event: MapEvent) -> None:
        self.history.record("map_events", self.keys.map_events, event, event.time_s)
        self.publish(P.map_events, event)

    async def _history(self, req: HistoryRequest) -> HistoryReply:
        return self.history.page(req)

    # updates -------------------------------------------------------------------------------
    def _commit(self, update: AnyRecord, kind: MapEventKind, detail: str) -> MapUpdateReply:
        """Check on a trial copy, journal (with the request's id and answer), then adopt: the
        write-ahead rule. ``detail`` (built from the input's names) is cut to fit the event
        and the reply before anything is journaled."""
        detail = brief(detail, MAX_TEXT - 40)  # room for "; phi_f raised", ": already applied"
        prepared = self.state.prepare(update)  # MapUpdateError is a ValueError -> error reply
        if prepared.duplicate:
            return MapUpdateReply(
                version=self.state.version, applied=False, detail=f"{detail}: already applied"
            )
        check_deadline("map update")  # late work is dropped, never applied late
        request_id = current_request_id()
        answer = Answer(
            version=self.state.version + int(prepared.applied),
            applied=prepared.applied,
            detail=detail,
        )
        self.journal.append(journal_record(update, self.config.mission_id, request_id, answer))
        self.records += 1
        self.answers.put(request_id, answer)
        applied = self.state.adopt(prepared)
        event_kind = kind if applied else "clipped"
        if applied or kind != "imaged":  # ground seen but Phi_c unchanged is no map event
            self._publish_event(
                MapEvent(
                    version=self.state.version,
                    kind=event_kind,
                    detail=detail,
                    time_s=self.clock.now,
                )
            )
        if applied:  # for observers: every version of Phi_c, as the query answers it
            self.publish(P.phi_c_versions, self._phi_c_reply())
        return MapUpdateReply(version=self.state.version, applied=applied, detail=detail)

    async def _on_update(
        self, msg: PriorUpdate | DetectionUpdate | GroundImaged
    ) -> MapUpdateReply:
        """One map update. A request id answered before a restart (journaled, `AnswerWindow`)
        gets that answer again, without the sweep's part (the sweep died with the process)."""
        journaled = self.answers.get(current_request_id())
        if journaled is not None:
            reply = MapUpdateReply(
                version=journaled.version,
                applied=journaled.applied,
                detail=brief(f"{journaled.detail} (answered before a restart)", MAX_TEXT),
            )
            if isinstance(msg, DetectionUpdate):  # the sweep's part, on the sweep redone
                self._sweep_part(msg, reply)
            return reply
        if isinstance(msg, PriorUpdate):
            return self._apply_prior(msg)
        if isinstance(msg, GroundImaged):
            return await self._apply_imaged(msg)
        det = msg.detection
        update = detection_from_wire(det)
        where = f"{det.label} at ({update.x:.1f}, {update.y:.1f}) m"
        reply = self._commit(update, "detection", where)
        self._sweep_part(msg, reply)
        if reply.applied:
            self.log.info("detection %s -> version %d", reply.detail, reply.version)
        return reply

    def _sweep_part(self, msg: DetectionUpdate, reply: MapUpdateReply) -> None:
        """A detection's effect on the current sweep's Phi_f: an "unseen" sweep is rebuilt
        when asked again (bl-eto+: a new rock raised Phi_c), a paper sweep is raised in the
        rock's direction (Algorithm 1). Also for a detection answered from the journal after
        a restart, so the redone sweep evolves as it did; never twice to the same sweep."""
        det = msg.detection
        if msg.sweep_id is None or msg.sweep_id != self.sweep_id or self.sweep is None:
            return
        request_id = current_request_id()
        if self.parts[0] != msg.sweep_id:
            self.parts = (msg.sweep_id, set())
        if request_id is not None:
            if request_id in self.parts[1]:  # already in this sweep (this process applied it)
                return
            self.parts[1].add(request_id)
        if self.sweep_kind == "unseen":
            reply.fine_applied = reply.applied
            self.sweep_stale = self.sweep_stale or reply.applied
            reply.detail += "; phi_f to rebuild" if reply.applied else "; phi_f unchanged"
        else:
            yaw, pitch = fine_cell_bearing(det.bearing_yaw, det.bearing_pitch)
            reply.fine_applied = self.sweep.apply_detection(
                yaw, pitch, known_rock=not reply.applied
            )
            reply.detail += "; phi_f raised" if reply.fine_applied else "; phi_f clipped"

    async def _apply_imaged(self, msg: GroundImaged) -> MapUpdateReply:
        """A classified image: its ground joins the seen layer and, with ``miss_factor`` < 1,
        loses information on Phi_c (journaled like any update)."""
        maps = self.config.maps
        dem = self._dem_or_unavailable()
        intr = PinholeIntrinsics.from_dict(msg.intrinsics.model_dump())
        pos, rot = msg.pose.position, msg.pose.R_world_cam

        def footprint() -> tuple[tuple[tuple[int, int], ...], tuple[int, ...]]:
            cells = imaged_cells(dem, pos, rot, intr, maps) if maps.miss_factor < 1.0 else ()
            seen = footprint_cells(dem, pos, rot, intr, maps.seen_grid, maps.miss_range_m)
            return cells, tuple(int(c) for c in seen)

        cells, seen = await asyncio.to_thread(footprint)
        if not cells and not seen:
            return MapUpdateReply(
                version=self.state.version, applied=False, detail="no ground in range"
            )
        update = ImagedRecord(cells=cells, seen=seen, stamp_s=msg.time_s)
        detail = f"{msg.image_id}: {len(cells)} cells" if cells else f"{msg.image_id}: seen"
        return self._commit(update, "imaged", f"{detail}, {len(seen)} seen cells")

    def _apply_prior(self, msg: PriorUpdate) -> MapUpdateReply:
        names = ", ".join(r.name for r in msg.regions)
        reply = self._commit(
            prior_from_wire(msg), "prior", f"prior {msg.prior_id} x{msg.scale:g} in {names}"
        )
        self.log.info("science %s -> version %d", reply.detail, reply.version)
        return reply

    async def _follow_uplink(self, uplink: Subscription[PriorUpdate]) -> None:
        async for _key, prior in uplink:
            try:
                self._apply_prior(prior)
            except ValueError as exc:
                self.log.error("uplinked prior rejected: %s", exc)

    # queries -------------------------------------------------------------------------------
    def _phi_c_reply(self) -> PhiCReply:
        dets = [(d.x, d.y, d.label) for d in self.state.detections if d.applied]
        return PhiCReply(version=self.state.version, phi=self.state.phi_c.copy(), detections=dets)

    async def _on_phi_c(self, req: PhiCRequest) -> PhiCReply:
        reply = self._phi_c_reply()
        if req.kind == "unseen":  # the coverage methods' body map: the seen ground taken out
            reply.phi = await asyncio.to_thread(
                unseen_coarse_map, reply.phi, self.state.seen.copy(), self.config.maps
            )
        return reply

    async def _fetch_dem(self) -> None:
        """The terrain model from the simulator bridge, asked again with a patient backoff
        until it comes; handlers that need it meanwhile answer ``unavailable`` at once. A DEM
        of another workspace is refused for good (`run` ends the process)."""
        cfg = self.config

        async def ask() -> tuple[DEM, Intrinsics | None]:
            reply = await self.call(P.dem, Empty(), timeout=cfg.dem_retry_s)
            check_dem_size(reply.size_m, cfg.maps)
            return DEM(reply.heights, reply.size_m), reply.camera  # malformed: asked again

        try:
            got = await fetch_retrying(
                ask,
                what="the DEM from the simulator bridge",
                log=self.log,
                retry_on=(BusError, ValueError),
                fatal=(WorkspaceMismatch,),
                first_delay_s=cfg.dem_retry_s,
                max_delay_s=cfg.dem_retry_cap_s,
                log_every=30,
            )
        except WorkspaceMismatch as exc:
            self.log.error("DEM refused: %s", exc)
            self._dem_refused = exc
            self._refusal.set()
            return
        dem, self._camera = got.value
        self._dem = dem
        self.log.info(
            "DEM %dx%d received after %.1f s (%d attempts)",
            dem.n,
            dem.n,
            got.elapsed_s,
            got.attempts,
        )

    def _dem_or_unavailable(self) -> DEM:
        if self._dem is None:
            raise Unavailable("the terrain model (DEM) has not arrived from the simulator yet")
        return self._dem

    def _build_sweep(
        self, req: SweepRequest, dem: DEM, state: MapState | None = None
    ) -> tuple[FineSweep, View | None]:
        """Phi_f of a new sweep on ``state`` (default: the map now), by the request's kind
        (and the ground in view if asked)."""
        state = state or self.state
        maps, phi_c = self.config.maps, state.phi_c
        view = None
        if req.kind == "unseen" or req.with_view:
            view = ground_in_view(
                dem,
                req.camera_position,
                req.R_world_body,
                req.body_position,
                maps.seen_grid,
                maps.miss_range_m,
                body_margin_m=maps.view_body_margin_m,
            )
        if req.kind == "unseen":
            assert view is not None
            phi_f = build_unseen_fine_map(phi_c, state.seen, view, maps)
            return FineSweep(phi_f, maps), view
        return FineSweep.build(phi_c, dem, req.camera_position, req.R_world_body, maps), view

    def _view_message(self, view: View, state: MapState | None = None) -> GroundInView:
        maps, state = self.config.maps, state or self.state
        return GroundInView(
            yaw=view.yaw,
            pitch=view.pitch,
            area_m2=np.full(len(view.cells), maps.seen_grid.cell_area_m2),
            phi_c=sample_grid(state.phi_c, maps.size_m, view.points[:, 0], view.points[:, 1]),
            seen=state.seen[view.cells].astype(float),
            range_m=maps.miss_range_m,
        )

    def _mark(self, request_id: str | None, mark: int) -> None:
        """Remember (durably) that ``request_id``'s Phi_f was built at journal position
        ``mark``; the last ``reply_window`` ids are kept."""
        if request_id is None:
            return
        self.marks.pop(request_id, None)
        self.marks[request_id] = mark
        while len(self.marks) > max(1, self.config.bus.reply_window):
            self.marks.pop(next(iter(self.marks)))
        self.phi_f_marks.save({"marks": list(self.marks.items())})

    async def _state_as_of(self, mark: int) -> MapState:
        """The map as it was at journal position ``mark`` (its first ``mark`` records)."""
        records = list(self.journal.replay())[:mark]
        return await asyncio.to_thread(MapState.from_records, records, self.config.maps)

    async def _on_phi_f(self, req: SweepRequest) -> PhiFReply:
        """The sweep's Phi_f: built once per sweep (again after a new rock outdated an "unseen"
        one), at the journal position noted by request id. A query answered before a restart
        (the step an executive redoes) is answered on the map as of that position."""
        request_id = current_request_id()
        want = self.redo.pop(request_id, None) if request_id else None
        then = None if want is None or want == self.records else want
        if (
            req.sweep_id != self.sweep_id
            or self.sweep is None
            or self.sweep_stale
            or (want is not None and self.sweep_mark != want)
        ):
            dem = self._dem_or_unavailable()
            state = None if then is None else await self._state_as_of(then)
            self.sweep, self.sweep_view = await asyncio.to_thread(
                self._build_sweep, req, dem, state
            )
            self.sweep_id, self.sweep_kind = req.sweep_id, req.kind
            self.sweep_stale = False
            self.sweep_mark = self.records if then is None else then
            self.sweep_state = state
            built = then is None  # a rebuild as of before a restart was published then
            if state is not None:
                self.log.info(
                    "phi_f %s: answered as of map version %d (journal record %d), as before "
                    "a restart", req.sweep_id, state.version, then,
                )
        else:
            built = False
        view = self.sweep_view
        if req.with_view and view is None:  # a sweep built without it, asked for it now
            view = await asyncio.to_thread(
                ground_in_view,
                self._dem_or_unavailable(),
                req.camera_position,
                req.R_world_body,
                req.body_position,
                self.config.maps.seen_grid,
                self.config.maps.miss_range_m,
                0.25,
                self.config.maps.view_body_margin_m,
            )
            self.sweep_view = view
        state = self.sweep_state or self.state
        reply = PhiFReply(
            sweep_id=self.sweep_id,
            phi=self.sweep.phi_f.copy(),
            phi_c_version=state.version,
            kind=self.sweep_kind,
            camera=self._camera,
            view=self._view_message(view, state) if req.with_view and view is not None else None,
        )
        if built:  # for observers: each sweep's Phi_f once, as frozen for the sweep (no view)
            self.publish(P.phi_f_sweeps, reply.model_copy(update={"view": None}))
        await asyncio.to_thread(self._mark, request_id, self.sweep_mark)
        return reply
