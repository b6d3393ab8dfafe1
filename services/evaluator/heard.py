"""What the evaluator heard of a mission: every input it scores from, each message taken once.

The service hands each message to one ``on_*`` method (live or from a publisher's history,
`common.durable.Receipts` keeps each once); `services.evaluator.report` and
`services.evaluator.series` read the result. Pure logic: no bus, no asyncio.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from common.messages import (
    Detection,
    GroundTruth,
    ImageLabel,
    ImageTruth,
    MapEvent,
    MissionDone,
    MissionStatus,
    PlanEvent,
    PriorUpdate,
    RoverState,
)
from services.evaluator.evidence import ImageRecord
from services.evaluator.scoring import PathIntegrator


@dataclass
class Heard:
    """The mission as heard: the path, detections, images and their truth, labels, the
    executive's status, plans and summary, map events, the science prior and ground truth."""

    path: PathIntegrator = field(default_factory=PathIntegrator)
    odometer_m: float = 0.0
    detections: list[Detection] = field(default_factory=list)  # every one; scored by evidence
    image_truth: dict[str, str] = field(default_factory=dict)  # image id -> true label
    records: dict[str, ImageRecord] = field(default_factory=dict)  # the simulator's, per image
    labels: list[ImageLabel] = field(default_factory=list)  # every one heard, in order
    status: MissionStatus | None = None
    plan_events: list[str] = field(default_factory=list)
    map_events: dict[str, int] = field(default_factory=dict)
    prior: PriorUpdate | None = None
    truth: GroundTruth | None = None
    done: MissionDone | None = None  # the accepted summary
    rejected_summaries: list[dict[str, Any]] = field(default_factory=list)

    def on_odometry(self, s: RoverState) -> None:
        self.path.add(s.time_s, s.x, s.y)
        self.odometer_m = max(self.odometer_m, s.odometer_m)

    def on_detection(self, d: Detection) -> None:
        self.detections.append(d)

    def on_image_truth(self, m: ImageTruth) -> None:
        self.image_truth[m.image_id] = m.label
        self.records[m.image_id] = ImageRecord.of(m)

    def on_image_label(self, m: ImageLabel) -> None:
        self.labels.append(m)

    def on_status(self, m: MissionStatus) -> None:
        self.status = m

    def on_plan(self, m: PlanEvent) -> None:
        self.plan_events.append(m.reason)

    def on_map_event(self, m: MapEvent) -> None:
        self.map_events[m.kind] = self.map_events.get(m.kind, 0) + 1

    def on_prior(self, m: PriorUpdate) -> None:
        if self.prior is None:  # version 1 of Phi_c is the first prior on board
            self.prior = m

    def reject_summary(self, m: MissionDone, reason: str, problems: list[str]) -> None:
        """A `MissionDone` that does not count, with its reason (`evidence.REASONS`)."""
        self.rejected_summaries.append(
            {"reason": reason, "problems": problems, "summary": m.model_dump(mode="json")}
        )
