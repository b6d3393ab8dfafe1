"""The evaluator's pure report modules on hand-built missions, without a bus: what was heard
(`services.evaluator.heard`), the metric series and its reference map
(`services.evaluator.series`), and the report (`services.evaluator.report`)."""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from common.coarse_map import CoarseConfig, CoarseMap
from common.coverage import Grid
from common.messages import (
    CameraPose,
    Detection,
    GroundTruth,
    ImageLabel,
    ImageTruth,
    Intrinsics,
    MapEvent,
    MissionDone,
    PriorUpdate,
    Region,
    RockInView,
    RockTruth,
    RoverState,
)
from services.evaluator import report
from services.evaluator.config import EvaluatorConfig
from services.evaluator.evidence import UNKNOWN_IMAGE
from services.evaluator.heard import Heard
from services.evaluator.metrics import ImagedGround
from services.evaluator.series import metric_series, reference_map
from services.map_server.maps import MapState, PriorRecord
from tests.conftest import REPO

CFG = EvaluatorConfig(method="fixed", seed=3, workspace={"minutes": 3.0})
REGIONS = [Region(name="a", x_min=10, x_max=30, y_min=10, y_max=30)]
ROCKS = [
    RockTruth(id=0, x=20, y=20, z=0, kind="igneous", size_m=0.4),
    RockTruth(id=1, x=60, y=60, z=0, kind="sedimentary", size_m=0.3),
]
INTR = Intrinsics(width=64, height=64, fx=64.0, fy=64.0, cx=32.0, cy=32.0)
POSE = CameraPose(
    position=np.array([20.0, 17.0, 1.0]), R_world_cam=np.eye(3), yaw=0.0, pitch=-0.5,
    body_heading=0.0,
)


def sha(image_id: str) -> str:
    return hashlib.sha256(image_id.encode()).hexdigest()


def image(image_id: str, label: str, t: float) -> ImageTruth:
    """A capture whose true camera saw both rocks from 3 m (the view rule holds)."""
    seen = [RockInView(id=r.id, pixels=200, range_m=3.0) for r in ROCKS]
    return ImageTruth(
        image_id=image_id, label=label, time_s=t, pose=POSE, intrinsics=INTR,
        sha256=sha(image_id), in_view=seen,
    )


def detection(image_id: str, t: float, xy: tuple[float, float] | None) -> Detection:
    return Detection(
        image_id=image_id, image_sha256=sha(image_id), time_s=t, label="igneous",
        confidence=0.9, pixel=(10.0, 20.0), position=None if xy is None else (*xy, 0.0),
        bearing_yaw=0.0, bearing_pitch=-0.5, pose=POSE,
    )


def mission(truth: bool = True, prior: bool = True, done: bool = True) -> Heard:
    """A straight 30 m drive along y = 17 m, two images over rock 0, three detections (one
    0.5 m from rock 0, one 40 m from any rock, one from an image never captured)."""
    heard = Heard()
    for i in range(11):
        heard.on_odometry(
            RoverState(time_s=10.0 * i, x=10.0 + 3.0 * i, y=17.0, z=0.0, heading=0.0,
                       odometer_m=3.0 * i, camera_position=np.array([10.0 + 3.0 * i, 17, 1]))
        )
    heard.on_image_truth(image("img1", "igneous", 30.0))
    heard.on_image_truth(image("img2", "background", 60.0))
    heard.on_detection(detection("img1", 30.0, (20.5, 19.8)))
    heard.on_detection(detection("img2", 60.0, (60.0, 20.0)))
    heard.on_detection(detection("forged", 60.0, (60.0, 60.0)))
    for image_id in ("img1", "img2"):
        heard.on_image_label(
            ImageLabel(image_id=image_id, image_sha256=sha(image_id), label="igneous",
                       confidence=0.8, time_s=0.0)
        )
    heard.on_map_event(MapEvent(version=1, kind="detection"))
    heard.on_map_event(MapEvent(version=2, kind="detection"))
    if prior:
        heard.on_prior(PriorUpdate(prior_id="p", regions=REGIONS, scale=50.0))
    if truth:
        heard.truth = GroundTruth(rocks=ROCKS, regions=REGIONS, size_m=100.0)
    if done:
        heard.done = MissionDone(
            time_s=100.0, method="fixed", reason="end of mission", images=2, detections=3,
            coarse_replans=1, fine_replans=0, coarse_steps=4, planning_s=12.0,
        )
    return heard


def assembled(heard: Heard, imaged: ImagedGround | None = None) -> dict:
    score = report.rock_score(heard, CFG)
    strict = report.strict_score(heard, CFG)
    end_s = heard.done.time_s if heard.done else 100.0
    series = metric_series(heard, CFG, score, end_s, strict[0], imaged, 0)
    return report.assemble(
        heard, CFG, score, strict, heard.done is not None, clock_s=100.0, series=series,
        figures=["fig_final.png"], snapshots=[], history_missing=[], run={"seed": 3},
        wall_s=1.0,
    )


def test_heard_keeps_the_first_prior_the_farthest_odometer_and_counts_map_events() -> None:
    heard = mission()
    heard.on_prior(PriorUpdate(prior_id="later", regions=REGIONS, scale=2.0))
    heard.on_odometry(
        RoverState(time_s=200.0, x=40.0, y=17.0, z=0.0, heading=0.0, odometer_m=1.0,
                   camera_position=np.array([40.0, 17.0, 1.0]))
    )
    assert heard.prior is not None and heard.prior.prior_id == "p"
    assert heard.odometer_m == 30.0  # an odometer reading that went back does not count
    assert heard.map_events == {"detection": 2}
    assert math.isclose(heard.path.length_m, 30.0)
    heard.reject_summary(heard.done, "why", ["a problem"])  # type: ignore[arg-type]
    assert heard.rejected_summaries[0]["reason"] == "why"
    assert heard.rejected_summaries[0]["summary"]["planning_s"] == 12.0


def test_the_reference_map_is_the_map_servers_phi_c_version_1() -> None:
    """The evaluator replays the science prior with the map server's own arithmetic."""
    prior = PriorUpdate(prior_id="p", regions=REGIONS, scale=50.0)
    phi, what = reference_map(prior, 100.0, 100)
    state = MapState()
    state.apply(PriorRecord(regions=((10.0, 30.0, 10.0, 30.0),), scale=50.0, prior_id="p"))
    assert state.version == 1 and np.array_equal(phi, state.phi_c)
    assert math.isclose(phi.sum() * 1.0, 1.0)  # a density over 1 m cells
    assert math.isclose(phi[20, 20] / phi[50, 50], 50.0)
    assert "x50" in what and what.endswith(" a")
    uniform, what = reference_map(None, 100.0, 100)
    assert np.all(uniform == uniform[0, 0]) and what.startswith("uniform")
    coarse = CoarseMap(CoarseConfig(size_m=50.0, n_cells=25))
    assert coarse.phi_c.shape == reference_map(prior, 50.0, 25)[0].shape


def test_series_put_the_strict_count_beside_the_papers_and_need_ground_truth() -> None:
    heard = mission()
    score, strict = report.rock_score(heard, CFG), report.strict_score(heard, CFG)[0]
    series, info = metric_series(heard, CFG, score, 100.0, strict, None, 0)
    keys = list(series)
    assert keys[keys.index("rocks_found") + 1] == "rocks_found_strict"
    assert series["t_s"][-1] == 100.0 and series["rocks_found"][-1] == 1
    assert series["rocks_found"] == sorted(series["rocks_found"])  # never falls
    assert series["imaged_area_m2"] == [None] * len(series["t_s"])  # no DEM: nothing mapped
    assert info["imaged"]["images_mapped"] == 0 and "x50" in info["ergodic_metric"]["map"]
    imaged = ImagedGround(Grid(100.0, CFG.footprint_cell_m))
    with_grid, _ = metric_series(heard, CFG, score, 100.0, strict, imaged, 0)
    assert with_grid["imaged_area_m2"][-1] == 0.0
    heard.truth = None
    assert metric_series(heard, CFG, None, 100.0, None, None, 0) == (
        {},
        {"error": "no ground truth"},
    )


def test_the_report_scores_what_the_evidence_admits() -> None:
    rep = assembled(mission())
    json.dumps(rep)  # report.json is plain JSON
    assert rep["outcome"] == "ran its length" and rep["complete"] is True
    assert rep["rocks_total"] == 2 and rep["rocks_found"] == 1 and rep["found_rock_ids"] == [0]
    assert math.isclose(rep["fraction_found"], rep["rocks_found"] / rep["rocks_total"])
    assert rep["detections_total"] == 2  # the forged one does not count ...
    assert [(d["image_id"], d["reason"]) for d in rep["rejected"]["detections"]] == [
        ("forged", UNKNOWN_IMAGE)  # ... and is listed with its reason
    ]
    assert rep["rocks_found_strict"] == 1 and rep["false_detections_strict"] == 1
    assert [d["strict"] for d in rep["detections"]] == ["found", "false"]
    assert [r["found"] for r in rep["rocks"]] == [True, False]
    t = rep["time_breakdown_s"]
    assert math.isclose(t["driving"] + t["imaging"] + t["planning"] + t["other"], 100.0)
    assert rep["image_label_source"] == "image_labels" and rep["image_label_accuracy"] == 0.5
    assert rep["map_events"] == {"detection": 2} and rep["run"] == {"seed": 3}
    assert rep["series"]["rocks_found"][-1] == rep["rocks_found"]
    assert rep["ergodic_metric"] == rep["series"]["ergodic_metric"][-1]
    assert rep["path"]["s_m"][-1] == pytest.approx(rep["path_length_m"], abs=1e-3)
    line = report.summary(rep)
    assert line.startswith("found 1/2 rocks (strict, 1 m and class: 1), 1 false detections")


def test_a_partial_report_without_summary_or_truth() -> None:
    rep = assembled(mission(truth=False, done=False))
    assert rep["outcome"] == "no summary" and rep["complete"] is False
    assert rep["mission_time_s"] == 100.0  # the clock's, no summary gave it
    assert rep["rocks_found"] is None and rep["rocks_found_strict"] is None
    assert rep["series"] == {} and rep["series_info"] == {"error": "no ground truth"}
    assert rep["time_breakdown_s"]["planning"] is None and rep["images"] == 2
    assert report.outcome(
        MissionDone(time_s=1.0, method="fixed", reason="stuck", images=0, detections=0,
                    coarse_replans=0, fine_replans=0, coarse_steps=0, planning_s=0.0)
    ) == "aborted: stuck"


def test_the_report_modules_import_no_bus() -> None:
    """Pure: importing them (in a fresh interpreter) loads neither zenoh, the bus, asyncio
    nor the service shell."""
    code = textwrap.dedent(
        """
        import json, sys
        import common.coarse_map, services.evaluator.heard
        import services.evaluator.report, services.evaluator.series
        print(json.dumps(sorted(sys.modules)))
        """
    )
    child = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True,
        cwd=REPO,
    )
    loaded = json.loads(child.stdout)
    banned = ("zenoh", "asyncio", "common.bus", "common.service", "services.evaluator.service")
    assert [m for m in loaded if m.split(".")[0] in banned or m in banned] == []
