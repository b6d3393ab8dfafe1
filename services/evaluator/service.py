"""Evaluator: ``python -m services.evaluator``.

Outside the autonomy loop and the ONLY reader of ground truth (``truth`` queryable,
``image_truth`` topic). It listens to the mission (odometry, detections, image labels and
poses, status, the uplinked science prior), maps the ground each image showed on the DEM (off
the event loop), saves Phi_c and draws a Fig. 4-style figure when mission time crosses each of
``figure_minutes`` (querying Phi_c from the map server at that moment), and on `MissionDone`
(the first one that agrees exactly with what it observed; detections and labels count only
with the simulator's evidence of their image, `services.evaluator.evidence`, and what did not
count is listed in the report's ``rejected``) writes ``<out>/report.json`` (scoring in
`services.evaluator.scoring`, metrics over mission time in `services.evaluator.metrics`, the
run's metadata from ``<out>/run.json``), draws the final figures (`services.evaluator.figures`)
and exits 0. If it is stopped before the mission ends it
writes ``<out>/report_partial.json`` instead.

Restartable (issue #14). What it scores from is not kept here but where it is published: every
publisher of these messages logs them first (`common.durable.PublicationLog`). At every start
the evaluator declares its subscriptions, then reads each publisher's history (``*_history``)
and only then takes the live messages, each message once (`common.durable.Receipts`: a page
that overlaps what was heard live, a publisher that redid its work). So a restarted evaluator
rebuilds everything it had heard, and also what was published while it was down. A restart is
known by its own state file (mission id); then it waits for every publisher's history (bounded)
and keeps the figure marks already saved (``fig_*.npz``); a mark crossed while it was down is
taken when it is back (Phi_c of a later moment, as any mark is taken when the evaluator
notices it).
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

from common import runinfo
from common.bus import BusError
from common.coverage import Grid, footprint_cells
from common.durable import Checkpoint, Receipts, read_history
from common.ergodic import Basis
from common.geometry import DEM, PinholeIntrinsics
from common.messages import (
    END_OF_MISSION,
    Detection,
    Empty,
    GroundTruth,
    HistoryRequest,
    ImageLabel,
    ImageTruth,
    MapEvent,
    Message,
    Method,
    MissionDone,
    MissionStatus,
    PhiCReply,
    PhiCRequest,
    PlanEvent,
    PriorUpdate,
    RoverState,
    decode,
)
from common.service import Service, ServiceConfig
from common.wiring import server_of
from common.workspace import WORKSPACE, adopt
from services.evaluator import figures
from services.evaluator.consistency import Observed, disagreements, may_still_land
from services.evaluator.evidence import (
    ALREADY_ACCEPTED,
    DISAGREES,
    REASONS,
    ImageRecord,
    Verdict,
    judge,
    valid_labels,
)
from services.evaluator.metrics import (
    ImagedGround,
    downsample_indices,
    mission_series,
    reference_coefficients,
    series_times,
)
from services.evaluator.scoring import (
    BODY_MARGIN_M,
    BODY_NEAR_M,
    HORIZON_PITCH_DEG,
    PathIntegrator,
    RockScore,
    StrictScore,
    ViewCounts,
    classify_false_views,
    detection_point,
    found_by,
    image_label_accuracy,
    labels_from_detections,
    rocks_from_truth,
    score_rocks,
    score_strict,
)
from services.map_server.maps import CoarseMap, MapConfig


class EvaluatorConfig(ServiceConfig):
    out: str = Field("runs/eval", description="output directory (report.json, figures)")
    method: Method = Field("bl-eto", description="method run")
    seed: int = Field(0, description="world seed of the mission (recorded in the report)")
    minutes: float = Field(
        WORKSPACE.minutes, gt=0.0, description="mission length [min] ([common.workspace] minutes)"
    )
    found_radius_m: float = Field(
        5.0, gt=0.0, description="a rock is found within this [m] (the paper's rule)"
    )
    strict_radius_m: float = Field(
        1.0,
        gt=0.0,
        description="strict score: a rock is found when a detection of its class lies within "
        "this, one detection per rock (about 4x the p90 localisation error, 0.23 m) [m]",
    )
    figure_minutes: list[float] = Field(
        default_factory=lambda: [30.0, 60.0, 90.0],
        description="mission minutes to draw a figure at (those inside the mission) [min]",
    )
    figure_px: int = Field(640, ge=200, le=4000, description="side of a figure's plot [px]")
    series_period_s: float = Field(
        60.0, gt=0.0, description="mission-time period of the metric series (plus the end) [s]"
    )
    identification_range_m: float = Field(
        WORKSPACE.identification_range_m,
        gt=0.0,
        description="ground counts as imaged within this of the camera [m] ([common.workspace] "
        "identification_range_m)",
    )
    evidence_range_m: float = Field(
        15.0,
        gt=0.0,
        description="a detection may find only a rock its image's true camera saw within this: "
        "twice the farthest true detection measured (7.5 m, seed 0, 15 min; beyond the 5 m "
        "identification range) [m]",
    )
    evidence_min_pixels: int = Field(
        20,
        ge=1,
        description="... with at least this much of it visible in that view (the fewest of a "
        "true detection measured: 107 px) [px]",
    )
    evidence_view: Literal["admit", "match"] = Field(
        "admit",
        description="the paper's 5 m score: 'admit' counts a detection if a rock within the "
        "found radius was in its view, then finds every rock within it (the paper's rule, "
        "clean missions unchanged); 'match' lets it find only rocks in its view. The strict "
        "score always matches only rocks in the view",
    )
    footprint_cell_m: float = Field(
        0.25, gt=0.0, description="cell of the imaged-ground grid (must divide the world) [m]"
    )
    ergodic_modes: int = Field(
        10,
        ge=1,
        description="Fourier modes per axis of the realised ergodic metric (as the "
        "coarse planner's n_modes) [-]",
    )
    ergodic_dt_s: float = Field(
        1.0, gt=0.0, description="the path is resampled at this mission-time period for c_k [s]"
    )
    path_step_m: float = Field(
        0.5, gt=0.0, description="the report's path keeps odometry samples this far apart [m]"
    )
    truth_timeout_s: float = Field(
        120.0, gt=0.0, description="wall time to keep asking for ground truth and the DEM [s]"
    )
    request_timeout_s: float = Field(10.0, gt=0.0, description="per truth/phi_c/dem query [s]")
    pose_wait_s: float = Field(
        30.0, ge=0.0, description="wall time to wait for the rover's initial pose at start [s]"
    )
    settle_s: float = Field(
        0.5, ge=0.0, description="wall time to let in-flight messages land after MissionDone [s]"
    )
    in_flight_wait_s: float = Field(
        10.0,
        ge=0.0,
        description="after settle_s, wall time to keep waiting for messages in flight while a "
        "summary reports more than was heard [s]",
    )
    summary_wait_s: float = Field(
        30.0,
        ge=0.0,
        description="after a rejected MissionDone, wall time the mission clock may stand "
        "still with no summary that agrees before the mission is reported as not scored [s]",
    )
    footprint_wait_s: float = Field(
        60.0, gt=0.0, description="wall time to wait for the last image footprints at the end [s]"
    )
    history_wait_s: float = Field(
        60.0,
        ge=0.0,
        description="after a restart: wall time to wait for each publisher's history [s]",
    )

    @model_validator(mode="after")
    def _scored_in_the_workspace(self) -> EvaluatorConfig:
        """The mission length and the identification range are the workspace's."""
        ws = self.workspace
        adopt(
            self,
            {"minutes": ws.minutes, "identification_range_m": ws.identification_range_m},
            "[evaluator]",
        )
        return self


#: Where the evaluator's inputs are logged: history key -> the inputs it reads there.
HISTORIES: dict[str, tuple[str, ...]] = {
    "sim_history": ("odometry", "image_truth"),
    "perception_history": ("image_labels", "detections"),
    "map_history": ("map_events",),
    "executive_history": ("mission_status", "plan_events", "mission_done"),
    "link_history": ("uplink_prior",),
}
#: Inputs logged under another topic (the link logs all it delivers on board as one).
LOGGED_AS = {"uplink_prior": "uplink_all"}


@dataclass
class Snapshot:
    """Phi_c as it stood when mission time crossed a figure mark (or at the end)."""

    name: str
    minute: float
    t_s: float
    phi: np.ndarray | None
    phi_version: int | None

    def entry(self) -> dict[str, Any]:
        """The report's record of it (its Phi_c is in ``<name>.npz``)."""
        return {
            "name": self.name,
            "minute": self.minute,
            "t_s": self.t_s,
            "data": f"{self.name}.npz",
        }


@dataclass(frozen=True)
class PendingImage:
    """An image whose footprint is still to be mapped."""

    time_s: float
    position: np.ndarray
    R_world_cam: np.ndarray
    intrinsics: PinholeIntrinsics


def figure_name(minute: float) -> str:
    """``30`` -> ``fig_030min``; ``7.5`` -> ``fig_007.5min``."""
    return f"fig_{minute:03.0f}min" if float(minute).is_integer() else f"fig_{minute:05.1f}min"


#: report.json ``outcome`` of a mission whose summary contradicts what the evaluator observed.
NOT_SCORED = "not scored: the summary contradicts the observations: "


def outcome(done: MissionDone | None) -> str:
    """``ran its length``, ``aborted: <the executive's reason>``, or ``no summary`` (the
    executive's `MissionDone` never came: the report is partial)."""
    if done is None:
        return "no summary"
    return "ran its length" if done.reason == END_OF_MISSION else f"aborted: {done.reason}"


def _rounded(values: list[float], digits: int = 3) -> list[float]:
    return [round(float(v), digits) for v in values]


class EvaluatorService(Service):
    """Scores one mission against ground truth and draws its figures."""

    name = "evaluator"
    config_type = EvaluatorConfig

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._t0 = time.monotonic()
        self.cfg: EvaluatorConfig = self.config  # type: ignore[assignment]
        self.out = Path(self.cfg.out)
        self.path = PathIntegrator()
        self.odometer_m = 0.0
        self.detections: list[Detection] = []  # every one heard; scored by evidence (judge)
        self.image_truth: dict[str, str] = {}
        self.records: dict[str, ImageRecord] = {}  # the simulator's sealed record per image
        self.labels: list[ImageLabel] = []  # every one heard, in order
        self.status: MissionStatus | None = None
        self.plan_events: list[str] = []
        self.map_events: dict[str, int] = {}
        self.prior: PriorUpdate | None = None
        self.truth: GroundTruth | None = None
        self.done: MissionDone | None = None  # the accepted summary
        # heard (with the monotonic time it was heard), to be judged
        self._summaries: asyncio.Queue[tuple[MissionDone, float]] = asyncio.Queue()
        self.rejected_summaries: list[dict[str, Any]] = []
        self.snapshots: list[Snapshot] = []
        self.figures: list[str] = []
        self._snap_lock = asyncio.Lock()  # a mark's snapshot completes before the final one
        self.imaged: ImagedGround | None = None
        self._pending: asyncio.Queue[PendingImage] = asyncio.Queue()
        self.footprint_cpu_s = 0.0
        self.footprints_mapped = 0
        self.history_missing: list[str] = []  # histories a restarted evaluator could not read
        self.reported = False  # the final report.json is written (this run or a killed one)

    # -- wiring ------------------------------------------------------------------------------
    async def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.receipts = Receipts()
        self.marker = marker = Checkpoint(
            self.state_path("evaluator.checkpoint"), self.cfg.mission_id
        )
        state = marker.load()
        restarted = state is not None
        self.reported = bool(state and state.get("reported"))
        if self.reported:  # final, and it lists what only the first run heard (rejections)
            self.log.warning("restarted after the report was written: keeping it")
            return
        if not restarted:
            marker.save({"started": True})
        self.inputs = {
            "odometry": self._on_odometry,
            "detections": self._on_detection,
            "image_truth": self._on_image_truth,
            "image_labels": self._on_image_label,
            "mission_status": self._on_status,
            "plan_events": self._on_plan,
            "map_events": self._on_map_event,
            "mission_done": self._on_done,
            "uplink_prior": self._on_prior,
        }
        # declared first: from here on nothing published is missed, it waits in the queue
        subs = {attr: self.subscribe(attr) for attr in self.inputs}
        self.spawn(self._fetch_truth(), "ground truth")
        self.spawn(self._map_footprints(), "image footprints")
        if not restarted:  # after a restart the start is in the simulator's history
            await self._initial_pose()
        late = await self._catch_up(restarted)
        held = {name for key_attr in late for name in HISTORIES[key_attr]}
        for attr, handler in self.inputs.items():
            if attr not in held:
                self.spawn(self._consume(subs[attr], handler), f"{attr} listener")
        for key_attr in late:
            self.spawn(self._late_catch_up(key_attr, subs), f"{key_attr} catch-up")
        self.spawn(self._figure_marks(restarted), "figure marks")

    def _take(self, msg: Message, handler: Any) -> None:
        """Hand ``msg`` to ``handler`` the first time it is heard (live or from a history)."""
        if self.receipts.first(msg):
            handler(msg)

    async def _catch_up(self, restarted: bool) -> list[str]:
        """Everything the mission published before the live messages are taken: each
        publisher's history (`HISTORIES`), in publication order. At a first start only the
        publishers already up can have published. After a restart a publisher not up yet is
        late (returned): its history is read once it is up (`_late_catch_up`), after this
        service's token is declared, since the launcher may start it only after that token (a
        whole deployment resumed at once: the executive starts after the evaluator)."""
        late = []
        for key_attr in HISTORIES:
            if not await self.bus.alive(self.keys.alive(server_of(key_attr))):
                if restarted:
                    late.append(key_attr)
                continue  # at a first start: not up yet, it has published nothing
            await self._read_history(key_attr, restarted)
        return late

    async def _late_catch_up(self, key_attr: str, subs: dict[str, Any]) -> None:
        """A late publisher's history, once it is up (``history_wait_s``), then its live
        messages, which waited in their subscriptions meanwhile (publication order kept)."""
        owner = server_of(key_attr)
        if await self.bus.wait_alive([self.keys.alive(owner)], self.cfg.history_wait_s):
            self.log.error("no history from %s: it stayed away", owner)
            self.history_missing.append(owner)
        else:
            await self._read_history(key_attr, True)
        for attr in HISTORIES[key_attr]:
            self.spawn(self._consume(subs[attr], self.inputs[attr]), f"{attr} listener")

    async def _read_history(self, key_attr: str, restarted: bool) -> None:
        """One publisher's history of its `HISTORIES` topics, each entry taken once."""
        types = {p.key: p.msg for p in self.ports if p.kind == "sub"}
        owner, names = server_of(key_attr), HISTORIES[key_attr]
        counts = []
        for name in names:

            async def page(req: HistoryRequest, key_attr: str = key_attr) -> Any:
                return await self.call(key_attr, req, self.cfg.request_timeout_s)

            try:
                entries = await read_history(page, LOGGED_AS.get(name, name))
            except BusError as exc:
                self.log.error("history of %s from %s: %s", name, owner, exc)
                self.history_missing.append(f"{owner}:{name}")
                continue
            entries = [e for e in entries if e.key == self.keys.key(name)]
            expected = types[name]
            assert isinstance(expected, type)  # a subscription takes one message type
            for entry in entries:
                self._take(decode(entry.payload, expected), self.inputs[name])
            counts.append(f"{name} {len(entries)}")
        if restarted or any(not c.endswith(" 0") for c in counts):
            self.log.info("history from %s: %s", owner, ", ".join(counts))

    async def _initial_pose(self) -> None:
        """The rover's pose before the executive moves it (it starts after this token), so the
        path starts where the rover does, whenever the simulator published its first state."""
        deadline = time.monotonic() + self.cfg.pose_wait_s
        while time.monotonic() < deadline:
            try:
                pose = await self.call("pose", Empty(), self.cfg.request_timeout_s)
                self._take(pose, self._on_odometry)
                return
            except BusError as exc:
                self.log.debug("pose not available yet: %s", exc)
                await asyncio.sleep(0.2)
        self.log.warning("no initial pose: the path starts at the first odometry heard")

    async def _consume(self, sub: Any, handler: Any) -> None:
        async for _key, msg in sub:
            self._take(msg, handler)

    def _on_odometry(self, s: RoverState) -> None:
        self.path.add(s.time_s, s.x, s.y)
        self.odometer_m = max(self.odometer_m, s.odometer_m)

    def _on_detection(self, d: Detection) -> None:
        self.detections.append(d)

    def _on_image_truth(self, m: ImageTruth) -> None:
        self.image_truth[m.image_id] = m.label
        self.records[m.image_id] = ImageRecord.of(m)
        intr = PinholeIntrinsics.from_dict(m.intrinsics.model_dump())
        self._pending.put_nowait(PendingImage(m.time_s, m.pose.position, m.pose.R_world_cam, intr))

    def _on_image_label(self, m: ImageLabel) -> None:
        self.labels.append(m)

    def _on_status(self, m: MissionStatus) -> None:
        self.status = m

    def _on_plan(self, m: PlanEvent) -> None:
        self.plan_events.append(m.reason)

    def _on_map_event(self, m: MapEvent) -> None:
        self.map_events[m.kind] = self.map_events.get(m.kind, 0) + 1

    def _on_prior(self, m: PriorUpdate) -> None:
        if self.prior is None:  # version 1 of Phi_c is the first prior on board
            self.prior = m

    def _on_done(self, m: MissionDone) -> None:
        """Judged in the order heard (`_deliberate`); once one is accepted, the rest are not."""
        if self.done is not None:
            self._reject_summary(m, ALREADY_ACCEPTED, [])
            return
        self.log.info("MissionDone heard: %.1f min (%s)", m.time_s / 60.0, m.reason)
        self._summaries.put_nowait((m, time.monotonic()))

    def _reject_summary(self, m: MissionDone, reason: str, problems: list[str]) -> None:
        self.log.error("MissionDone rejected (%s): %s", reason, "; ".join(problems) or "-")
        self.rejected_summaries.append(
            {"reason": reason, "problems": problems, "summary": m.model_dump(mode="json")}
        )

    # -- evidence ----------------------------------------------------------------------------
    def _verdict(self) -> Verdict:
        """Which detections count (`services.evaluator.evidence`); no view rule without
        ground truth (no rock positions)."""
        rocks = [(r.id, r.x, r.y) for r in self.truth.rocks] if self.truth else []
        return judge(
            self.detections,
            self.records,
            self.labels,
            rocks,
            self.cfg.found_radius_m,
            self.cfg.evidence_range_m,
            self.cfg.evidence_min_pixels,
        )

    def _observed(self) -> Observed:
        return Observed(
            images=len(self.image_truth),
            detections=len(self._verdict().admitted),
            clock_s=self.clock.now,
            method=self.cfg.method,
            minutes=self.cfg.minutes,
        )

    async def _deliberate(self) -> list[str]:
        """Accept the first summary heard that agrees with the observations (`self.done`);
        returns []. Zenoh does not tell which session sent one, so any holder of the
        executive's key could: summaries are judged in the order heard, each once
        ``settle_s`` has passed and, while it reports more than was heard, until that has
        landed or ``in_flight_wait_s`` more has passed (a flood of forged ones costs that
        once, not once each, since their waits run at the same time). One that disagrees is
        rejected and the next judged, for as long as the mission clock still moves (a forged
        summary in a live mission is no end). If none agrees and the clock stood still for
        ``summary_wait_s``, the first one heard stands, with its contradictions (the mission
        is not scored)."""
        cfg = self.cfg
        first: tuple[MissionDone, list[str]] | None = None
        pending: deque[tuple[MissionDone, float]] = deque()
        clock, moved = self.clock.now, time.monotonic()
        while True:
            while not self._summaries.empty():
                pending.append(self._summaries.get_nowait())
            if not pending:
                try:
                    wait = None if first is None else 0.5
                    pending.append(await asyncio.wait_for(self._summaries.get(), wait))
                except TimeoutError:
                    assert first is not None
                    if self.clock.now != clock:
                        clock, moved = self.clock.now, time.monotonic()
                    elif time.monotonic() - moved > cfg.summary_wait_s:
                        self.done = first[0]
                        return first[1]
                continue
            m, heard = pending[0]
            now = time.monotonic()
            if now < heard + cfg.settle_s:
                await asyncio.sleep(heard + cfg.settle_s - now)
                continue
            seen = self._observed()
            problems = disagreements(m, seen)
            if not problems:
                self.done = m
                self.log.info("mission done at %.1f min (%s)", m.time_s / 60.0, m.reason)
                for late, _ in list(pending)[1:]:
                    self._reject_summary(late, ALREADY_ACCEPTED, [])
                return []
            if may_still_land(m, seen) and now < heard + cfg.settle_s + cfg.in_flight_wait_s:
                await asyncio.sleep(0.1)
                continue
            pending.popleft()
            self._reject_summary(m, DISAGREES, problems)
            first = first or (m, problems)
            clock, moved = self.clock.now, time.monotonic()

    # -- queries -----------------------------------------------------------------------------
    async def _call_until(self, key: str, what: str) -> Message | None:
        """Ask ``key`` until it answers or ``truth_timeout_s`` of wall time has passed."""
        deadline = time.monotonic() + self.cfg.truth_timeout_s
        delay = 0.2
        while True:
            try:
                return await self.call(key, Empty(), self.cfg.request_timeout_s)
            except BusError as exc:
                if time.monotonic() > deadline:
                    self.log.error("no %s after %.0f s: %s", what, self.cfg.truth_timeout_s, exc)
                    return None
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, 2.0)

    async def _fetch_truth(self) -> GroundTruth | None:
        if self.truth is None:
            self.truth = await self._call_until("truth", "ground truth")  # type: ignore[assignment]
            if self.truth is not None:
                self.log.info(
                    "ground truth: %d rocks, %d regions",
                    len(self.truth.rocks),
                    len(self.truth.regions),
                )
        return self.truth

    async def _phi_c(self) -> PhiCReply | None:
        try:
            return await self.call("phi_c", PhiCRequest(), self.cfg.request_timeout_s)
        except BusError as exc:
            self.log.warning("no Phi_c for the figure (%s): drawing without it", exc)
            return None

    # -- image footprints --------------------------------------------------------------------
    async def _map_footprints(self) -> None:
        """Map every image's footprint on the DEM, in batches, in a worker thread."""
        reply = await self._call_until("dem", "DEM")
        dem: DEM | None = None
        if reply is None:
            self.log.error("no DEM: the imaged-ground metrics will be missing")
        else:
            dem = DEM(reply.heights, reply.size_m)  # type: ignore[attr-defined]
            self.imaged = ImagedGround(Grid(dem.size_m, self.cfg.footprint_cell_m))
        while True:
            batch = [await self._pending.get()]
            while not self._pending.empty():
                batch.append(self._pending.get_nowait())
            try:
                if dem is not None:
                    await asyncio.to_thread(self._add_footprints, dem, batch)
            finally:
                for _ in batch:
                    self._pending.task_done()

    def _add_footprints(self, dem: DEM, batch: list[PendingImage]) -> None:
        """Worker thread: footprints of ``batch`` into `imaged` (its CPU time is measured)."""
        assert self.imaged is not None
        t0 = time.thread_time()
        for img in batch:
            cells = footprint_cells(
                dem,
                img.position,
                img.R_world_cam,
                img.intrinsics,
                self.imaged.grid,
                self.cfg.identification_range_m,
            )
            self.imaged.add(cells, img.time_s)
        self.footprint_cpu_s += time.thread_time() - t0
        self.footprints_mapped += len(batch)

    async def _footprints_done(self) -> None:
        try:
            await asyncio.wait_for(self._pending.join(), self.cfg.footprint_wait_s)
        except TimeoutError:
            self.log.error(
                "%d image footprints still unmapped after %.0f s",
                self._pending.qsize(),
                self.cfg.footprint_wait_s,
            )

    # -- figures -----------------------------------------------------------------------------
    async def _snapshot(self, name: str, minute: float, t_s: float) -> Snapshot:
        phi = await self._phi_c()
        snap = Snapshot(
            name=name,
            minute=minute,
            t_s=t_s,
            phi=None if phi is None else phi.phi,
            phi_version=None if phi is None else phi.version,
        )
        figures.save_snapshot(self.out, name, t_s, snap.phi, snap.phi_version)
        return snap

    async def _figure_marks(self, restarted: bool = False) -> None:
        marks = sorted(m for m in self.cfg.figure_minutes if 0.0 < m <= self.cfg.minutes)
        for m in marks:
            saved = self.out / f"{figure_name(m)}.npz"
            if restarted and saved.exists():  # taken before the restart
                phi, version = figures.load_snapshot(saved)
                self.snapshots.append(Snapshot(figure_name(m), m, m * 60.0, phi, version))
                continue
            await self.clock.wait_until(m * 60.0)
            # the lock also keeps the drawing ahead of the final figures (one render at a time)
            async with self._snap_lock:
                if self.done is not None:
                    return
                snap = await self._snapshot(figure_name(m), m, m * 60.0)
                self.snapshots.append(snap)
                self.log.info("mission time crossed %g min: snapshot %s", m, snap.name)
                if self.truth is not None:
                    await self._draw_mark(snap)

    async def _draw_mark(self, snap: Snapshot) -> None:
        view = self._view(self._score(), self._strict()[0])
        try:
            self.figures += await asyncio.to_thread(
                figures.draw_snapshot, view, snap.entry(), self.out, self.cfg.figure_px
            )
        except Exception:
            self.log.exception("could not draw %s", snap.name)

    # -- report ------------------------------------------------------------------------------
    def _score(self) -> RockScore | None:
        if self.truth is None:
            return None
        v = self._verdict()
        points = [detection_point(d) for d in v.scored]
        seen = v.seen if self.cfg.evidence_view == "match" else None
        return score_rocks(rocks_from_truth(self.truth), points, self.cfg.found_radius_m, seen)

    def _strict(self) -> tuple[StrictScore | None, ViewCounts]:
        """The strict score (`scoring.score_strict`) with the view of every strict-false
        detection (`scoring.classify_false_views`: the body from the odometry where a
        detection's payload does not give it); None without ground truth."""
        if self.truth is None:
            return None, ViewCounts()
        v = self._verdict()
        strict = score_strict(
            rocks_from_truth(self.truth),
            [detection_point(d) for d in v.scored],
            self.cfg.strict_radius_m,
            v.seen,
        )
        views = classify_false_views(strict, self.cfg.identification_range_m, self.path)
        return strict, views

    def _view(self, score: RockScore | None, strict: StrictScore | None = None) -> dict[str, Any]:
        """What the figures show, as the report holds it (`figures.figure_data` reads both);
        with ``strict``, each detection's strict verdict and view and each rock's strict
        finding too."""
        truth, cfg = self.truth, self.cfg
        first = score.first_found_s if score else {}
        strict_first = strict.first_found_s if strict else {}
        strict_dets = strict.detections if strict else []
        kept = downsample_indices(self.path.times, self.path.xy, cfg.path_step_m)
        path = [(self.path.times[i], *self.path.xy[i]) for i in kept]
        return {
            "method": self.done.method if self.done is not None else cfg.method,
            "seed": cfg.seed,
            "size_m": truth.size_m if truth else None,
            "found_radius_m": cfg.found_radius_m,
            "regions": [
                {
                    "name": r.name,
                    "x_min": r.x_min,
                    "x_max": r.x_max,
                    "y_min": r.y_min,
                    "y_max": r.y_max,
                }
                for r in (truth.regions if truth else [])
            ],
            "path": {
                "t_s": _rounded([p[0] for p in path]),
                "x": _rounded([p[1] for p in path]),
                "y": _rounded([p[2] for p in path]),
                "s_m": _rounded([self.path.cumulative_m[i] for i in kept]),
            },
            "detections": [
                {
                    "image_id": d.detection.image_id,
                    "time_s": d.detection.time_s,
                    "label": d.detection.label,
                    "confidence": d.detection.confidence,
                    "x": d.detection.x,
                    "y": d.detection.y,
                    "status": d.status,
                    "rock_id": d.rock_id,
                    "distance_m": d.distance_m,
                    "label_correct": d.label_correct,
                }
                | (
                    {"strict": strict_dets[k].verdict, "view": strict_dets[k].view}
                    if k < len(strict_dets)
                    else {}
                )
                for k, d in enumerate(score.detections if score else [])
            ],
            "rocks": [
                {
                    "id": r.id,
                    "x": r.x,
                    "y": r.y,
                    "kind": r.kind,
                    "found": r.id in first,
                    "first_found_s": first.get(r.id),
                }
                | (
                    {
                        "found_strict": r.id in strict_first,
                        "first_found_strict_s": strict_first.get(r.id),
                    }
                    if strict is not None
                    else {}
                )
                for r in (rocks_from_truth(truth) if truth else [])
            ],
        }

    def _series(
        self, score: RockScore | None, end_s: float, strict: StrictScore | None = None
    ) -> tuple[dict, dict]:
        """The metrics over mission time and how they were measured."""
        cfg, truth = self.cfg, self.truth
        if truth is None:
            return {}, {"error": "no ground truth"}
        size = truth.size_m
        basis = Basis.for_box((size, size), cfg.ergodic_modes)
        if self.prior is not None:
            prior_map = CoarseMap(MapConfig(size_m=size, n_cells=cfg.workspace.cells))
            prior_map.apply_prior(
                [(r.x_min, r.x_max, r.y_min, r.y_max) for r in self.prior.regions],
                self.prior.scale,
            )
            phi = prior_map.phi_c
            reference = f"science prior (Phi_c version 1): x{self.prior.scale:g} in " + ", ".join(
                r.name for r in self.prior.regions
            )
        else:
            phi = np.ones((cfg.workspace.cells, cfg.workspace.cells))
            reference = "uniform (no science prior was heard)"
        imaged = self.imaged or ImagedGround(Grid(size, cfg.footprint_cell_m))
        regions = {
            r.name: imaged.grid.region_mask(r.x_min, r.x_max, r.y_min, r.y_max)
            for r in truth.regions
        }
        t0 = time.thread_time()
        series = mission_series(
            series_times(end_s, cfg.series_period_s),
            (score.first_found_s if score else {}).values(),
            self.path.times,
            self.path.xy,
            basis,
            reference_coefficients(basis, phi),
            imaged,
            regions,
            cfg.ergodic_dt_s,
        )
        self.log.info(
            "metrics: %d image footprints in %.2f s CPU (%.2f ms each), series of %d samples "
            "in %.3f s",
            self.footprints_mapped,
            self.footprint_cpu_s,
            1e3 * self.footprint_cpu_s / max(1, self.footprints_mapped),
            len(series["t_s"]),
            time.thread_time() - t0,
        )
        if self.imaged is None:  # no DEM: no footprint was mapped
            series["imaged_area_m2"] = [None] * len(series["t_s"])
            series["roi_coverage"] = {k: [None] * len(series["t_s"]) for k in regions}
        # the strict count beside the paper's (same grid)
        strict_found = found_by((strict.first_found_s if strict else {}).values(), series["t_s"])
        ordered: dict[str, Any] = {}
        for key, value in series.items():
            ordered[key] = value
            if key == "rocks_found":
                ordered["rocks_found_strict"] = strict_found
        series = ordered
        info = {
            "period_s": cfg.series_period_s,
            "rocks_found": f"rocks with a detection within {cfg.found_radius_m:g} m by t",
            "rocks_found_strict": "maximum one-to-one matching of the rocks to the detections "
            f"by t of the rock's class within {cfg.strict_radius_m:g} m (the strict score)",
            "ergodic_metric": {
                "map": reference,
                "path": f"odometry resampled every {cfg.ergodic_dt_s:g} s of mission time "
                "from t = 0 (uniform in time, linear between samples)",
                "modes": cfg.ergodic_modes,
            },
            "imaged": {
                "range_m": cfg.identification_range_m,
                "cell_m": cfg.footprint_cell_m,
                "rule": "grid cells whose centre's terrain point an image showed within range "
                "(in the frame, not hidden by the DEM)",
                "images_mapped": self.footprints_mapped if self.imaged is not None else 0,
            },
            "path": f"odometry samples at least {cfg.path_step_m:g} m apart, the last sample "
            "before leaving a stop, first and last; s_m: the distance driven by each, "
            "integrated over every odometry sample (as path_length_m)",
        }
        return series, info

    def _run_info(self) -> dict[str, Any]:
        info = runinfo.read(self.out)
        if info is None:  # not started by deploy/up.py: what the evaluator can tell
            info = runinfo.collect(None, self.cfg.seed, self.cfg.method, self.cfg.minutes)
            info["note"] = f"no {runinfo.RUN_FILE} in the output directory: collected here"
        return info

    def report(self, score: RockScore | None, complete: bool) -> dict[str, Any]:
        """The mission report (see the keys below); ``score`` is None without ground truth."""
        done, status, cfg = self.done, self.status, self.cfg
        tm = cfg.time_model
        method = done.method if done is not None else cfg.method
        if done is not None and done.method != cfg.method:
            self.log.warning(
                "executive ran %s, evaluator configured for %s", done.method, cfg.method
            )
        verdict = self._verdict()
        image_labels, refused_labels = valid_labels(self.labels, self.records)
        if image_labels:
            predicted, label_source = image_labels, "image_labels"
        else:
            predicted = labels_from_detections(
                self.image_truth, [detection_point(d) for d in verdict.scored]
            )
            label_source = "detections-fallback"
        labels = image_label_accuracy(self.image_truth, predicted)
        images = len(self.image_truth) or (done.images if done else 0)
        mission_s = done.time_s if done is not None else self.clock.now
        coarse = done.coarse_replans if done else (status.coarse_replans if status else 0)
        fine = done.fine_replans if done else (status.fine_replans if status else 0)
        planning_s = done.planning_s if done is not None else None  # as charged, every plan
        imaging_s = images * tm.capture_classify_s
        driving_s = self.path.length_m / tm.drive_speed_m_s
        other = mission_s - driving_s - imaging_s - planning_s if planning_s is not None else None
        strict, views = self._strict() if score is not None else (None, ViewCounts())
        view = self._view(score, strict)
        series, series_info = self._series(score, mission_s, strict)
        rep: dict[str, Any] = {
            "complete": complete,
            # ran its whole length (else the executive stopped it, and says why: end_reason)
            "outcome": outcome(done),
            "method": method,
            "seed": cfg.seed,
            "minutes": cfg.minutes,
            "mission_time_s": mission_s,
            "end_reason": done.reason if done else None,
            "rocks_total": score.rocks_total if score else None,
            "rocks_found": score.rocks_found if score else None,
            "fraction_found": score.fraction_found if score else None,
            "rocks_found_one_to_one": score.found_one_to_one if score else None,
            "found_radius_m": cfg.found_radius_m,
            "found_rock_ids": score.found_ids if score else [],
            "false_detections": score.false_detections if score else None,
            "unlocalised_detections": score.unlocalised if score else None,
            "rocks_found_strict": strict.rocks_found if strict else None,
            "fraction_found_strict": strict.fraction_found if strict else None,
            "rocks_found_1m": strict.found_position_only if strict else None,
            "strict_radius_m": cfg.strict_radius_m,
            "false_detections_strict": strict.false_detections if strict else None,
            "misclassified_detections": strict.misclassified if strict else None,
            "false_detections_by_view": strict.by_view() if strict else None,
            "strict_info": {
                "rule": f"each rock matched one-to-one (maximum bipartite matching) to a "
                f"detection of its class within {cfg.strict_radius_m:g} m in the ground plane; "
                f"rocks_found_1m: the same with position only; false: no rock of any class "
                f"within {cfg.strict_radius_m:g} m; misclassified: within it of rocks of "
                "another class only",
                "views": "of the strict-false localised detections: body: the ray from the "
                f"camera meets the rover's body box (margin {BODY_MARGIN_M:g} m) or within "
                f"{BODY_NEAR_M:g} m of the body centre in the ground plane; else sky_horizon: "
                f"farther than {cfg.identification_range_m:g} m from the camera or the ray's "
                f"world pitch above {HORIZON_PITCH_DEG:g} deg; else terrain",
                "body_from_payload": views.from_payload,
                "body_from_odometry": views.from_odometry,
                "body_unknown": views.unknown,
                "no_camera": views.no_camera,
            },
            "detections_total": len(verdict.scored),
            "detection_label_correct": (
                sum(1 for d in score.detections if d.label_correct) if score else None
            ),
            "path_length_m": self.path.length_m,
            "odometer_m": self.odometer_m,
            "odometry_samples": len(self.path.times),
            "images": images,
            "images_executive": done.images if done else (status.images if status else None),
            "image_label_accuracy": labels.accuracy,
            "image_label_source": label_source,
            "image_labels_scored": labels.scored,
            "image_labels_missing": labels.missing_prediction,
            "image_label_confusion": labels.confusion,
            "coarse_replans": coarse,
            "fine_replans": fine,
            "coarse_steps": done.coarse_steps if done else (status.coarse_step if status else None),
            "plans_adopted": len(self.plan_events),
            "map_events": dict(self.map_events),
            "time_breakdown_s": {
                "note": "driving = path / cruise speed, an estimate (driving_odometry: time "
                "between odometry samples that moved); imaging = images x the time model's "
                "charge; planning = the mission time the executive charged for its plans "
                "(MissionDone.planning_s; none before the mission is done); other = slews, "
                "turns and the rest",
                "driving": driving_s,
                "driving_odometry": self.path.moving_s,
                "imaging": imaging_s,
                "planning": planning_s,
                "other": other,
            },
            "ergodic_metric": (series.get("ergodic_metric") or [None])[-1],
            "imaged_area_m2": (series.get("imaged_area_m2") or [None])[-1],
            "roi_coverage": {k: v[-1] for k, v in series.get("roi_coverage", {}).items()},
            "wall_s": time.monotonic() - self._t0,
            "figures": list(self.figures),
            "snapshots": [s.entry() for s in self.snapshots],
            "size_m": view["size_m"],
            "regions": view["regions"],
            "detections": view["detections"],
            "rocks": view["rocks"],
            "path": view["path"],
            "series": series,
            "series_info": series_info,
            "history_missing": list(self.history_missing),
            "run": self._run_info(),
            "rejected": self._rejected(verdict, refused_labels),
        }
        return rep

    def _rejected(
        self, verdict: Verdict, labels: list[tuple[ImageLabel, str]]
    ) -> dict[str, Any]:
        """What did not count, each with its reason (`evidence.REASONS`)."""
        return {
            "detections": [
                {
                    "image_id": d.image_id,
                    "time_s": d.time_s,
                    "label": d.label,
                    "position": None if d.position is None else list(d.position),
                    "reason": reason,
                }
                for d, reason in verdict.rejected
            ],
            "image_labels": [
                {"image_id": m.image_id, "time_s": m.time_s, "label": m.label, "reason": reason}
                for m, reason in labels
            ],
            "summaries": list(self.rejected_summaries),
            "reasons": dict(REASONS),
        }

    def _write_json(self, name: str, data: dict[str, Any]) -> Path:
        path = self.out / name
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(path)
        return path

    def _final(self, report: dict[str, Any]) -> Path:
        """Write the final report.json and mark it written: a restart (the process killed
        on its way out) keeps it rather than rebuild it from the histories, which hold
        nothing a forger sent (its rejections would be lost)."""
        path = self._write_json("report.json", report)
        self.marker.save({"started": True, "reported": True})
        return path

    async def run(self) -> None:
        if self.reported:
            return
        problems = await self._deliberate()
        truth = self.truth or await self._fetch_truth()
        if truth is None:
            self._write_json("report_partial.json", self.report(None, complete=False))
            raise RuntimeError("no ground truth: cannot score the mission")
        end_s = max(self.done.time_s if self.done else 0.0, self.clock.now)
        async with self._snap_lock:
            self.snapshots.append(await self._snapshot(figures.FINAL, end_s / 60.0, end_s))
        await self._footprints_done()
        score = self._score()
        assert score is not None and self.done is not None
        ran_length = self.done.reason == END_OF_MISSION
        complete = ran_length and not problems and not self.history_missing
        report = self.report(score, complete=complete)
        report["consistency"] = problems
        if not ran_length:
            self.log.error("the mission was aborted: %s", self.done.reason)
        if problems:
            for problem in problems:
                self.log.error("MissionDone disagrees with what was observed: %s", problem)
            # written, and final: a restart would only find the same contradiction (a crash
            # loop, then a mission that never ends); the outcome and the exit code say it
            report["outcome"] = NOT_SCORED + "; ".join(problems)
            self._final(report)
            self.log.error("the mission summary contradicts the observations: not scored")
            return
        drawn = [n.rsplit(".", 1)[0] for n in self.figures]
        try:  # figures must never cost the report
            self.figures += await asyncio.to_thread(
                figures.draw_all, report, self.out, self.cfg.figure_px, drawn
            )
        except Exception:
            self.log.exception("could not draw the figures")
        report["figures"] = list(self.figures)
        path = self._final(report)
        views = report["false_detections_by_view"] or {}
        self.log.info(
            "found %d/%d rocks (strict, %g m and class: %d), %d false detections (strict: %d; "
            "sky/horizon %d, body %d, terrain %d; %d misclassified), path %.1f m -> %s",
            score.rocks_found,
            score.rocks_total,
            self.cfg.strict_radius_m,
            report["rocks_found_strict"],
            score.false_detections,
            report["false_detections_strict"],
            views.get("sky_horizon", 0),
            views.get("body", 0),
            views.get("terrain", 0),
            report["misclassified_detections"],
            self.path.length_m,
            path,
        )

    async def shutdown(self) -> None:
        if self.done is None and not self.reported:  # stopped before the end
            self._write_json("report_partial.json", self.report(self._score(), complete=False))
            self.log.info("stopped before MissionDone: wrote report_partial.json")
