"""Evaluator: ``python -m services.evaluator``.

Outside the autonomy loop and the ONLY reader of ground truth (``truth`` queryable,
``image_truth`` topic). It listens to the mission (odometry, detections, image labels and
poses, status, the uplinked science prior), maps the ground each image showed on the DEM (off
the event loop), saves Phi_c and draws a Fig. 4-style figure when mission time crosses each of
``figure_minutes`` (querying Phi_c from the map server at that moment), and on `MissionDone`
(the first one that agrees exactly with what it observed; detections and labels count only
with the simulator's evidence of their image, `services.evaluator.evidence`, and what did not
count is listed in the report's ``rejected``) writes ``<out>/report.json`` (assembled in
`services.evaluator.report` from what was heard, `services.evaluator.heard`; scoring in
`services.evaluator.scoring`, metrics over mission time in `services.evaluator.series`, the
run's metadata from ``<out>/run.json``), draws the final figures (`services.evaluator.figures`)
and exits 0. If it is stopped before the mission ends it writes ``<out>/report_partial.json``
instead. This module is the shell: subscriptions, histories, queries, timing and files.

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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from common import runinfo
from common.coverage import Grid, footprint_cells
from common.durable import Checkpoint, Receipts, read_history
from common.geometry import DEM, PinholeIntrinsics
from common.messages import (
    END_OF_MISSION,
    Empty,
    GroundTruth,
    HistoryReply,
    HistoryRequest,
    ImageTruth,
    Message,
    MissionDone,
    PhiCReply,
    PhiCRequest,
    RoverState,
)
from common.requests import BusError
from common.service import Service
from common.wiring import Call, Port, Sub, server_of
from common.wiring import EvaluatorPorts as E
from services.evaluator import figures, report
from services.evaluator.config import EvaluatorConfig
from services.evaluator.consistency import Observed, disagreements, may_still_land
from services.evaluator.evidence import ALREADY_ACCEPTED, DISAGREES
from services.evaluator.figures import Snapshot, figure_name
from services.evaluator.heard import Heard
from services.evaluator.metrics import ImagedGround
from services.evaluator.scoring import RockScore, ViewCounts
from services.evaluator.series import metric_series

__all__ = ["EvaluatorConfig", "EvaluatorService"]

M = TypeVar("M", bound=Message)
R = TypeVar("R", bound=Message)

#: A history query (`HISTORIES`).
History = Call[HistoryRequest, HistoryReply]
#: Where the evaluator's inputs are logged: history query -> the inputs it reads there.
HISTORIES: dict[History, tuple[str, ...]] = {
    E.sim_history: ("odometry", "image_truth"),
    E.perception_history: ("image_labels", "detections"),
    E.map_history: ("map_events",),
    E.executive_history: ("mission_status", "plan_events", "mission_done"),
    E.link_history: ("uplink_prior",),
}
#: Inputs logged under another topic (the link logs all it delivers on board as one).
LOGGED_AS = {"uplink_prior": "uplink_all"}


class Listener(Protocol):
    """An input as the catch-up and the listeners see it, whatever its message type."""

    @property
    def port(self) -> Port: ...

    async def listen(self) -> None: ...
    def replay(self, payload: bytes) -> None: ...


class Input(Generic[M]):
    """One input: subscribed at once (nothing published from then on is missed, it waits in
    the queue), heard live (`listen`) or read from a history (`replay`), each message handed
    to ``take`` (which takes it once)."""

    def __init__(self, svc: Service, port: Sub[M], take: Callable[[M], None]) -> None:
        self.port, self.take = port, take
        self.sub = svc.subscribe(port)

    async def listen(self) -> None:
        async for _key, msg in self.sub:
            self.take(msg)

    def replay(self, payload: bytes) -> None:
        self.take(self.port.decode(payload))


@dataclass(frozen=True)
class PendingImage:
    """An image whose footprint is still to be mapped."""

    time_s: float
    position: np.ndarray
    R_world_cam: np.ndarray
    intrinsics: PinholeIntrinsics


class EvaluatorService(Service):
    """Scores one mission against ground truth and draws its figures."""

    name = "evaluator"
    config_type = EvaluatorConfig

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._t0 = time.monotonic()
        self.cfg: EvaluatorConfig = self.config  # type: ignore[assignment]
        self.out = Path(self.cfg.out)
        self.heard = Heard()  # every input, each message once; what the report is made of
        # heard (with the monotonic time it was heard), to be judged
        self._summaries: asyncio.Queue[tuple[MissionDone, float]] = asyncio.Queue()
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
        heard = self.heard
        odometry = self._input(E.odometry, heard.on_odometry)
        inputs: list[Listener] = [  # subscribed first: from here on nothing published is missed
            odometry,
            self._input(E.detections, heard.on_detection),
            self._input(E.image_truth, self._on_image_truth),
            self._input(E.image_labels, heard.on_image_label),
            self._input(E.mission_status, heard.on_status),
            self._input(E.plan_events, heard.on_plan),
            self._input(E.map_events, heard.on_map_event),
            self._input(E.mission_done, self._on_done),
            self._input(E.uplink_prior, heard.on_prior),
        ]
        self.inputs = {i.port.key: i for i in inputs}
        self.spawn(self._fetch_truth(), "ground truth")
        self.spawn(self._map_footprints(), "image footprints")
        if not restarted:  # after a restart the start is in the simulator's history
            await self._initial_pose(odometry)
        late = await self._catch_up(restarted)
        held = {name for history in late for name in HISTORIES[history]}
        for name, listener in self.inputs.items():
            if name not in held:
                self.spawn(listener.listen(), f"{name} listener")
        for history in late:
            self.spawn(self._late_catch_up(history), f"{history.key} catch-up")
        self.spawn(self._figure_marks(restarted), "figure marks")

    def _input(self, port: Sub[M], handler: Callable[[M], None]) -> Input[M]:
        """``port``'s messages, each handed to ``handler`` the first time it is heard (live
        or from a history)."""

        def take(msg: M) -> None:
            if self.receipts.first(msg):
                handler(msg)

        return Input(self, port, take)

    async def _catch_up(self, restarted: bool) -> list[History]:
        """Everything the mission published before the live messages are taken: each
        publisher's history (`HISTORIES`), in publication order. At a first start only the
        publishers already up can have published. After a restart a publisher not up yet is
        late (returned): its history is read once it is up (`_late_catch_up`), after this
        service's token is declared, since the launcher may start it only after that token (a
        whole deployment resumed at once: the executive starts after the evaluator)."""
        late = []
        for history in HISTORIES:
            if not await self.bus.alive(self.keys.alive(server_of(history.key))):
                if restarted:
                    late.append(history)
                continue  # at a first start: not up yet, it has published nothing
            await self._read_history(history, restarted)
        return late

    async def _late_catch_up(self, history: History) -> None:
        """A late publisher's history, once it is up (``history_wait_s``), then its live
        messages, which waited in their subscriptions meanwhile (publication order kept)."""
        owner = server_of(history.key)
        if await self.bus.wait_alive([self.keys.alive(owner)], self.cfg.history_wait_s):
            self.log.error("no history from %s: it stayed away", owner)
            self.history_missing.append(owner)
        else:
            await self._read_history(history, True)
        for name in HISTORIES[history]:
            self.spawn(self.inputs[name].listen(), f"{name} listener")

    async def _read_history(self, history: History, restarted: bool) -> None:
        """One publisher's history of its `HISTORIES` topics, each entry taken once."""
        owner, names = server_of(history.key), HISTORIES[history]
        counts = []
        for name in names:

            async def page(req: HistoryRequest) -> HistoryReply:
                return await self.call(history, req, self.cfg.request_timeout_s)

            try:
                entries = await read_history(page, LOGGED_AS.get(name, name))
            except BusError as exc:
                self.log.error("history of %s from %s: %s", name, owner, exc)
                self.history_missing.append(f"{owner}:{name}")
                continue
            entries = [e for e in entries if e.key == self.keys.key(name)]
            for entry in entries:
                self.inputs[name].replay(entry.payload)
            counts.append(f"{name} {len(entries)}")
        if restarted or any(not c.endswith(" 0") for c in counts):
            self.log.info("history from %s: %s", owner, ", ".join(counts))

    async def _initial_pose(self, odometry: Input[RoverState]) -> None:
        """The rover's pose before the executive moves it (it starts after this token), so the
        path starts where the rover does, whenever the simulator published its first state."""
        deadline = time.monotonic() + self.cfg.pose_wait_s
        while time.monotonic() < deadline:
            try:
                pose = await self.call(E.pose, Empty(), self.cfg.request_timeout_s)
                odometry.take(pose)
                return
            except BusError as exc:
                self.log.debug("pose not available yet: %s", exc)
                await asyncio.sleep(0.2)
        self.log.warning("no initial pose: the path starts at the first odometry heard")

    def _on_image_truth(self, m: ImageTruth) -> None:
        """Heard, and its footprint queued for the worker thread (`_map_footprints`)."""
        self.heard.on_image_truth(m)
        intr = PinholeIntrinsics.from_dict(m.intrinsics.model_dump())
        self._pending.put_nowait(PendingImage(m.time_s, m.pose.position, m.pose.R_world_cam, intr))

    def _on_done(self, m: MissionDone) -> None:
        """Judged in the order heard (`_deliberate`); once one is accepted, the rest are not."""
        if self.heard.done is not None:
            self._reject_summary(m, ALREADY_ACCEPTED, [])
            return
        self.log.info("MissionDone heard: %.1f min (%s)", m.time_s / 60.0, m.reason)
        self._summaries.put_nowait((m, time.monotonic()))

    def _reject_summary(self, m: MissionDone, reason: str, problems: list[str]) -> None:
        self.log.error("MissionDone rejected (%s): %s", reason, "; ".join(problems) or "-")
        self.heard.reject_summary(m, reason, problems)

    # -- evidence ----------------------------------------------------------------------------
    def _observed(self) -> Observed:
        return Observed(
            images=len(self.heard.image_truth),
            detections=len(report.verdict(self.heard, self.cfg).admitted),
            clock_s=self.clock.now,
            method=self.cfg.method,
            minutes=self.cfg.minutes,
        )

    async def _deliberate(self) -> list[str]:
        """Accept the first summary heard that agrees with the observations (`heard.done`);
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
                        self.heard.done = first[0]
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
                self.heard.done = m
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
    async def _call_until(self, port: Call[Empty, R], what: str) -> R | None:
        """Ask ``port`` until it answers or ``truth_timeout_s`` of wall time has passed."""
        deadline = time.monotonic() + self.cfg.truth_timeout_s
        delay = 0.2
        while True:
            try:
                return await self.call(port, Empty(), self.cfg.request_timeout_s)
            except BusError as exc:
                if time.monotonic() > deadline:
                    self.log.error("no %s after %.0f s: %s", what, self.cfg.truth_timeout_s, exc)
                    return None
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, 2.0)

    async def _fetch_truth(self) -> GroundTruth | None:
        if self.heard.truth is None:
            self.heard.truth = await self._call_until(E.truth, "ground truth")
            if self.heard.truth is not None:
                self.log.info(
                    "ground truth: %d rocks, %d regions",
                    len(self.heard.truth.rocks),
                    len(self.heard.truth.regions),
                )
        return self.heard.truth

    async def _phi_c(self) -> PhiCReply | None:
        try:
            return await self.call(E.phi_c, PhiCRequest(), self.cfg.request_timeout_s)
        except BusError as exc:
            self.log.warning("no Phi_c for the figure (%s): drawing without it", exc)
            return None

    # -- image footprints --------------------------------------------------------------------
    async def _map_footprints(self) -> None:
        """Map every image's footprint on the DEM, in batches, in a worker thread."""
        reply = await self._call_until(E.dem, "DEM")
        dem: DEM | None = None
        if reply is None:
            self.log.error("no DEM: the imaged-ground metrics will be missing")
        else:
            dem = DEM(reply.heights, reply.size_m)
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
                if self.heard.done is not None:
                    return
                snap = await self._snapshot(figure_name(m), m, m * 60.0)
                self.snapshots.append(snap)
                self.log.info("mission time crossed %g min: snapshot %s", m, snap.name)
                if self.heard.truth is not None:
                    await self._draw_mark(snap)

    async def _draw_mark(self, snap: Snapshot) -> None:
        strict = report.strict_score(self.heard, self.cfg)[0]
        view = report.figure_view(self.heard, self.cfg, self._score(), strict)
        try:
            self.figures += await asyncio.to_thread(
                figures.draw_snapshot, view, snap.entry(), self.out, self.cfg.figure_px
            )
        except Exception:
            self.log.exception("could not draw %s", snap.name)

    # -- report ------------------------------------------------------------------------------
    def _score(self) -> RockScore | None:
        return report.rock_score(self.heard, self.cfg)

    def report(self, score: RockScore | None, complete: bool) -> dict[str, Any]:
        """The mission report (`report.assemble`); ``score`` is None without ground truth."""
        done, cfg = self.heard.done, self.cfg
        if done is not None and done.method != cfg.method:
            self.log.warning(
                "executive ran %s, evaluator configured for %s", done.method, cfg.method
            )
        mission_s = done.time_s if done is not None else self.clock.now
        strict = report.strict_score(self.heard, cfg) if score is not None else (None, ViewCounts())
        t0 = time.thread_time()
        series = metric_series(
            self.heard, cfg, score, mission_s, strict[0], self.imaged, self.footprints_mapped
        )
        if series[0]:
            self.log.info(
                "metrics: %d image footprints in %.2f s CPU (%.2f ms each), series of %d "
                "samples in %.3f s",
                self.footprints_mapped,
                self.footprint_cpu_s,
                1e3 * self.footprint_cpu_s / max(1, self.footprints_mapped),
                len(series[0]["t_s"]),
                time.thread_time() - t0,
            )
        return report.assemble(
            self.heard,
            cfg,
            score,
            strict,
            complete,
            clock_s=self.clock.now,
            series=series,
            figures=self.figures,
            snapshots=[s.entry() for s in self.snapshots],
            history_missing=self.history_missing,
            run=self._run_info(),
            wall_s=time.monotonic() - self._t0,
        )

    def _run_info(self) -> dict[str, Any]:
        info = runinfo.read(self.out)
        if info is None:  # not started by deploy/up.py: what the evaluator can tell
            info = runinfo.collect(None, self.cfg.seed, self.cfg.method, self.cfg.minutes)
            info["note"] = f"no {runinfo.RUN_FILE} in the output directory: collected here"
        return info

    def _write_json(self, name: str, data: dict[str, Any]) -> Path:
        path = self.out / name
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(path)
        return path

    def _final(self, rep: dict[str, Any]) -> Path:
        """Write the final report.json and mark it written: a restart (the process killed
        on its way out) keeps it rather than rebuild it from the histories, which hold
        nothing a forger sent (its rejections would be lost)."""
        path = self._write_json("report.json", rep)
        self.marker.save({"started": True, "reported": True})
        return path

    async def run(self) -> None:
        if self.reported:
            return
        problems = await self._deliberate()
        truth = self.heard.truth or await self._fetch_truth()
        if truth is None:
            self._write_json("report_partial.json", self.report(None, complete=False))
            raise RuntimeError("no ground truth: cannot score the mission")
        end_s = max(self.heard.done.time_s if self.heard.done else 0.0, self.clock.now)
        async with self._snap_lock:
            self.snapshots.append(await self._snapshot(figures.FINAL, end_s / 60.0, end_s))
        await self._footprints_done()
        score = self._score()
        assert score is not None and self.heard.done is not None
        ran_length = self.heard.done.reason == END_OF_MISSION
        complete = ran_length and not problems and not self.history_missing
        rep = self.report(score, complete=complete)
        rep["consistency"] = problems
        if not ran_length:
            self.log.error("the mission was aborted: %s", self.heard.done.reason)
        if problems:
            for problem in problems:
                self.log.error("MissionDone disagrees with what was observed: %s", problem)
            # written, and final: a restart would only find the same contradiction (a crash
            # loop, then a mission that never ends); the outcome and the exit code say it
            rep["outcome"] = report.NOT_SCORED + "; ".join(problems)
            self._final(rep)
            self.log.error("the mission summary contradicts the observations: not scored")
            return
        drawn = [n.rsplit(".", 1)[0] for n in self.figures]
        try:  # figures must never cost the report
            self.figures += await asyncio.to_thread(
                figures.draw_all, rep, self.out, self.cfg.figure_px, drawn
            )
        except Exception:
            self.log.exception("could not draw the figures")
        rep["figures"] = list(self.figures)
        path = self._final(rep)
        self.log.info("%s -> %s", report.summary(rep), path)

    async def shutdown(self) -> None:
        if self.heard.done is None and not self.reported:  # stopped before the end
            self._write_json("report_partial.json", self.report(self._score(), complete=False))
            self.log.info("stopped before MissionDone: wrote report_partial.json")
