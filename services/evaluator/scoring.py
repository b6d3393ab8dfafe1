"""Mission scoring against ground truth (paper Sec. IV, Fig. 4 caption, Table I).

- **Rocks found** (Fig. 4 caption): "we overlay black circles of radius 5 meters atop the true
  locations of the rocks; if a spike in the information map falls within one of these circles,
  it indicates that the corresponding rock was identified." A rock is found when at least one
  detection's world position lies within ``radius_m`` (inclusive) of it in the ground plane
  (x, y); each rock counts once however often it is seen, from the mission time of its first
  such detection (`RockScore.first_found_s`, the series of rocks found so far). Note: under
  this rule one detection between two close rocks finds both; `RockScore.found_one_to_one`
  also gives the stricter count where each detection can find at most one rock (maximum
  bipartite matching).
- **False detections**: detections farther than ``radius_m`` from every rock.
- **Unlocalised detections**: detections with no world position (the ray missed the terrain);
  neither found nor false, reported apart.
- **Path length**: sum of ground-plane distances between consecutive odometry samples [m].
- **Image label accuracy**: fraction of captured images whose predicted label (igneous,
  sedimentary, background) equals the true one (`sim_bridge.labels` rule, via `ImageTruth`).

Pure logic: no bus, no asyncio.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from common.messages import LABELS, Detection, GroundTruth

DetectionStatus = Literal["found", "false", "unlocalised"]

_EPS_M = 1e-9  # a detection at exactly radius_m counts as inside despite rounding [m]


@dataclass(frozen=True)
class Rock:
    """A true rock: ``id``, ground-plane position ``x``, ``y`` [m] and its class."""

    id: int
    x: float
    y: float
    kind: str = "igneous"


@dataclass(frozen=True)
class DetectionPoint:
    """A detection reduced to what scoring needs; ``x``/``y`` [m] are None if unlocalised."""

    image_id: str
    time_s: float
    label: str
    x: float | None
    y: float | None
    confidence: float = 1.0


def rocks_from_truth(truth: GroundTruth) -> list[Rock]:
    return [Rock(r.id, r.x, r.y, r.kind) for r in truth.rocks]


def detection_point(det: Detection) -> DetectionPoint:
    x, y = (det.position[0], det.position[1]) if det.position is not None else (None, None)
    return DetectionPoint(det.image_id, det.time_s, det.label, x, y, det.confidence)


@dataclass
class DetectionScore:
    """One detection's verdict: ``rock_id`` is the nearest rock within the radius, if any."""

    detection: DetectionPoint
    status: DetectionStatus
    rock_id: int | None = None
    distance_m: float | None = None
    label_correct: bool | None = None


@dataclass
class RockScore:
    rocks_total: int
    found_ids: list[int]
    found_one_to_one: int
    detections: list[DetectionScore]
    radius_m: float
    first_found_s: dict[int, float] = field(default_factory=dict)  # rock id -> mission time [s]

    @property
    def rocks_found(self) -> int:
        return len(self.found_ids)

    @property
    def fraction_found(self) -> float:
        return self.rocks_found / self.rocks_total if self.rocks_total else 0.0

    def count(self, status: DetectionStatus) -> int:
        return sum(1 for d in self.detections if d.status == status)

    @property
    def false_detections(self) -> int:
        return self.count("false")

    @property
    def unlocalised(self) -> int:
        return self.count("unlocalised")


def _max_matching(adjacency: Sequence[Sequence[int]], n_right: int) -> int:
    """Size of a maximum bipartite matching (Kuhn's augmenting paths); left i -> right j."""
    match_right = [-1] * n_right

    def augment(i: int, seen: list[bool]) -> bool:
        for j in adjacency[i]:
            if not seen[j]:
                seen[j] = True
                if match_right[j] < 0 or augment(match_right[j], seen):
                    match_right[j] = i
                    return True
        return False

    return sum(augment(i, [False] * n_right) for i in range(len(adjacency)))


def score_rocks(
    rocks: Sequence[Rock], detections: Iterable[DetectionPoint], radius_m: float = 5.0
) -> RockScore:
    """Found rocks, false and unlocalised detections (rule in the module docstring).

    :param rocks: true rocks
    :param detections: localised or unlocalised detections, any order
    :param radius_m: found radius around each rock [m] (paper: 5 m)
    """
    if radius_m <= 0.0:
        raise ValueError(f"radius_m = {radius_m} must be > 0")
    first: dict[int, float] = {}
    scored: list[DetectionScore] = []
    adjacency: list[list[int]] = []
    index = {r.id: k for k, r in enumerate(rocks)}
    for det in detections:
        if det.x is None or det.y is None:
            scored.append(DetectionScore(det, "unlocalised"))
            continue
        near = [(math.hypot(det.x - r.x, det.y - r.y), r) for r in rocks]
        inside = [(d, r) for d, r in near if d <= radius_m + _EPS_M]
        adjacency.append([index[r.id] for _, r in inside])
        if not inside:
            d_min = min((d for d, _ in near), default=None)
            scored.append(DetectionScore(det, "false", None, d_min))
            continue
        for _, r in inside:
            first[r.id] = min(first.get(r.id, math.inf), det.time_s)
        d, nearest = min(inside, key=lambda dr: dr[0])
        scored.append(DetectionScore(det, "found", nearest.id, d, det.label == nearest.kind))
    return RockScore(
        rocks_total=len(rocks),
        found_ids=sorted(first),
        found_one_to_one=_max_matching(adjacency, len(rocks)),
        detections=scored,
        radius_m=radius_m,
        first_found_s=first,
    )


# --------------------------------------------------------------------------------------------
# Path


@dataclass
class PathIntegrator:
    """Path length from odometry: sum of ground-plane steps between consecutive samples.

    Samples are expected in time order; one older than the last is ignored (out-of-order
    delivery), so time never runs back along the path.
    """

    times: list[float] = field(default_factory=list)
    xy: list[tuple[float, float]] = field(default_factory=list)
    length_m: float = 0.0
    moving_s: float = 0.0
    move_eps_m: float = 1e-3

    def add(self, t_s: float, x: float, y: float) -> None:
        """Append an odometry sample at mission time ``t_s`` [s], position ``x``, ``y`` [m]."""
        if self.times and (t_s < self.times[-1] or (t_s, (x, y)) == (self.times[-1], self.xy[-1])):
            return  # out of order, or the same sample again (the initial pose, heard twice)
        if self.xy:
            step = math.hypot(x - self.xy[-1][0], y - self.xy[-1][1])
            self.length_m += step
            if step > self.move_eps_m:
                self.moving_s += t_s - self.times[-1]
        self.times.append(t_s)
        self.xy.append((x, y))

    def until(self, t_s: float) -> list[tuple[float, float]]:
        """The path up to mission time ``t_s`` [s]."""
        return self.xy[: bisect.bisect_right(self.times, t_s)]


def path_length(samples: Iterable[tuple[float, float, float]]) -> float:
    """Path length [m] of ``(t_s, x, y)`` odometry samples (sorted by time first)."""
    integ = PathIntegrator()
    for t, x, y in sorted(samples, key=lambda s: s[0]):
        integ.add(t, x, y)
    return integ.length_m


# --------------------------------------------------------------------------------------------
# Image labels


@dataclass
class LabelScore:
    """Image-label accuracy over the images that have both a true and a predicted label."""

    scored: int
    correct: int
    missing_prediction: int
    missing_truth: int
    confusion: dict[str, dict[str, int]]

    @property
    def accuracy(self) -> float | None:
        return self.correct / self.scored if self.scored else None


def image_label_accuracy(truth: Mapping[str, str], predicted: Mapping[str, str]) -> LabelScore:
    """Compare per-image labels.

    :param truth: image_id -> true label (`ImageTruth`)
    :param predicted: image_id -> predicted label (`ImageLabel`)
    :return: counts and the confusion matrix ``confusion[true][predicted]``
    """
    confusion = {t: dict.fromkeys(LABELS, 0) for t in LABELS}
    scored = correct = 0
    for image_id, label in truth.items():
        guess = predicted.get(image_id)
        if guess is None:
            continue
        scored += 1
        correct += guess == label
        confusion.setdefault(label, dict.fromkeys(LABELS, 0))
        confusion[label][guess] = confusion[label].get(guess, 0) + 1
    return LabelScore(
        scored=scored,
        correct=correct,
        missing_prediction=sum(1 for i in truth if i not in predicted),
        missing_truth=sum(1 for i in predicted if i not in truth),
        confusion=confusion,
    )


def labels_from_detections(
    image_ids: Iterable[str], detections: Iterable[DetectionPoint]
) -> dict[str, str]:
    """Fallback prediction when perception publishes no `ImageLabel`: an image's label is that
    of its (most confident) detection, ``background`` if it has none. Exact only if every image
    classified as a rock yields a `Detection` (localised or not)."""
    best: dict[str, DetectionPoint] = {}
    for det in detections:
        if det.image_id not in best or det.confidence > best[det.image_id].confidence:
            best[det.image_id] = det
    return {i: best[i].label if i in best else "background" for i in image_ids}
