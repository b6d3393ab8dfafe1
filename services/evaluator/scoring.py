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
- **Strict score** (`score_strict`; not the paper's, reported beside it): the 5 m rule credits
  false detections (a camera looking at the sky makes ~18 false detections a mission far from
  any rock, and the 5 m circles credit ~0.9 rocks a mission from them). Here each rock is
  matched one-to-one (maximum bipartite matching) to a detection localised within
  ``strict_radius_m`` of it in the ground plane (default 1 m, about 4x the p90 localisation
  error of a true detection, 0.23 m; median 0.09 m) AND of the rock's class (detection label
  == rock kind). The count with position only (1 m, one-to-one, class ignored) is reported
  too. A detection with no rock of any class within the radius is false (strict); one within
  it of a rock of another class only is misclassified. A rock counts from
  ``first_found_strict_s``: the number of rocks with ``first_found_strict_s <= t`` is the
  maximum matching of the detections with ``time_s <= t`` (`StrictScore.first_found_s`).
- **False detections by view** (`classify_false_views`): each strict-false localised detection
  is ``body`` (its ray from the camera meets the rover's own body box, or it lies within 1 m
  of the body centre in the ground plane), else ``sky_horizon`` (farther than the
  identification range from the camera, or its ray's world pitch above -3 deg: a look at the
  horizon or the sky), else ``terrain``.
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
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from common.messages import LABELS, Detection, GroundTruth
from common.rover_body import segment_meets_body
from common.workspace import WORKSPACE

DetectionStatus = Literal["found", "false", "unlocalised"]
StrictVerdict = Literal["found", "false", "misclassified", "unlocalised"]
FalseView = Literal["sky_horizon", "body", "terrain"]
FALSE_VIEWS: tuple[FalseView, ...] = ("sky_horizon", "body", "terrain")

#: Strict found radius [m]: about 4x the p90 localisation error of a true detection (0.23 m;
#: median 0.09 m): a true detection of the rock falls inside it with a wide margin.
STRICT_RADIUS_M = 1.0
#: A false detection this close to the body centre in the ground plane is the rover [m].
BODY_NEAR_M = 1.0
#: Margin around the body box for the ray test [m] (`common.rover_body.segment_meets_body`).
BODY_MARGIN_M = 0.05
#: A false detection whose ray from the camera rises above this world pitch looks at the
#: horizon or the sky [deg].
HORIZON_PITCH_DEG = -3.0
#: Camera above the body centre [m] (sim_bridge.rover_urdf: the mast's pan and tilt axes
#: 0.75 m above the body centre): the body's height where a payload does not give it.
CAMERA_ABOVE_BODY_M = 0.75

_EPS_M = 1e-9  # a detection at exactly radius_m counts as inside despite rounding [m]


@dataclass(frozen=True)
class Rock:
    """A true rock: ``id``, ground-plane position ``x``, ``y`` [m] and its class."""

    id: int
    x: float
    y: float
    kind: str = "igneous"


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class DetectionPoint:
    """A detection reduced to what scoring needs; ``x``/``y`` [m] are None if unlocalised.

    The view of a false detection (`classify_false_views`) also needs ``z`` [m], the camera
    centre ``camera`` and the body pose at capture (``body_position``, None in payloads made
    before it was added; ``R_world_body`` row by row); all None where not known."""

    image_id: str
    time_s: float
    label: str
    x: float | None
    y: float | None
    confidence: float = 1.0
    z: float | None = None
    camera: Vec3 | None = None
    body_position: Vec3 | None = None
    R_world_body: tuple[Vec3, Vec3, Vec3] | None = None


def rocks_from_truth(truth: GroundTruth) -> list[Rock]:
    return [Rock(r.id, r.x, r.y, r.kind) for r in truth.rocks]


def _vec3(v: object) -> Vec3:
    a = np.asarray(v, dtype=float).reshape(3)
    return (float(a[0]), float(a[1]), float(a[2]))


def detection_point(det: Detection) -> DetectionPoint:
    x, y, z = det.position if det.position is not None else (None, None, None)
    pose = det.pose
    R = np.asarray(pose.R_world_body, dtype=float).reshape(3, 3)
    return DetectionPoint(
        det.image_id,
        det.time_s,
        det.label,
        x,
        y,
        det.confidence,
        z=z,
        camera=_vec3(pose.position),
        body_position=None if pose.body_position is None else _vec3(pose.body_position),
        R_world_body=(_vec3(R[0]), _vec3(R[1]), _vec3(R[2])),
    )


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


def _may_find(seen: Mapping[str, AbstractSet[int]] | None, det: DetectionPoint, rock: Rock) -> bool:
    """Whether ``det`` may find ``rock``: always without ``seen``; else only a rock its
    image's true camera saw (image id -> rock ids; `services.evaluator.evidence`)."""
    return seen is None or rock.id in seen.get(det.image_id, ())


def score_rocks(
    rocks: Sequence[Rock],
    detections: Iterable[DetectionPoint],
    radius_m: float = 5.0,
    seen: Mapping[str, AbstractSet[int]] | None = None,
) -> RockScore:
    """Found rocks, false and unlocalised detections (rule in the module docstring).

    :param rocks: true rocks
    :param detections: localised or unlocalised detections, any order
    :param radius_m: found radius around each rock [m] (paper: 5 m)
    :param seen: image id -> the rocks its true camera saw: a detection finds only those
        (evidence-bound scoring); None: any rock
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
        inside = [(d, r) for d, r in near if d <= radius_m + _EPS_M and _may_find(seen, det, r)]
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
# Strict score: one-to-one, 1 m, of the rock's class


@dataclass
class StrictDetection:
    """One detection's strict verdict (module docstring).

    ``rock_id`` is the nearest rock of the detection's class within the radius (``found``
    only); ``distance_m`` the ground-plane distance to the nearest rock of any class;
    ``view`` is set for ``false`` ones by `classify_false_views` (None where it could not
    tell: no camera position)."""

    detection: DetectionPoint
    verdict: StrictVerdict
    rock_id: int | None = None
    distance_m: float | None = None
    view: FalseView | None = None


@dataclass
class StrictScore:
    """The strict score of a mission (module docstring): rocks matched one-to-one to a
    detection of their class within ``radius_m``."""

    rocks_total: int
    radius_m: float
    first_found_s: dict[int, float]  # matched rock id -> the mission time it counts from [s]
    found_position_only: int  # one-to-one within radius_m, class ignored
    detections: list[StrictDetection]  # in the order given

    @property
    def found_ids(self) -> list[int]:
        return sorted(self.first_found_s)

    @property
    def rocks_found(self) -> int:
        return len(self.first_found_s)

    @property
    def fraction_found(self) -> float:
        return self.rocks_found / self.rocks_total if self.rocks_total else 0.0

    def count(self, verdict: StrictVerdict) -> int:
        return sum(1 for d in self.detections if d.verdict == verdict)

    @property
    def false_detections(self) -> int:
        return self.count("false")

    @property
    def misclassified(self) -> int:
        return self.count("misclassified")

    def by_view(self) -> dict[str, int]:
        """Strict-false detections per view (`FALSE_VIEWS`; those of unknown view left out)."""
        return {v: sum(1 for d in self.detections if d.view == v) for v in FALSE_VIEWS}


def _augment(adjacency: Sequence[Sequence[int]], i: int, match_right: list[int]) -> bool:
    """One augmenting path from left ``i`` (Kuhn), applied to ``match_right`` if found."""
    seen = [False] * len(match_right)

    def visit(k: int) -> bool:
        for j in adjacency[k]:
            if not seen[j]:
                seen[j] = True
                if match_right[j] < 0 or visit(match_right[j]):
                    match_right[j] = k
                    return True
        return False

    return visit(i)


def matched_since(
    adjacency: Sequence[Sequence[int]], times: Sequence[float], n_right: int
) -> dict[int, float]:
    """Right vertex -> the time from which a maximum matching covers it, left vertices added in
    time order (ties in the order given).

    Left ``i`` (time ``times[i]``) may match the right vertices ``adjacency[i]``. Adding left
    vertices one by one and searching one augmenting path from each keeps the matching maximum
    (an augmenting path of the grown graph must start at the new vertex), and augmenting never
    unmatches a right vertex: so the set of matched right vertices only grows, and the number
    matched by time t (values <= t) is the maximum matching of the left vertices with
    ``times <= t``."""
    match_right = [-1] * n_right
    since: dict[int, float] = {}
    for i in sorted(range(len(adjacency)), key=lambda k: times[k]):
        if _augment(adjacency, i, match_right):
            for j in range(n_right):
                if match_right[j] >= 0 and j not in since:
                    since[j] = float(times[i])  # the one vertex this path added
    return since


def score_strict(
    rocks: Sequence[Rock],
    detections: Iterable[DetectionPoint],
    radius_m: float = STRICT_RADIUS_M,
    seen: Mapping[str, AbstractSet[int]] | None = None,
) -> StrictScore:
    """The strict score (module docstring): rocks matched one-to-one to detections of their
    class localised within ``radius_m`` of them in the ground plane.

    :param rocks: true rocks
    :param detections: localised or unlocalised detections, any order
    :param radius_m: strict radius [m]; the default 1 m is about 4x the p90 localisation
        error of a true detection (0.23 m; median 0.09 m)
    :param seen: image id -> the rocks its true camera saw: a detection matches only those
        (evidence-bound scoring); None: any rock
    :return: the matched rocks with the time each counts from, the position-only one-to-one
        count, and a verdict per detection (views are left to `classify_false_views`)
    """
    if radius_m <= 0.0:
        raise ValueError(f"radius_m = {radius_m} must be > 0")
    index = {r.id: k for k, r in enumerate(rocks)}
    scored: list[StrictDetection] = []
    same_class: list[list[int]] = []
    any_class: list[list[int]] = []
    times: list[float] = []
    for det in detections:
        if det.x is None or det.y is None:
            scored.append(StrictDetection(det, "unlocalised"))
            continue
        near = [(math.hypot(det.x - r.x, det.y - r.y), r) for r in rocks]
        inside = [(d, r) for d, r in near if d <= radius_m + _EPS_M and _may_find(seen, det, r)]
        right = [(d, r) for d, r in inside if r.kind == det.label]
        d_min = min((d for d, _ in near), default=None)
        any_class.append([index[r.id] for _, r in inside])
        same_class.append([index[r.id] for _, r in right])
        times.append(det.time_s)
        if right:
            _, nearest = min(right, key=lambda dr: dr[0])
            scored.append(StrictDetection(det, "found", nearest.id, d_min))
        elif inside:
            scored.append(StrictDetection(det, "misclassified", None, d_min))
        else:
            scored.append(StrictDetection(det, "false", None, d_min))
    since = matched_since(same_class, times, len(rocks))
    return StrictScore(
        rocks_total=len(rocks),
        radius_m=radius_m,
        first_found_s={rocks[j].id: t for j, t in since.items()},
        found_position_only=_max_matching(any_class, len(rocks)),
        detections=scored,
    )


def false_view(
    camera: Sequence[float],
    position: Sequence[float],
    body_position: Sequence[float] | None,
    R_world_body: object,
    range_m: float = WORKSPACE.identification_range_m,
) -> FalseView:
    """Where a false detection looked (module docstring): ``body``, ``sky_horizon`` or
    ``terrain``.

    :param camera: camera centre at capture (3,) [m, world]
    :param position: the detection's world position (3,) [m]
    :param body_position: body centre at capture (3,) [m]; None: the body test is skipped
    :param R_world_body: body orientation at capture (3, 3)
    :param range_m: identification range [m] (the evaluator's ``identification_range_m``)
    """
    c = np.asarray(camera, dtype=float).reshape(3)
    p = np.asarray(position, dtype=float).reshape(3)
    if body_position is not None:
        b = np.asarray(body_position, dtype=float).reshape(3)
        R = np.asarray(R_world_body, dtype=float).reshape(3, 3)
        if math.hypot(p[0] - b[0], p[1] - b[1]) <= BODY_NEAR_M or bool(
            segment_meets_body(c, p[None], b, R, margin_m=BODY_MARGIN_M)[0]
        ):
            return "body"
    ray = p - c
    pitch_deg = math.degrees(math.atan2(ray[2], math.hypot(ray[0], ray[1])))
    if float(np.linalg.norm(ray)) > range_m or pitch_deg > HORIZON_PITCH_DEG:
        return "sky_horizon"
    return "terrain"


@dataclass
class ViewCounts:
    """How the body pose of the strict-false detections was known (`classify_false_views`)."""

    from_payload: int = 0  # the detection's own ``pose.body_position``
    from_odometry: int = 0  # the odometry sample nearest in time (older payloads)
    unknown: int = 0  # neither: the body test was skipped
    no_camera: int = 0  # no camera position: no view


def classify_false_views(
    score: StrictScore,
    range_m: float = WORKSPACE.identification_range_m,
    path: PathIntegrator | None = None,
) -> ViewCounts:
    """Set ``view`` on every strict-false localised detection of ``score`` (in place).

    The body pose is the detection's own (``body_position``, ``R_world_body``); where a payload
    has no ``body_position`` (made before it was added), the rover's odometry position nearest
    in time from ``path``, at the camera's height less `CAMERA_ABOVE_BODY_M`. A detection
    without ``z`` (hand-built) is taken on z = 0; one without ``camera`` gets no view.

    :param range_m: identification range [m]: farther from the camera is ``sky_horizon``
    :return: how many took the body pose from where
    """
    counts = ViewCounts()
    for sd in score.detections:
        d = sd.detection
        if sd.verdict != "false" or d.x is None or d.y is None:
            continue
        if d.camera is None:
            counts.no_camera += 1
            continue
        body: Sequence[float] | None = d.body_position
        if body is not None:
            counts.from_payload += 1
        else:
            xy = path.nearest(d.time_s) if path is not None else None
            if xy is None:
                counts.unknown += 1
            else:
                counts.from_odometry += 1
                body = (xy[0], xy[1], d.camera[2] - CAMERA_ABOVE_BODY_M)
        R = d.R_world_body if d.R_world_body is not None else np.eye(3)
        z = d.z if d.z is not None else 0.0
        sd.view = false_view(d.camera, (d.x, d.y, z), body, R, range_m)
    return counts


def found_by(times: Iterable[float], grid: Sequence[float]) -> list[int]:
    """How many of ``times`` are <= each time of ``grid`` (rocks found so far)."""
    found = sorted(times)
    return [bisect.bisect_right(found, t) for t in grid]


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
    #: the length so far at each sample [m] (the figures' path length at a mark)
    cumulative_m: list[float] = field(default_factory=list)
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
        self.cumulative_m.append(self.length_m)

    def until(self, t_s: float) -> list[tuple[float, float]]:
        """The path up to mission time ``t_s`` [s]."""
        return self.xy[: bisect.bisect_right(self.times, t_s)]

    def nearest(self, t_s: float) -> tuple[float, float] | None:
        """The sample nearest in time to ``t_s`` [s] (the earlier on a tie); None if empty."""
        if not self.times:
            return None
        k = bisect.bisect_left(self.times, t_s)
        if k == len(self.times) or (k > 0 and t_s - self.times[k - 1] <= self.times[k] - t_s):
            k -= 1
        return self.xy[k]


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
