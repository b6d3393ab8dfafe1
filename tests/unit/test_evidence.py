"""Evidence-bound scoring on hand-built cases: a detection counts only if it names a captured
image, carries that image's hash, its image was classified and its rock was in the true view."""

from __future__ import annotations

import numpy as np

from common.messages import (
    CameraPose,
    Detection,
    ImageLabel,
    ImageTruth,
    Intrinsics,
    RockInView,
    image_sha256,
)
from services.evaluator.evidence import (
    NO_HASH,
    NOT_CLASSIFIED,
    NOT_IN_VIEW,
    NOT_RECORDED,
    REASONS,
    UNKNOWN_IMAGE,
    WRONG_HASH,
    ImageRecord,
    judge,
    valid_labels,
)
from services.evaluator.scoring import Rock, detection_point, score_rocks, score_strict

RANGE_M = 5.0
FOUND_M = 5.0
POSE = CameraPose(
    position=np.array([0.0, 0.0, 1.0]), R_world_cam=np.eye(3), yaw=0.0, pitch=0.0,
    body_heading=0.0,
)
INTR = Intrinsics(width=4, height=4, fx=2.0, fy=2.0, cx=2.0, cy=2.0)
RGB = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
SHA = image_sha256(RGB)
#: rock 0 seen at 3 m, rock 1 seen but 10 m away (beyond range), rocks 2 and 3 not seen
ROCKS = [(0, 3.0, 0.0), (1, 10.0, 0.0), (2, 0.0, 12.0), (3, 0.0, 3.0)]


def _truth(image_id: str = "r1-img00001", in_view: list[RockInView] | None = None) -> ImageTruth:
    seen = [RockInView(id=0, pixels=200, range_m=3.0), RockInView(id=1, pixels=20, range_m=10.0)]
    return ImageTruth(
        image_id=image_id, label="igneous", rock_id=0, visible_pixels=200, time_s=1.0,
        pose=POSE, intrinsics=INTR, sha256=SHA, in_view=seen if in_view is None else in_view,
    )


def _det(
    xy: tuple[float, float] = (3.1, 0.0), image_id: str = "r1-img00001", sha: str | None = SHA
) -> Detection:
    return Detection(
        image_id=image_id, image_sha256=sha, time_s=1.0, label="igneous", confidence=0.9,
        pixel=(2.0, 2.0), position=(*xy, 0.0), bearing_yaw=0.0, bearing_pitch=0.0, pose=POSE,
    )


def _label(image_id: str = "r1-img00001", sha: str | None = SHA) -> ImageLabel:
    return ImageLabel(image_id=image_id, image_sha256=sha, label="igneous", confidence=0.9,
                      time_s=1.0)


RECORDS = {"r1-img00001": ImageRecord.of(_truth())}


def _one(det: Detection, labels: list[ImageLabel] | None = None) -> str | None:
    """The reason ``det`` is rejected, None when it is scored."""
    v = judge([det], RECORDS, [_label()] if labels is None else labels, ROCKS, FOUND_M, RANGE_M)
    assert len(v.scored) + len(v.rejected) == 1
    return v.rejected[0][1] if v.rejected else None


def test_a_detection_with_all_its_evidence_is_scored() -> None:
    v = judge([_det()], RECORDS, [_label()], ROCKS, FOUND_M, RANGE_M)
    assert v.rejected == [] and v.scored == v.admitted == [_det()]
    score = score_rocks(
        [Rock(k, x, y) for k, x, y in ROCKS], [detection_point(d) for d in v.scored], FOUND_M,
        v.seen,
    )
    assert score.found_ids == [0]


def test_an_image_the_simulator_never_captured_is_rejected() -> None:
    assert _one(_det(image_id="r1-img99999")) == UNKNOWN_IMAGE


def test_a_wrong_or_missing_hash_is_rejected() -> None:
    assert _one(_det(sha="0" * 64)) == WRONG_HASH
    assert _one(_det(sha=None)) == NO_HASH


def test_an_image_never_classified_is_rejected() -> None:
    assert _one(_det(), labels=[]) == NOT_CLASSIFIED
    # a label of that image with another hash is not its classification
    assert _one(_det(), labels=[_label(sha="1" * 64)]) == NOT_CLASSIFIED


def test_a_rock_out_of_the_true_view_or_beyond_range_is_not_found() -> None:
    assert _one(_det(xy=(0.0, 12.0))) == NOT_IN_VIEW  # rock 2: not seen
    assert _one(_det(xy=(10.0, 0.0))) == NOT_IN_VIEW  # rock 1: seen, but 10 m away
    # far from every rock: a false detection, counted as one (it cannot raise a score)
    assert _one(_det(xy=(50.0, 50.0))) is None


def test_what_the_view_rule_keeps_from_scoring_still_counts_for_the_summary() -> None:
    """A detection with provenance is perception's own, of a real image: the view rule keeps
    it from scoring, but the executive counted it, so the summary's count (`admitted`) holds
    it (a clean mission must not be 'not scored' for its own false detections); a detection
    without provenance counts nowhere."""
    unseen, forged = _det(xy=(0.0, 12.0)), _det(image_id="r1-img09999")
    v = judge([_det(), unseen, forged], RECORDS, [_label()], ROCKS, FOUND_M, RANGE_M)
    assert v.scored == [_det()]
    assert v.admitted == [_det(), unseen]
    assert [r for _, r in v.rejected] == [NOT_IN_VIEW, UNKNOWN_IMAGE]


def test_the_view_bounds_are_range_and_pixels() -> None:
    record = ImageRecord.of(_truth())
    assert record.in_view(5.0) == {0}
    assert record.in_view(20.0) == {0, 1}
    assert record.in_view(20.0, min_pixels=100) == {0}


def test_near_a_seen_and_an_unseen_rock_only_the_seen_one_is_found() -> None:
    """Within 5 m of rock 0 (seen) and rock 3 (not): the detection counts, for rock 0 only."""
    det = _det(xy=(1.5, 1.5))
    v = judge([det], RECORDS, [_label()], ROCKS, FOUND_M, RANGE_M)
    rocks = [Rock(k, x, y) for k, x, y in ROCKS]
    points = [detection_point(d) for d in v.scored]
    assert score_rocks(rocks, points, FOUND_M).found_ids == [0, 3]  # without the evidence
    assert score_rocks(rocks, points, FOUND_M, v.seen).found_ids == [0]
    near3 = [detection_point(_det(xy=(0.2, 2.9)))]  # within 1 m of rock 3 only
    assert score_strict(rocks, near3, 1.0).rocks_found == 1
    assert score_strict(rocks, near3, 1.0, v.seen).rocks_found == 0


def test_a_record_without_evidence_admits_nothing() -> None:
    old = {"r1-img00001": ImageRecord("r1-img00001", None, None)}
    v = judge([_det()], old, [_label()], ROCKS, FOUND_M, RANGE_M)
    assert [r for _, r in v.rejected] == [NOT_RECORDED]


def test_labels_need_the_image_and_its_hash() -> None:
    labels, refused = valid_labels(
        [_label(sha="2" * 64), _label(image_id="r1-img00002"), _label()], RECORDS
    )
    assert labels == {"r1-img00001": "igneous"}
    assert [r for _, r in refused] == [WRONG_HASH, UNKNOWN_IMAGE]


def test_the_hash_is_of_the_bytes_and_the_shape() -> None:
    assert image_sha256(RGB) == image_sha256(RGB.copy())
    changed = RGB.copy()
    changed[0, 0, 0] ^= 1
    assert image_sha256(changed) != SHA
    assert image_sha256(RGB.reshape(2, 8, 3)) != SHA  # same bytes, another image


def test_every_reason_is_explained() -> None:
    for reason in (UNKNOWN_IMAGE, NO_HASH, WRONG_HASH, NOT_CLASSIFIED, NOT_IN_VIEW, NOT_RECORDED):
        assert REASONS[reason]
