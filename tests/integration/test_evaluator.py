"""The evaluator as a process: fake truth / Phi_c / DEM responders, a scripted mission on a real
bus; the report's scores, metric series, path, run metadata and figures."""

from __future__ import annotations

import asyncio
import hashlib
import json
import math
import signal
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np

from common import runinfo
from common.bus import Bus
from common.clock import ClockSource
from common.durable import PublicationLog
from common.geometry import camera_rotation
from common.keys import RoverKeys
from common.messages import (
    CameraPose,
    DemReply,
    Detection,
    Empty,
    GroundTruth,
    HistoryReply,
    HistoryRequest,
    ImageLabel,
    ImageTruth,
    Intrinsics,
    MapEvent,
    Message,
    MissionDone,
    MissionStatus,
    PhiCReply,
    PhiCRequest,
    PlanEvent,
    PriorUpdate,
    Region,
    RockInView,
    RockTruth,
    RoverState,
)
from common.readiness import wait_ready
from services.evaluator import figures
from tests.support.patience import patient

WAIT = patient(20.0)


def sha(image_id: str) -> str:
    """The content hash the scripted simulator and perception agree on for ``image_id``."""
    return hashlib.sha256(image_id.encode()).hexdigest()


#: The scripted images saw every rock of the tests (ids 0-2) from 3 m: the view rule holds.
SAW_ALL = [RockInView(id=k, pixels=200, range_m=3.0) for k in range(3)]


def detection(
    image_id: str,
    t: float,
    xy: tuple[float, float] | None,
    camera: tuple[float, float, float] = (0.0, 0.0, 0.0),
    body: tuple[float, float, float] | None = None,
) -> Detection:
    """A detection on flat ground (z = 0) seen from ``camera``; ``body`` the body centre at
    capture (None: as a payload made before it was added)."""
    pose = CameraPose(
        position=np.array(camera),
        R_world_cam=np.eye(3),
        yaw=0.0,
        pitch=-0.5,
        body_heading=0.0,
        body_position=None if body is None else np.array(body),
    )
    return Detection(
        image_id=image_id,
        image_sha256=sha(image_id),
        time_s=t,
        label="igneous",
        confidence=0.9,
        pixel=(10.0, 20.0),
        position=None if xy is None else (*xy, 0.0),
        bearing_yaw=0.0,
        bearing_pitch=-0.5,
        pose=pose,
    )


# A camera looking straight down from 1 / tan(22.5 deg) m with a 45 deg square frame shows
# the 2 m x 2 m of ground under it: 4 m^2 (tests/unit/test_metrics.py).
DOWN_H = 1.0 / math.tan(math.radians(22.5))
INTRINSICS = Intrinsics(
    width=128,
    height=128,
    fx=64 / math.tan(math.radians(22.5)),
    fy=64 / math.tan(math.radians(22.5)),
    cx=64.0,
    cy=64.0,
)


def image_truth(image_id: str, label: str, t: float, xy: tuple[float, float]) -> ImageTruth:
    pose = CameraPose(
        position=np.array([xy[0], xy[1], DOWN_H]),
        R_world_cam=camera_rotation(np.eye(3), 0.0, -math.pi / 2),
        yaw=0.0,
        pitch=-math.pi / 2,
        body_heading=0.0,
    )
    return ImageTruth(
        image_id=image_id, label=label, time_s=t, pose=pose, intrinsics=INTRINSICS,
        sha256=sha(image_id), in_view=SAW_ALL,
    )


async def test_evaluator_scores_a_scripted_mission(bus: Bus, start_service, tmp_path: Path) -> None:
    keys = RoverKeys("ev1")
    out = tmp_path / "out"
    rocks = [
        RockTruth(id=0, x=20, y=20, z=0, kind="igneous", size_m=0.4),
        RockTruth(id=1, x=60, y=60, z=0, kind="sedimentary", size_m=0.3),
        RockTruth(id=2, x=80, y=10, z=0, kind="igneous", size_m=0.5),
    ]
    regions = [Region(name="a", x_min=10, x_max=30, y_min=10, y_max=30)]
    phi_calls: list[float] = []
    clock = ClockSource(bus, keys)
    phi_marks = asyncio.Queue()

    async def truth(_: Empty) -> GroundTruth:
        return GroundTruth(rocks=rocks, regions=regions, size_m=100.0)

    async def phi_c(_: PhiCRequest) -> PhiCReply:
        phi = np.ones((100, 100))
        phi[10:30, 10:30] *= 50.0
        phi_calls.append(clock.now)
        phi_marks.put_nowait(clock.now)
        return PhiCReply(version=len(phi_calls), phi=phi)

    async def dem(_: Empty) -> DemReply:
        return DemReply(heights=np.zeros((101, 101)), size_m=100.0)

    async def pose(_: Empty) -> RoverState:  # where the scripted path starts
        return RoverState(
            time_s=0.0, x=10.0, y=10.0, z=0.0, heading=0.0, camera_position=np.array([10, 10, 1.0])
        )

    bus.serve(keys.truth, truth, Empty)
    bus.serve(keys.phi_c, phi_c, PhiCRequest)
    bus.serve(keys.pose, pose, Empty)
    bus.serve(keys.dem, dem, Empty)
    out.mkdir()
    runinfo.write(out, {"seed": 7, "written_by": "the test, as deploy/up.py would"})
    proc = start_service(
        "services.evaluator",
        "--set",
        f'out="{out}"',
        "--set",
        "seed=7",
        "--set",
        'method="fixed"',
        "--set",
        "workspace.minutes=3.0",
        "--set",
        "figure_minutes=[1, 2, 9]",
        "--set",
        "figure_px=300",
        "--set",
        "settle_s=0.3",
        rover_id="ev1",
    )
    assert not await wait_ready(bus, keys, ["evaluator"], WAIT), proc.log()
    bus.publish(keys.uplink_prior, PriorUpdate(prior_id="p-ev1", regions=regions, scale=50.0))

    # drive (10,10) -> (40,10) -> (40,50): 30 m + 40 m, odometry every 10 s of mission time
    path = [(10.0 + 3.0 * i, 10.0) for i in range(11)] + [
        (40.0, 10.0 + 4.0 * i) for i in range(1, 11)
    ]
    for i, (x, y) in enumerate(path):
        t = 10.0 * i
        bus.publish(
            keys.odometry,
            RoverState(
                time_s=t,
                x=x,
                y=y,
                z=0.0,
                heading=0.0,
                odometer_m=min(3.0 * i, 30.0) + 4.0 * max(0, i - 10),
                camera_position=np.array([x, y, 1.05]),
            ),
        )
        cam = (x + 0.16, y, 1.05)  # the mast head, 0.75 m above the body centre
        if t == 50.0:
            # 3.6 m from rock 0: found by the 5 m rule, false by the strict one (13 m away)
            bus.publish(keys.detections, detection("img1", t, (22.0, 23.0), cam))
            # rock 0 again, 0.54 m from it and of its class: strictly found too
            bus.publish(keys.detections, detection("img1b", t, (20.5, 19.8), cam))
        if t == 70.0:
            bus.publish(keys.detections, detection("img2", t, (40.0, 40.0), cam))  # false, 31 m
        if t == 90.0:
            # false, 0.5 m behind the body centre (given): the rover itself
            bus.publish(keys.detections, detection("img2", t, (36.5, 10.2), cam, (x, y, 0.3)))
            # false, 2.3 m ahead on flat ground; the body from the odometry
            bus.publish(keys.detections, detection("img3", t, (39.5, 10.0), cam))
            # forged: an image never captured; not counted, listed as rejected
            bus.publish(keys.detections, detection("img9", t, (60.0, 60.0), cam))
        if t == 130.0:
            bus.publish(keys.detections, detection("img3", t, None))  # unlocalised
        clock.set(t)
        if t == 60.0:
            assert await asyncio.wait_for(phi_marks.get(), WAIT) == 60.0  # the 1-min mark
    clock.set(200.0)
    assert await asyncio.wait_for(phi_marks.get(), WAIT) >= 120.0  # the 2-min mark

    # (time, ground under the camera): img1/img1b over rock 0 in region a, img4 out of it
    truth_labels = {
        "img1": ("igneous", 50.0, (20.0, 20.0)),
        "img1b": ("igneous", 50.0, (20.0, 20.0)),
        "img2": ("background", 70.0, (40.0, 40.0)),
        "img3": ("igneous", 130.0, (40.0, 40.0)),
        "img4": ("background", 150.0, (60.0, 80.0)),
    }
    for image_id, (label, t, xy) in truth_labels.items():
        bus.publish(keys.image_truth, image_truth(image_id, label, t, xy))
    predicted = {"img1": "igneous", "img1b": "igneous", "img2": "igneous", "img3": "igneous"}
    for image_id, label in predicted.items():
        bus.publish(
            keys.image_labels,
            ImageLabel(
                image_id=image_id, image_sha256=sha(image_id), label=label, confidence=0.8,
                time_s=0.0,
            ),
        )
    bus.publish(
        keys.mission_done,
        MissionDone(
            time_s=200.0,
            method="fixed",
            reason="end of mission",
            images=5,
            detections=6,
            coarse_replans=3,
            fine_replans=0,
            coarse_steps=20,
            planning_s=25.5,
        ),
    )
    code = await asyncio.to_thread(proc.wait, WAIT)
    assert code == 0, proc.log()
    assert "(strict, 1 m and class: 1)" in proc.log()  # the summary line gives both

    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is True and rep["method"] == "fixed" and rep["seed"] == 7
    assert rep["outcome"] == "ran its length"
    assert rep["minutes"] == 3.0 and rep["mission_time_s"] == 200.0
    assert rep["rocks_total"] == 3 and rep["rocks_found"] == 1 and rep["found_rock_ids"] == [0]
    assert rep["time_breakdown_s"]["planning"] == 25.5  # as charged, not 3 replans x 6 s
    assert abs(rep["fraction_found"] - 1 / 3) < 1e-9
    assert rep["false_detections"] == 3 and rep["unlocalised_detections"] == 1
    assert rep["detections_total"] == 6
    # the strict score beside the paper's
    assert rep["rocks_found_strict"] == 1 and rep["rocks_found_1m"] == 1
    assert abs(rep["fraction_found_strict"] - 1 / 3) < 1e-9 and rep["strict_radius_m"] == 1.0
    assert rep["false_detections_strict"] == 4 and rep["misclassified_detections"] == 0
    assert rep["false_detections_by_view"] == {"sky_horizon": 2, "body": 1, "terrain": 1}
    info = rep["strict_info"]
    assert (info["body_from_payload"], info["body_from_odometry"], info["body_unknown"]) == (
        1,
        3,
        0,
    )
    assert [(d["image_id"], d["reason"]) for d in rep["rejected"]["detections"]] == [
        ("img9", "unknown image")
    ]
    assert rep["rejected"]["summaries"] == [] and rep["consistency"] == []
    # in the order heard: img1, img1b, img2, img2, img3, img3
    assert [d["strict"] for d in rep["detections"]] == [
        "false",
        "found",
        "false",
        "false",
        "false",
        "unlocalised",
    ]
    assert [d["view"] for d in rep["detections"]] == [
        "sky_horizon",
        None,
        "sky_horizon",
        "body",
        "terrain",
        None,
    ]
    assert [r["found_strict"] for r in rep["rocks"]] == [True, False, False]
    assert [r["first_found_strict_s"] for r in rep["rocks"]] == [50.0, None, None]
    assert abs(rep["path_length_m"] - 70.0) < 1e-6 and abs(rep["odometer_m"] - 70.0) < 1e-6
    assert rep["images"] == 5 and rep["image_labels_scored"] == 4
    assert rep["image_label_accuracy"] == 0.75 and rep["image_labels_missing"] == 1
    assert rep["coarse_replans"] == 3 and rep["fine_replans"] == 0
    assert rep["wall_s"] > 0.0
    assert [d["status"] for d in rep["detections"]] == [
        "found",
        "found",
        "false",
        "false",
        "false",
        "unlocalised",
    ]
    assert [r["found"] for r in rep["rocks"]] == [True, False, False]
    assert [r["first_found_s"] for r in rep["rocks"]] == [50.0, None, None]

    # metrics over mission time: every 60 s and the end
    series = rep["series"]
    assert series["t_s"] == [0.0, 60.0, 120.0, 180.0, 200.0]
    assert series["rocks_found"] == [0, 1, 1, 1, 1]
    assert series["rocks_found_strict"] == [0, 1, 1, 1, 1]
    assert list(series)[:3] == ["t_s", "rocks_found", "rocks_found_strict"]
    assert "one-to-one" in rep["series_info"]["rocks_found_strict"]
    assert series["imaged_area_m2"] == [0.0, 4.0, 8.0, 12.0, 12.0]  # (40, 40) twice: once
    assert series["roi_coverage"] == {"a": [0.0, 0.01, 0.01, 0.01, 0.01]}  # 4 of 400 m^2
    assert len(series["ergodic_metric"]) == 5 and all(e > 0 for e in series["ergodic_metric"])
    assert rep["ergodic_metric"] == series["ergodic_metric"][-1]
    assert rep["imaged_area_m2"] == 12.0 and rep["roi_coverage"] == {"a": 0.01}
    assert rep["series_info"]["ergodic_metric"]["map"].startswith("science prior")
    assert rep["series_info"]["imaged"]["images_mapped"] == 5
    # the path, thinned to 0.5 m steps: here every sample (3 m and 4 m apart)
    assert rep["path"]["t_s"] == [10.0 * i for i in range(21)]
    assert list(zip(rep["path"]["x"], rep["path"]["y"], strict=True)) == path
    assert rep["regions"] == [
        {"name": "a", "x_min": 10.0, "x_max": 30.0, "y_min": 10.0, "y_max": 30.0}
    ]
    assert rep["run"] == {"seed": 7, "written_by": "the test, as deploy/up.py would"}
    assert [s["name"] for s in rep["snapshots"]] == ["fig_001min", "fig_002min", "fig_final"]

    assert len(phi_calls) == 3  # 1 min, 2 min (9 min is outside the mission), final
    stems = ("fig_001min", "fig_002min", "fig_final", "fig_panels", "fig_series")
    for name in stems:
        img = cv2.imread(str(out / f"{name}.png"))
        assert img is not None and img.shape[0] > 300, name
        assert (out / f"{name}.svg").stat().st_size > 10_000, name
    assert not (out / "fig_009min.png").exists()
    assert sorted(rep["figures"]) == sorted(f"{s}.{f}" for s in stems for f in ("png", "svg"))
    # what the figures need is beside the report: the command redraws them all
    before = cv2.imread(str(out / "fig_panels.png"))
    (out / "fig_panels.png").unlink()
    assert figures.main([str(out), "--px", "300"]) == 0
    assert np.array_equal(cv2.imread(str(out / "fig_panels.png")), before)


async def test_evaluator_refuses_a_summary_that_contradicts_what_it_saw(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """The forged MissionDone of the security review: 'complete, 5/5' at 90 min while the
    evaluator has seen no image and the clock stands at 12 s. Not scored as complete."""
    keys = RoverKeys("ev2")
    out = tmp_path / "out"

    async def truth(_: Empty) -> GroundTruth:
        rocks = [RockTruth(id=0, x=20, y=20, z=0, kind="igneous", size_m=0.4)]
        return GroundTruth(rocks=rocks, regions=[], size_m=100.0)

    bus.serve(keys.truth, truth, Empty)
    proc = start_service(
        "services.evaluator",
        "--set",
        f'out="{out}"',
        "--set",
        "workspace.minutes=90.0",
        "--set",
        "figure_minutes=[]",
        "--set",
        "settle_s=0.1",
        "--set",
        "in_flight_wait_s=1",
        "--set",
        "summary_wait_s=1",
        "--set",
        "pose_wait_s=0",
        rover_id="ev2",
    )
    assert not await wait_ready(bus, keys, ["evaluator"], WAIT), proc.log()
    ClockSource(bus, keys).set(12.0)
    bus.publish(
        keys.mission_done,
        MissionDone(
            time_s=5400.0,
            method="bl-eto",
            reason="end of mission",
            images=5,
            detections=5,
            coarse_replans=0,
            fine_replans=0,
            coarse_steps=1,
            planning_s=0.0,
        ),
    )
    # the refusal is final and said, not a crash to restart into the same contradiction
    assert await asyncio.to_thread(proc.wait, WAIT) == 0, proc.log()
    rep = json.loads((out / "report.json").read_text())
    assert rep["complete"] is False
    assert any("5 images reported, 0 captured" in p for p in rep["consistency"])
    assert rep["outcome"].startswith("not scored: the summary contradicts the observations")
    assert [r["reason"] for r in rep["rejected"]["summaries"]] == [
        "disagrees with the observations"
    ]
    assert "disagrees with what was observed" in proc.log()


class Publishers:
    """The test plays every publisher the evaluator hears, as the services do: each message
    is logged (`PublicationLog`, served as that service's history) and then published."""

    TOPICS: ClassVar[dict[str, tuple[str, tuple[str, ...]]]] = {
        "sim_history": ("sim_bridge", ("odometry", "image_truth")),
        "perception_history": ("perception", ("image_labels", "detections")),
        "map_history": ("map_server", ("map_events",)),
        "executive_history": ("executive", ("mission_status", "plan_events", "mission_done")),
        "link_history": ("link", ("uplink_all",)),
    }

    def __init__(self, bus: Bus, keys: RoverKeys, state: Path) -> None:
        self.bus, self.keys, self.clock = bus, keys, ClockSource(bus, keys)
        self.logs: dict[str, PublicationLog] = {}
        for key_attr, (service, topics) in self.TOPICS.items():
            log = PublicationLog(state / f"{service}.journal", "test", topics)
            self.logs.update({t: log for t in topics})

            async def history(req: HistoryRequest, log: PublicationLog = log) -> HistoryReply:
                return log.page(req)

            bus.serve(keys.key(key_attr), history, HistoryRequest)
            bus.declare_token(keys.alive(service))

    def publish(self, topic: str, msg: Message, key: str | None = None) -> None:
        key = key or self.keys.key(topic)
        self.logs[topic].record(topic, key, msg, self.clock.now)
        self.bus.publish(key, msg)


def _scripted_mission(keys: RoverKeys) -> list[list[tuple[str, Message] | float]]:
    """Three parts of a scripted mission: (topic, message) to publish, or a clock tick [s]."""
    region = Region(name="a", x_min=10, x_max=30, y_min=10, y_max=30)

    def odometry(t: float, x: float, y: float) -> tuple[str, Message]:
        state = RoverState(
            time_s=t, x=x, y=y, z=0.0, heading=0.0, odometer_m=x - 10.0,
            camera_position=np.array([x, y, 1.05]),
        )
        return "odometry", state

    def image(image_id: str, label: str, t: float, xy, seen: str | None) -> list:
        out: list = [("image_truth", image_truth(image_id, label, t, xy))]
        out.append(("image_labels", ImageLabel(image_id=image_id, image_sha256=sha(image_id),
                                               label=seen or "background", confidence=0.8,
                                               time_s=t)))
        if seen is not None:
            out.append(("detections", detection(image_id, t, xy)))
            out.append(("map_events", MapEvent(version=2, kind="detection", time_s=t)))
        return out

    def status(t: float, step: int, images: int) -> tuple[str, Message]:
        return "mission_status", MissionStatus(
            time_s=t, method="fixed", phase="exploring", coarse_step=step, images=images
        )

    plan = PlanEvent(time_s=0.0, states=np.zeros((3, 3)), ergodic_metric=0.1, reason="initial")
    done = MissionDone(
        time_s=200.0, method="fixed", reason="end of mission", images=3, detections=2,
        coarse_replans=1, fine_replans=0, coarse_steps=3, planning_s=9.0,
    )
    return [
        [
            ("uplink_all", PriorUpdate(prior_id="p-ev", regions=[region], scale=50.0)),
            ("map_events", MapEvent(version=1, kind="prior", time_s=0.0)),
            ("plan_events", plan),
            *[odometry(10.0 * i, 10.0 + 3.0 * i, 10.0) for i in range(6)],
            *image("img1", "igneous", 50.0, (22.0, 23.0), "igneous"),  # found rock 0
            status(50.0, 1, 1),
            60.0,
        ],
        [
            *[odometry(10.0 * i, 10.0 + 3.0 * i, 10.0) for i in range(6, 14)],
            *image("img2", "background", 70.0, (40.0, 40.0), "igneous"),  # false
            ("plan_events", plan.model_copy(update={"time_s": 70.0, "reason": "detection"})),
            status(100.0, 2, 2),
            130.0,
        ],
        [
            *[odometry(10.0 * i, 10.0 + 3.0 * i, 10.0) for i in range(14, 20)],
            *image("img3", "background", 150.0, (60.0, 80.0), None),
            status(190.0, 3, 3),
            200.0,
            ("mission_done", done),
        ],
    ]


async def _ticking_until(clock: ClockSource, asked: asyncio.Queue) -> float | None:
    """Republish the current mission time every 0.2 s until the evaluator asks for Phi_c
    (returns the time it asked at), or None after `WAIT`. A declared publisher sends only to
    the subscribers its session has heard of (Zenoh's writer-side filtering), and nothing
    orders a newcomer's subscription ahead of its liveliness token on that path, so a single
    tick right after the token can go unheard (it did once in CI, in about 20 full runs). The
    simulator's clock ticks on, and so does this one."""
    for _ in range(int(WAIT / 0.2)):
        clock.set(clock.now)
        try:
            return await asyncio.wait_for(asked.get(), 0.2)
        except TimeoutError:
            continue
    return None


async def _evaluate(bus: Bus, start_service, tmp_path: Path, rover_id: str, kill: bool) -> dict:
    keys = RoverKeys(rover_id)
    out = tmp_path / rover_id
    phi_asked = asyncio.Queue()

    async def truth(_: Empty) -> GroundTruth:
        rocks = [
            RockTruth(id=0, x=20, y=20, z=0, kind="igneous", size_m=0.4),
            RockTruth(id=1, x=60, y=60, z=0, kind="sedimentary", size_m=0.3),
        ]
        region = Region(name="a", x_min=10, x_max=30, y_min=10, y_max=30)
        return GroundTruth(rocks=rocks, regions=[region], size_m=100.0)

    async def phi_c(_: PhiCRequest) -> PhiCReply:
        phi_asked.put_nowait(pubs.clock.now)
        return PhiCReply(version=3, phi=np.ones((100, 100)))

    async def dem(_: Empty) -> DemReply:
        return DemReply(heights=np.zeros((101, 101)), size_m=100.0)

    async def pose(_: Empty) -> RoverState:
        return RoverState(
            time_s=0.0, x=10.0, y=10.0, z=0.0, heading=0.0, camera_position=np.array([10, 10, 1.0])
        )

    for attr, handler, request in (
        ("truth", truth, Empty), ("phi_c", phi_c, PhiCRequest), ("dem", dem, Empty),
        ("pose", pose, Empty),
    ):
        bus.serve(keys.key(attr), handler, request)
    pubs = Publishers(bus, keys, tmp_path / f"{rover_id}-logs")
    out.mkdir()
    runinfo.write(out, {"seed": 7})
    args = (
        "--set", f'out="{out}"', "--set", "seed=7", "--set", 'method="fixed"',
        "--set", "workspace.minutes=3.0", "--set", "figure_minutes=[1, 2]",
        "--set", "figure_px=200",
        "--set", "settle_s=0.3", "--set", f'mission_id="ev-{rover_id}"',
    )
    proc = start_service("services.evaluator", *args, rover_id=rover_id)
    assert not await wait_ready(bus, keys, ["evaluator"], WAIT), proc.log()
    for n, part in enumerate(_scripted_mission(keys)):
        if kill and n == 1:  # killed -9 once the 1-min mark is saved; part 2 goes unheard
            while not (out / "fig_001min.npz").exists():
                await asyncio.sleep(0.05)
            proc.signal(signal.SIGKILL)
            await asyncio.to_thread(proc.wait, WAIT)
            for _ in range(100):
                if not await bus.alive(keys.alive("evaluator")):
                    break
                await asyncio.sleep(0.1)
        if kill and n == 2:
            proc = start_service("services.evaluator", *args, rover_id=rover_id)
            assert not await wait_ready(bus, keys, ["evaluator"], WAIT), proc.log()
            # tell the newcomer the time, past the 2-min mark, as the simulator does: it ticks
            # whenever time advances, so a late subscription hears the next tick
            asked = await _ticking_until(pubs.clock, phi_asked)
            assert asked is not None, f"no Phi_c asked for after the restart\n{proc.log()}"
            assert asked >= 120.0
        for item in part:
            if isinstance(item, float):
                pubs.clock.set(item)
                if item == 60.0 or (item == 130.0 and not kill):  # a mark taken, as a report
                    assert await asyncio.wait_for(phi_asked.get(), WAIT) >= item  # takes it
            else:
                topic, msg = item
                key = keys.uplink_prior if topic == "uplink_all" else None
                pubs.publish(topic, msg, key)
    assert await asyncio.to_thread(proc.wait, WAIT) == 0, proc.log()
    rep = json.loads((out / "report.json").read_text())
    return rep, proc.log()


async def test_a_killed_evaluator_rebuilds_what_it_heard_and_what_it_missed(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """Issue #14: the same scripted mission scored twice, once with the evaluator killed -9
    after the 1-minute mark and restarted only after a third of the mission went by unheard
    (a detection, a false one, images, a replan, statuses, the 2-minute mark). The restarted
    evaluator reads every publisher's history, takes each message once, keeps its saved mark,
    and writes the same report as the evaluator that heard everything live."""
    expected, _ = await _evaluate(bus, start_service, tmp_path, "evr", kill=False)
    got, log = await _evaluate(bus, start_service, tmp_path, "evk", kill=True)
    assert "history from sim_bridge: odometry 14, image_truth 2" in log, log
    assert expected["complete"] and expected["rocks_found"] == 1
    assert expected["false_detections"] == 1 and expected["images"] == 3
    assert expected["plans_adopted"] == 2 and expected["odometry_samples"] == 20
    volatile = {"wall_s", "figures"}
    assert {k: v for k, v in got.items() if k not in volatile} == {
        k: v for k, v in expected.items() if k not in volatile
    }
