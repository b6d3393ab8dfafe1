"""Evaluator: ``python -m services.evaluator``.

Outside the autonomy loop and the ONLY reader of ground truth (``truth`` queryable,
``image_truth`` topic). It listens to the mission (odometry, detections, image labels, status),
draws Fig. 4-style figures when mission time crosses each of ``figure_minutes`` (querying Phi_c
from the map server at that moment) and at the end, and on `MissionDone` writes
``<out>/report.json`` (scoring in `services.evaluator.scoring`) and exits 0. If it is stopped
before the mission ends it writes ``<out>/report_partial.json`` instead.
"""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from common.bus import BusError
from common.messages import (
    Detection,
    Empty,
    GroundTruth,
    ImageLabel,
    ImageTruth,
    MapEvent,
    MissionDone,
    MissionStatus,
    PhiCReply,
    PhiCRequest,
    PlanEvent,
    RoverState,
)
from common.service import Service, ServiceConfig
from services.evaluator import figures
from services.evaluator.consistency import Observed, disagreements
from services.evaluator.scoring import (
    DetectionPoint,
    PathIntegrator,
    RockScore,
    detection_point,
    image_label_accuracy,
    labels_from_detections,
    rocks_from_truth,
    score_rocks,
)


class EvaluatorConfig(ServiceConfig):
    out: str = Field("runs/eval", description="output directory (report.json, figures)")
    method: Literal["bl-eto", "fixed", "random"] = Field("bl-eto", description="method run")
    seed: int = Field(0, description="world seed of the mission (recorded in the report)")
    minutes: float = Field(90.0, gt=0.0, description="mission length [min]")
    found_radius_m: float = Field(5.0, gt=0.0, description="a rock is found within this [m]")
    figure_minutes: list[float] = Field(
        default_factory=lambda: [30.0, 60.0, 90.0],
        description="mission minutes to draw a figure at (those inside the mission) [min]",
    )
    figure_px: int = Field(640, ge=200, le=4000, description="side of a figure's plot [px]")
    truth_timeout_s: float = Field(
        120.0, gt=0.0, description="wall time to keep asking for ground truth [s]"
    )
    request_timeout_s: float = Field(10.0, gt=0.0, description="per truth/phi_c query [s]")
    settle_s: float = Field(
        0.5, ge=0.0, description="wall time to let in-flight messages land after MissionDone [s]"
    )


@dataclass
class Snapshot:
    """The mission as it stood when mission time crossed a figure mark."""

    name: str
    minute: float
    t_s: float
    phi: np.ndarray | None
    phi_version: int | None
    path: list[tuple[float, float]]
    detections: list[DetectionPoint]


def figure_name(minute: float) -> str:
    """``30`` -> ``fig_030min``; ``7.5`` -> ``fig_007.5min``."""
    return f"fig_{minute:03.0f}min" if float(minute).is_integer() else f"fig_{minute:05.1f}min"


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
        self.detections: list[DetectionPoint] = []
        self.image_truth: dict[str, str] = {}
        self.image_labels: dict[str, str] = {}
        self.status: MissionStatus | None = None
        self.plan_events: list[str] = []
        self.map_events: dict[str, int] = {}
        self.truth: GroundTruth | None = None
        self.done: MissionDone | None = None
        self._done = asyncio.Event()
        self.snapshots: list[Snapshot] = []
        self.figures: list[str] = []
        self._images: dict[str, np.ndarray] = {}
        self._snap_lock = asyncio.Lock()  # a mark's snapshot completes before the final one

    # -- wiring ------------------------------------------------------------------------------
    async def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        for attr, handler in (
            ("odometry", self._on_odometry),
            ("detections", self._on_detection),
            ("image_truth", self._on_image_truth),
            ("image_labels", self._on_image_label),
            ("mission_status", self._on_status),
            ("plan_events", self._on_plan),
            ("map_events", self._on_map_event),
            ("mission_done", self._on_done),
        ):
            self.spawn(self._consume(self.subscribe(attr), handler), f"{attr} listener")
        self.spawn(self._fetch_truth(), "ground truth")
        self.spawn(self._figure_marks(), "figure marks")

    @staticmethod
    async def _consume(sub: Any, handler: Any) -> None:
        async for _key, msg in sub:
            handler(msg)

    def _on_odometry(self, s: RoverState) -> None:
        self.path.add(s.time_s, s.x, s.y)
        self.odometer_m = max(self.odometer_m, s.odometer_m)

    def _on_detection(self, d: Detection) -> None:
        self.detections.append(detection_point(d))

    def _on_image_truth(self, m: ImageTruth) -> None:
        self.image_truth[m.image_id] = m.label

    def _on_image_label(self, m: ImageLabel) -> None:
        self.image_labels[m.image_id] = m.label

    def _on_status(self, m: MissionStatus) -> None:
        self.status = m

    def _on_plan(self, m: PlanEvent) -> None:
        self.plan_events.append(m.reason)

    def _on_map_event(self, m: MapEvent) -> None:
        self.map_events[m.kind] = self.map_events.get(m.kind, 0) + 1

    def _on_done(self, m: MissionDone) -> None:
        if self.done is None:
            self.done = m
            self.log.info("mission done at %.1f min (%s)", m.time_s / 60.0, m.reason)
            self._done.set()

    # -- queries -----------------------------------------------------------------------------
    async def _fetch_truth(self) -> GroundTruth | None:
        deadline = time.monotonic() + self.cfg.truth_timeout_s
        delay = 0.2
        while self.truth is None:
            try:
                self.truth = await self.call("truth", Empty(), self.cfg.request_timeout_s)
                self.log.info(
                    "ground truth: %d rocks, %d regions",
                    len(self.truth.rocks),
                    len(self.truth.regions),
                )
            except BusError as exc:
                if time.monotonic() > deadline:
                    self.log.error(
                        "no ground truth after %.0f s: %s", self.cfg.truth_timeout_s, exc
                    )
                    return None
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, 2.0)
        return self.truth

    async def _phi_c(self) -> PhiCReply | None:
        try:
            return await self.call("phi_c", PhiCRequest(), self.cfg.request_timeout_s)
        except BusError as exc:
            self.log.warning("no Phi_c for the figure (%s): drawing without it", exc)
            return None

    async def _snapshot(self, name: str, minute: float) -> Snapshot:
        t = minute * 60.0
        phi = await self._phi_c()
        return Snapshot(
            name=name,
            minute=minute,
            t_s=t,
            phi=None if phi is None else phi.phi,
            phi_version=None if phi is None else phi.version,
            path=self.path.until(t),
            detections=[d for d in self.detections if d.time_s <= t],
        )

    async def _figure_marks(self) -> None:
        marks = sorted(m for m in self.cfg.figure_minutes if 0.0 < m <= self.cfg.minutes)
        for m in marks:
            await self.clock.wait_until(m * 60.0)
            async with self._snap_lock:
                if self.done is not None:
                    return
                snap = await self._snapshot(figure_name(m), m)
                self.snapshots.append(snap)
            self.log.info("mission time crossed %g min: snapshot %s", m, snap.name)
            if self.truth is not None:
                try:
                    self._draw(snap)
                except Exception:
                    self.log.exception("could not draw %s", snap.name)

    # -- figures and report ------------------------------------------------------------------
    def _draw(self, snap: Snapshot) -> np.ndarray:
        assert self.truth is not None
        rocks = rocks_from_truth(self.truth)
        score = score_rocks(rocks, snap.detections, self.cfg.found_radius_m)
        dets = [
            (d.detection.x, d.detection.y, d.status == "found")
            for d in score.detections
            if d.status != "unlocalised"
        ]
        length = PathIntegrator()
        for x, y in snap.path:
            length.add(0.0, x, y)
        data = figures.FigureData(
            title=f"t = {snap.minute:.3g} min   {self.cfg.method}   seed {self.cfg.seed}",
            size_m=self.truth.size_m,
            phi=snap.phi,
            path=snap.path,
            rocks=[(r.x, r.y) for r in rocks],
            radius_m=self.cfg.found_radius_m,
            detections=dets,
            regions=[(r.x_min, r.x_max, r.y_min, r.y_max) for r in self.truth.regions],
            lines=[
                f"found {score.rocks_found}/{score.rocks_total} "
                f"({100.0 * score.fraction_found:.0f} %)",
                f"false detections {score.false_detections}",
                f"path {length.length_m:.1f} m",
                f"Phi_c v{snap.phi_version}" if snap.phi is not None else "Phi_c unavailable",
            ],
        )
        img = figures.render(data, self.cfg.figure_px)
        path = figures.write_png(self.out / f"{snap.name}.png", img)
        self.figures.append(path.name)
        self._images[snap.name] = img
        return img

    def _write_panels(self) -> None:
        imgs = self._images
        names = [s.name for s in self.snapshots if s.name in imgs and s.name != "fig_final"]
        final = next((s for s in self.snapshots if s.name == "fig_final"), None)
        last_mark = max((s.t_s for s in self.snapshots if s.name != "fig_final"), default=None)
        if final is not None and (last_mark is None or final.t_s - last_mark > 60.0):
            names.append("fig_final")
        if names:
            path = figures.write_png(
                self.out / "fig_panels.png", figures.side_by_side([imgs[n] for n in names])
            )
            self.figures.append(path.name)

    def report(self, score: RockScore | None, complete: bool) -> dict[str, Any]:
        """The mission report (see the keys below); ``score`` is None without ground truth."""
        done, status, cfg = self.done, self.status, self.cfg
        tm = cfg.time_model
        method = done.method if done is not None else cfg.method
        if done is not None and done.method != cfg.method:
            self.log.warning(
                "executive ran %s, evaluator configured for %s", done.method, cfg.method
            )
        if self.image_labels:
            predicted, label_source = self.image_labels, "image_labels"
        else:
            predicted = labels_from_detections(self.image_truth, self.detections)
            label_source = "detections-fallback"
        labels = image_label_accuracy(self.image_truth, predicted)
        images = len(self.image_truth) or (done.images if done else 0)
        mission_s = done.time_s if done is not None else self.clock.now
        coarse = done.coarse_replans if done else (status.coarse_replans if status else 0)
        fine = done.fine_replans if done else (status.fine_replans if status else 0)
        planning_s = (
            coarse * tm.coarse_plan_s + fine * tm.fine_plan_s if tm.charge == "configured" else None
        )
        imaging_s = images * tm.capture_classify_s
        driving_s = self.path.length_m / tm.drive_speed_m_s
        other = mission_s - driving_s - imaging_s - planning_s if planning_s is not None else None
        rep: dict[str, Any] = {
            "complete": complete,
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
            "detections_total": len(self.detections),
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
                "note": "estimates: driving = path / cruise speed (driving_odometry: time "
                "between odometry samples that moved); imaging and planning from the time "
                "model's configured charges; other = slews, turns and the rest",
                "driving": driving_s,
                "driving_odometry": self.path.moving_s,
                "imaging": imaging_s,
                "planning": planning_s,
                "other": other,
            },
            "wall_s": time.monotonic() - self._t0,
            "figures": list(self.figures),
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
                for d in (score.detections if score else [])
            ],
            "rocks": [
                {
                    "id": r.id,
                    "x": r.x,
                    "y": r.y,
                    "kind": r.kind,
                    "found": bool(score and r.id in score.found_ids),
                }
                for r in (rocks_from_truth(self.truth) if self.truth else [])
            ],
        }
        return rep

    def _write_json(self, name: str, data: dict[str, Any]) -> Path:
        path = self.out / name
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(path)
        return path

    async def run(self) -> None:
        await self._done.wait()
        await asyncio.sleep(self.cfg.settle_s)
        truth = self.truth or await self._fetch_truth()
        if truth is None:
            self._write_json("report_partial.json", self.report(None, complete=False))
            raise RuntimeError("no ground truth: cannot score the mission")
        end_s = max(self.done.time_s if self.done else 0.0, self.clock.now)
        async with self._snap_lock:
            final = await self._snapshot("fig_final", end_s / 60.0)
            final.path, final.detections = list(self.path.xy), list(self.detections)
            self.snapshots.append(final)
        try:  # figures must never cost the report
            for snap in self.snapshots:
                if snap.name not in self._images:
                    self._draw(snap)
            self._write_panels()
        except Exception:
            self.log.exception("could not draw the figures")
        score = score_rocks(rocks_from_truth(truth), self.detections, self.cfg.found_radius_m)
        assert self.done is not None
        problems = disagreements(
            self.done,
            Observed(
                images=len(self.image_truth),
                detections=len(self.detections),
                clock_s=self.clock.now,
                method=self.cfg.method,
                minutes=self.cfg.minutes,
            ),
        )
        report = self.report(score, complete=not problems)
        report["consistency"] = problems
        if problems:
            for problem in problems:
                self.log.error("MissionDone disagrees with what was observed: %s", problem)
            self._write_json("report.json", report)
            raise RuntimeError("the mission summary contradicts the observations: not scored")
        path = self._write_json("report.json", report)
        self.log.info(
            "found %d/%d rocks, %d false detections, path %.1f m -> %s",
            score.rocks_found,
            score.rocks_total,
            score.false_detections,
            self.path.length_m,
            path,
        )

    async def shutdown(self) -> None:
        if self.done is None:  # stopped before the end
            score = None
            if self.truth is not None:
                score = score_rocks(
                    rocks_from_truth(self.truth), self.detections, self.cfg.found_radius_m
                )
            self._write_json("report_partial.json", self.report(score, complete=False))
            self.log.info("stopped before MissionDone: wrote report_partial.json")
