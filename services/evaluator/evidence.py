"""Evidence-bound scoring: which detections and labels may count (issue 28, item 1).

The access rules stop every role but perception from publishing a detection; they cannot stop
a process holding perception's key from inventing one. So a detection scores only with
evidence that a forger cannot make up from the seed and the image ids alone:

1. its ``image_id`` names an image the simulator captured (its sealed record, `ImageTruth`,
   which only the simulator publishes and only the evaluator reads);
2. it carries that image's content hash (``image_sha256``: perception hashes the bytes it
   received, the simulator the bytes it sent; `common.messages.image_sha256`);
3. perception classified that image: the evaluator heard its `ImageLabel`, with the same hash;
4. the rock it is matched to was in that image's true view: at least ``min_pixels`` of it
   visible (occlusion and the frame applied) within ``range_m`` of the camera. A detection
   whose position lies within the found radius of rocks only its camera did not see is
   rejected; where it is near seen and unseen rocks, it may find only the seen ones
   (`Verdict.seen` restricts the scoring's matching: always for the strict score; for the
   paper's 5 m score only with the evaluator's ``evidence_view = "match"``, since the
   paper's rule credits every rock within 5 m of a detection, and a clean mission (seed 0,
   15 min) credited a rock 4.5 m from a true detection of its neighbour that way, 343 s
   before a detection of its own).

The view bounds are not the 5 m identification range and the 150 px labelling rule: the 50
true detections of two clean missions (seed 0, 5 and 15 min) saw their rock from up to
7.5 m with at least 107 px visible, so those bounds would take rocks a clean run finds. The
evaluator's defaults, ``evidence_range_m`` = 15 m and ``evidence_min_pixels`` = 20 px, keep
a margin of 2x and 5x; detections forged on real images (a forger who reads the images) at
rocks that a frame held from 20-50 m with 1-10 px visible fall outside them.

Rules 1-3 are the detection's provenance (`provenance`); rule 4 (`NOT_IN_VIEW`) applies to
detections with provenance. A rejected detection does not score: it finds no rock and is not
a false detection. The count the executive's summary must agree with is of the detections
with provenance (`Verdict.admitted`), the view rule's rejections included: perception's own
detections of real images that the view rule keeps from scoring (a false detection near a
rock the camera did not see; 5 of 132 in a clean development mission, seed 62 on worlds that
agree with the prior) must not make a clean mission "not scored". A forger with perception's
key who reads the images and names real ones is therefore caught by the summary (the mission
is reported not scored, its forgeries credit nothing), not absorbed. Labels obey rules 1-3
too: a label without them does not count towards the image-label accuracy.

Pure logic: no bus, no asyncio.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from common.messages import Detection, ImageLabel, ImageTruth

#: Why a detection, a label or a summary was not accepted: reason -> what it means
#: (report.json ``rejected``; docs/security.md lists them too).
UNKNOWN_IMAGE = "unknown image"
NO_HASH = "no image hash"
WRONG_HASH = "wrong image hash"
NOT_CLASSIFIED = "never classified"
NOT_IN_VIEW = "rock not in view"
NOT_RECORDED = "no record of the view"
DISAGREES = "disagrees with the observations"
ALREADY_ACCEPTED = "a summary was already accepted"
REASONS: dict[str, str] = {
    UNKNOWN_IMAGE: "names an image id the simulator never captured",
    NO_HASH: "carries no content hash of its image",
    WRONG_HASH: "carries a content hash other than the simulator's record of that image",
    NOT_CLASSIFIED: "its image was never classified: no label from perception for that image "
    "id with that hash",
    NOT_IN_VIEW: "every rock within the found radius of its position was out of its image's "
    "true view (too few visible pixels, or too far from the camera)",
    NOT_RECORDED: "the simulator's record of its image holds no hash or no view (a record "
    "made before evidence-bound scoring)",
    DISAGREES: "a MissionDone whose counts, clock or method contradict what the evaluator "
    "observed once the messages in flight had landed",
    ALREADY_ACCEPTED: "a MissionDone heard after the evaluator had accepted one",
}


@dataclass(frozen=True)
class ImageRecord:
    """The simulator's sealed record of one capture: content hash and the rocks its true
    camera saw, rock id -> (ground-plane range [m], visible pixels [px]) (None where the
    record holds neither)."""

    image_id: str
    sha256: str | None
    seen: Mapping[int, tuple[float, int]] | None

    @classmethod
    def of(cls, m: ImageTruth) -> ImageRecord:
        seen = None if m.in_view is None else {r.id: (r.range_m, r.pixels) for r in m.in_view}
        return cls(m.image_id, m.sha256, seen)

    def in_view(self, range_m: float, min_pixels: int = 1) -> frozenset[int]:
        """Rocks the true camera saw within ``range_m`` [m] with ``min_pixels`` visible."""
        return frozenset(
            k for k, (d, n) in (self.seen or {}).items() if d <= range_m and n >= min_pixels
        )


def provenance(
    image_id: str,
    sha256: str | None,
    records: Mapping[str, ImageRecord],
    classified: Mapping[str, frozenset[str]] | None = None,
) -> str | None:
    """Why a message about image ``image_id`` with hash ``sha256`` lacks provenance (rules
    1-3 of the module docstring), None when it has it. ``classified``: image id -> the hashes
    of the labels heard for it (None: rule 3 not applied, as for a label itself)."""
    record = records.get(image_id)
    if record is None:
        return UNKNOWN_IMAGE
    if record.sha256 is None or record.seen is None:
        return NOT_RECORDED
    if sha256 is None:
        return NO_HASH
    if sha256 != record.sha256:
        return WRONG_HASH
    if classified is not None and sha256 not in classified.get(image_id, frozenset()):
        return NOT_CLASSIFIED
    return None


@dataclass(frozen=True)
class Verdict:
    """The detections that may count, and the rest with the reason."""

    admitted: list[Detection]  # with provenance (rules 1-3): what the summary must agree with
    scored: list[Detection]  # ... and in the view (rule 4): what scores
    rejected: list[tuple[Detection, str]]
    seen: dict[str, frozenset[int]]  # image id -> rocks seen within range (scored images)


def _near(det: Detection, rocks: Iterable[tuple[int, float, float]], radius_m: float) -> set[int]:
    """Rocks ``(id, x, y)`` within ``radius_m`` of a localised detection [m] (ground plane)."""
    if det.position is None:
        return set()
    x, y = det.position[0], det.position[1]
    return {k for k, rx, ry in rocks if math.hypot(x - rx, y - ry) <= radius_m + 1e-9}


def judge(
    detections: Iterable[Detection],
    records: Mapping[str, ImageRecord],
    labels: Iterable[ImageLabel],
    rocks: Iterable[tuple[int, float, float]],
    found_radius_m: float,
    range_m: float,
    min_pixels: int = 1,
) -> Verdict:
    """Every detection's verdict by the rules of the module docstring; ``rocks`` the true
    rocks ``(id, x, y)`` [m], ``found_radius_m`` the paper's found radius, ``range_m`` and
    ``min_pixels`` the view rule's bounds [m], [px]."""
    classified: dict[str, set[str]] = {}
    for label in labels:
        if label.image_sha256 is not None:
            classified.setdefault(label.image_id, set()).add(label.image_sha256)
    frozen = {k: frozenset(v) for k, v in classified.items()}
    rock_list = list(rocks)
    admitted: list[Detection] = []
    scored: list[Detection] = []
    rejected: list[tuple[Detection, str]] = []
    seen: dict[str, frozenset[int]] = {}
    for det in detections:
        reason = provenance(det.image_id, det.image_sha256, records, frozen)
        if reason is not None:
            rejected.append((det, reason))
            continue
        admitted.append(det)
        view = seen.setdefault(det.image_id, records[det.image_id].in_view(range_m, min_pixels))
        near = _near(det, rock_list, found_radius_m)
        if near and not near & view:
            rejected.append((det, NOT_IN_VIEW))
            continue
        scored.append(det)
    return Verdict(admitted, scored, rejected, seen)


def valid_labels(
    labels: Iterable[ImageLabel], records: Mapping[str, ImageRecord]
) -> tuple[dict[str, str], list[tuple[ImageLabel, str]]]:
    """Image id -> perception's label, from the first label of each image with provenance
    (rules 1-2); the others with the reason (a second one of an image is not listed)."""
    out: dict[str, str] = {}
    rejected: list[tuple[ImageLabel, str]] = []
    for label in labels:
        reason = provenance(label.image_id, label.image_sha256, records)
        if reason is not None:
            rejected.append((label, reason))
        elif label.image_id not in out:
            out[label.image_id] = label.label
    return out, rejected
