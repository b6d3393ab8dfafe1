"""Mission scoring (rocks found, false detections, path, image labels); the study table is
tested in test_study_table.py."""

from __future__ import annotations

import math
import random

import pytest

from services.evaluator.scoring import (
    DetectionPoint,
    PathIntegrator,
    Rock,
    image_label_accuracy,
    labels_from_detections,
    path_length,
    score_rocks,
)


def det(
    x: float | None,
    y: float | None,
    label: str = "igneous",
    image: str = "i",
    t: float = 0.0,
    conf: float = 0.9,
) -> DetectionPoint:
    return DetectionPoint(image, t, label, x, y, conf)


ROCKS = [
    Rock(0, 10.0, 10.0, "igneous"),
    Rock(1, 50.0, 50.0, "sedimentary"),
    Rock(2, 90.0, 20.0, "igneous"),
]


def test_each_rock_counted_once() -> None:
    dets = [det(10.5, 10.0), det(9.0, 11.0), det(10.0, 10.0), det(51.0, 49.0)]
    s = score_rocks(ROCKS, dets, 5.0)
    assert s.rocks_total == 3 and s.rocks_found == 2 and s.found_ids == [0, 1]
    assert s.fraction_found == pytest.approx(2 / 3)
    assert s.false_detections == 0 and s.found_one_to_one == 2


@pytest.mark.parametrize(("d", "found"), [(4.999, True), (5.0, True), (5.001, False)])
def test_radius_edge(d: float, found: bool) -> None:
    s = score_rocks(ROCKS, [det(10.0 + 0.6 * d, 10.0 + 0.8 * d)], 5.0)
    assert (s.rocks_found == 1) is found
    assert s.false_detections == (0 if found else 1)


def test_exact_pythagorean_edge_counts() -> None:
    assert score_rocks(ROCKS, [det(13.0, 14.0)], 5.0).rocks_found == 1  # 3-4-5: d = 5 m


def test_radius_is_configurable() -> None:
    assert score_rocks(ROCKS, [det(17.0, 10.0)], 5.0).rocks_found == 0
    assert score_rocks(ROCKS, [det(17.0, 10.0)], 8.0).rocks_found == 1


def test_false_and_unlocalised_detections() -> None:
    dets = [det(30.0, 30.0), det(None, None), det(10.0, 12.0, "sedimentary"), det(70.0, 80.0)]
    s = score_rocks(ROCKS, dets, 5.0)
    assert s.false_detections == 2 and s.unlocalised == 1 and s.rocks_found == 1
    statuses = [d.status for d in s.detections]
    assert statuses == ["false", "unlocalised", "found", "false"]
    found = s.detections[2]
    assert found.rock_id == 0 and found.distance_m == pytest.approx(2.0)
    assert found.label_correct is False  # sedimentary label on an igneous rock
    assert s.detections[0].distance_m == pytest.approx(math.hypot(20, 20))


def test_one_detection_between_two_rocks_paper_rule_vs_one_to_one() -> None:
    rocks = [Rock(0, 10.0, 10.0), Rock(1, 16.0, 10.0)]
    s = score_rocks(rocks, [det(13.0, 10.0)], 5.0)
    assert s.rocks_found == 2  # inside both circles (Fig. 4 caption's rule)
    assert s.found_one_to_one == 1
    assert s.detections[0].rock_id in (0, 1) and s.false_detections == 0


def test_no_rocks_and_no_detections() -> None:
    assert score_rocks([], [det(1.0, 1.0)]).false_detections == 1
    s = score_rocks(ROCKS, [])
    assert s.rocks_found == 0 and s.fraction_found == 0.0
    with pytest.raises(ValueError):
        score_rocks(ROCKS, [], radius_m=0.0)


def test_first_found_is_the_earliest_detection_within_the_radius() -> None:
    # out of time order; the detection at t = 30 between rocks 0 and a neighbour finds both
    rocks = [*ROCKS, Rock(3, 16.0, 10.0)]
    dets = [
        det(10.0, 11.0, t=50.0),  # rock 0, later
        det(13.0, 10.0, t=30.0),  # 3 m from rock 0 and from rock 3
        det(None, None, t=1.0),  # unlocalised: finds nothing
        det(30.0, 30.0, t=2.0),  # false
        det(50.0, 53.0, t=90.0),  # rock 1
    ]
    s = score_rocks(rocks, dets, 5.0)
    assert s.first_found_s == {0: 30.0, 3: 30.0, 1: 90.0}
    assert sorted(s.first_found_s) == s.found_ids


@pytest.mark.parametrize("seed", range(10))
def test_random_found_matches_brute_force(seed: int) -> None:
    rng = random.Random(seed)
    rocks = [Rock(i, rng.uniform(0, 100), rng.uniform(0, 100)) for i in range(21)]
    dets = [det(rng.uniform(0, 100), rng.uniform(0, 100)) for _ in range(40)]
    s = score_rocks(rocks, dets, 5.0)
    expect = {r.id for r in rocks for d in dets if math.dist((r.x, r.y), (d.x, d.y)) <= 5.0}
    assert set(s.found_ids) == expect == set(s.first_found_s)
    n_false = sum(all(math.dist((r.x, r.y), (d.x, d.y)) > 5.0 for r in rocks) for d in dets)
    assert s.false_detections == n_false
    assert s.found_one_to_one <= min(s.rocks_found, len(dets) - n_false)


def test_path_length_xy_and_ordering() -> None:
    samples = [(0.0, 0.0, 0.0), (1.0, 3.0, 4.0), (2.0, 3.0, 4.0), (3.0, 3.0, 10.0)]
    assert path_length(samples) == pytest.approx(11.0)
    assert path_length(list(reversed(samples))) == pytest.approx(11.0)  # sorted by time
    assert path_length([]) == 0.0 and path_length([(0.0, 5.0, 5.0)]) == 0.0
    integ = PathIntegrator()
    for t, x, y in samples:
        integ.add(t, x, y)
    integ.add(1.5, 100.0, 100.0)  # late, out-of-order sample: ignored
    assert integ.length_m == pytest.approx(11.0)
    assert integ.moving_s == pytest.approx(2.0)  # t 0->1 and 2->3 moved
    assert integ.until(1.0) == [(0.0, 0.0), (3.0, 4.0)]


def test_path_length_of_a_circle() -> None:
    n = 2000
    pts = [
        (float(i), 50 + 10 * math.cos(2 * math.pi * i / n), 50 + 10 * math.sin(2 * math.pi * i / n))
        for i in range(n + 1)
    ]
    assert path_length(pts) == pytest.approx(2 * math.pi * 10, rel=1e-5)


def test_image_label_accuracy() -> None:
    truth = {"a": "igneous", "b": "background", "c": "sedimentary", "d": "background"}
    pred = {"a": "igneous", "b": "igneous", "c": "sedimentary", "x": "background"}
    s = image_label_accuracy(truth, pred)
    assert s.scored == 3 and s.correct == 2 and s.accuracy == pytest.approx(2 / 3)
    assert s.missing_prediction == 1 and s.missing_truth == 1
    assert s.confusion["background"]["igneous"] == 1
    assert s.confusion["igneous"]["igneous"] == 1
    assert image_label_accuracy({}, {}).accuracy is None


def test_labels_from_detections_fallback() -> None:
    dets = [
        det(1, 1, "igneous", "a", conf=0.6),
        det(1, 1, "sedimentary", "a", conf=0.9),
        det(None, None, "igneous", "b"),
    ]
    assert labels_from_detections(["a", "b", "c"], dets) == {
        "a": "sedimentary",
        "b": "igneous",
        "c": "background",
    }
