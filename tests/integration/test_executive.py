"""The executive as a real process against scripted responders on a real bus."""

from __future__ import annotations

import asyncio
import math

import numpy as np

from common.bus import Bus
from common.clock import ClockSource
from common.keys import RoverKeys
from common.messages import (
    AdvanceReply,
    AdvanceRequest,
    CameraPose,
    Classification,
    CoarsePlanReply,
    CoarsePlanRequest,
    Detection,
    DetectionUpdate,
    DriveReply,
    DriveRequest,
    Empty,
    FinePlanReply,
    FinePlanRequest,
    GroundImaged,
    Image,
    Intrinsics,
    MapUpdateReply,
    MissionDone,
    MissionStatus,
    PhiCReply,
    PhiCRequest,
    PhiFReply,
    PlanEvent,
    PointCameraReply,
    PointCameraRequest,
    RoverState,
    SweepRequest,
)

SERVICES = ("sim_bridge", "perception", "map_server", "coarse_planner", "fine_planner")
ROCK_IMAGE = 2  # the third image of the mission shows a rock


def _camera_pose() -> CameraPose:
    return CameraPose(
        position=np.zeros(3), R_world_cam=np.eye(3), yaw=0.0, pitch=0.0, body_heading=0.0
    )


class FakeStack:
    """Simulator, perception, map server and planners in one scripted object."""

    def __init__(self, bus: Bus, keys: RoverKeys) -> None:
        self.bus, self.keys = bus, keys
        self.clock = ClockSource(bus, keys)
        self.calls: list[tuple] = []
        self.x, self.y = 20.0, 30.0
        self.yaw = self.pitch = 0.0
        self.images = 0

    def state(self) -> RoverState:
        return RoverState(
            time_s=self.clock.now,
            x=self.x,
            y=self.y,
            z=0.3,
            heading=0.0,
            mast_yaw=self.yaw,
            mast_pitch=self.pitch,
            camera_position=np.array([self.x, self.y, 1.05]),
        )

    async def pose(self, _: Empty) -> RoverState:
        self.calls.append(("pose",))
        return self.state()

    async def phi_c(self, _: PhiCRequest) -> PhiCReply:
        self.calls.append(("phi_c",))
        return PhiCReply(version=0, phi=np.ones((100, 100)))

    async def coarse_plan(self, req: CoarsePlanRequest) -> CoarsePlanReply:
        self.calls.append(("coarse_plan", req.steps_executed))
        k = np.arange(49, dtype=float)
        x, y, h = req.start
        states = np.stack([x + 1.5 * k, np.full_like(k, y), np.full_like(k, h)], axis=1)
        return CoarsePlanReply(
            states=states,
            controls=np.zeros((48, 2)),
            ergodic_metric=0.02,
            status="Solve_Succeeded",
            iterations=12,
            solve_ms=45.0,
        )

    async def phi_f(self, req: SweepRequest) -> PhiFReply:
        self.calls.append(("phi_f", req.sweep_id))
        return PhiFReply(sweep_id=req.sweep_id, phi=np.ones((270, 180)), phi_c_version=0)

    async def fine_plan(self, req: FinePlanRequest) -> FinePlanReply:
        seen = 0 if req.visited is None else len(req.visited)
        self.calls.append(("fine_plan", req.steps, seen))
        yaw = np.linspace(-1.0, 1.0, req.steps)
        return FinePlanReply(
            states=np.stack([yaw, np.full(req.steps, -0.5)], axis=1),
            ergodic_metric=0.1,
            status="Solve_Succeeded",
            solve_ms=15.0,
        )

    async def point(self, req: PointCameraRequest) -> PointCameraReply:
        self.calls.append(("point_camera",))
        slew = max(abs(req.yaw - self.yaw), abs(req.pitch - self.pitch))
        elapsed = math.degrees(slew) / 30.0
        self.yaw, self.pitch = req.yaw, req.pitch
        self.clock.advance(elapsed)
        return PointCameraReply(
            yaw=req.yaw, pitch=req.pitch, error_rad=0.0, elapsed_s=elapsed, time_s=self.clock.now
        )

    async def capture(self, _: Empty) -> Image:
        self.calls.append(("capture",))
        self.clock.advance(1.5)
        image = Image(
            image_id=f"img{self.images}",
            time_s=self.clock.now,
            rgb=np.zeros((4, 4, 3), np.uint8),
            pose=_camera_pose(),
            intrinsics=Intrinsics(width=4, height=4, fx=2, fy=2, cx=2, cy=2),
        )
        self.images += 1
        return image

    async def classify(self, image: Image) -> Classification:
        self.calls.append(("classify", image.image_id))
        if image.image_id != f"img{ROCK_IMAGE}":
            return Classification(
                image_id=image.image_id,
                label="background",
                confidence=0.8,
                probabilities=[0.1, 0.1, 0.8],
            )
        det = Detection(
            image_id=image.image_id,
            time_s=self.clock.now,
            label="sedimentary",
            confidence=0.9,
            pixel=(2.0, 3.0),
            position=(self.x + 4, self.y, 0.0),
            bearing_yaw=self.yaw,
            bearing_pitch=self.pitch,
            pose=_camera_pose(),
        )
        return Classification(
            image_id=image.image_id,
            label="sedimentary",
            confidence=0.9,
            probabilities=[0.05, 0.9, 0.05],
            detection=det,
        )

    async def map_update(self, req: DetectionUpdate | GroundImaged) -> MapUpdateReply:
        if isinstance(req, GroundImaged):
            self.calls.append(("imaged", req.image_id))
            return MapUpdateReply(version=1, applied=True)
        self.calls.append(("map_update", req.sweep_id))
        return MapUpdateReply(version=1, applied=True, fine_applied=True)

    async def drive(self, req: DriveRequest) -> DriveReply:
        self.calls.append(("drive", req.timeout_s))
        d = math.hypot(req.x - self.x, req.y - self.y)
        elapsed = min(d / 0.3, req.timeout_s)
        self.x, self.y = req.x, req.y
        self.clock.advance(elapsed)
        return DriveReply(state=self.state(), reached=True, distance_m=d, elapsed_s=elapsed)

    async def advance(self, req: AdvanceRequest) -> AdvanceReply:
        self.calls.append(("advance", req.reason))
        self.clock.advance(req.seconds)
        return AdvanceReply(time_s=self.clock.now)

    def serve(self, with_perception: bool = True) -> None:
        """Answer every request the executive makes and declare the services' tokens."""
        k = self.keys
        for key, handler, req in [
            (k.pose, self.pose, Empty),
            (k.phi_c, self.phi_c, PhiCRequest),
            (k.coarse_plan, self.coarse_plan, CoarsePlanRequest),
            (k.phi_f, self.phi_f, SweepRequest),
            (k.fine_plan, self.fine_plan, FinePlanRequest),
            (k.point_camera, self.point, PointCameraRequest),
            (k.capture, self.capture, Empty),
            (k.map_update, self.map_update, (DetectionUpdate, GroundImaged)),
            (k.drive, self.drive, DriveRequest),
            (k.advance, self.advance, AdvanceRequest),
        ]:
            self.bus.serve(key, handler, req)
        if with_perception:
            self.bus.serve(k.classify, self.classify, Image)
        for name in SERVICES:
            if with_perception or name != "perception":
                self.bus.declare_token(k.alive(name))

    def kinds(self) -> list[str]:
        return [c[0] for c in self.calls]


async def _collect(sub, into: list) -> None:
    async for _key, msg in sub:
        into.append(msg)


async def test_executive_runs_the_nested_schedule_and_exits(bus: Bus, start_service) -> None:
    keys = RoverKeys("ex1")
    stack = FakeStack(bus, keys)
    stack.serve()
    statuses: list[MissionStatus] = []
    downlinked: list[MissionStatus] = []
    plans: list[PlanEvent] = []
    done_sub = bus.subscribe(keys.mission_done, MissionDone)
    tasks = [
        asyncio.ensure_future(
            _collect(bus.subscribe(keys.mission_status, MissionStatus), statuses)
        ),
        asyncio.ensure_future(
            _collect(bus.subscribe(keys.downlink_status, MissionStatus), downlinked)
        ),
        asyncio.ensure_future(_collect(bus.subscribe(keys.plan_events, PlanEvent), plans)),
    ]
    proc = start_service(
        "services.executive",
        "--set",
        'method="bl-eto"',
        "--set",
        "minutes=1.5",
        "--set",
        "prior_wait_s=0",
        rover_id="ex1",
    )
    try:
        _, done = await asyncio.wait_for(done_sub.__anext__(), 25.0)
    except TimeoutError:
        raise AssertionError(proc.log()) from None
    assert await asyncio.to_thread(proc.wait, 10.0) == 0, proc.log()
    for task in tasks:
        task.cancel()

    assert done.reason == "end of mission" and done.time_s >= 90.0, done
    assert done.method == "bl-eto" and done.images == stack.images
    assert done.detections == 1 and done.fine_replans == 1 and done.coarse_replans == 1

    # Algorithm 1: body plan (charged), then Phi_f, fine plan (charged), per image point /
    # capture / classify / imaged ground; the rock at image 2 -> map update, Phi_f again, fine
    # replan for T - s - 1 = 2 steps; after the sweep a body replan; then the drive.
    image = ["point_camera", "capture", "classify", "imaged"]
    expected = [
        "pose",
        "phi_c",
        "coarse_plan",
        "advance",
        "phi_f",
        "fine_plan",
        "advance",
        *image,
        *image,
        *image,
        "map_update",
        "phi_f",
        "fine_plan",
        "advance",
        *image,
        *image,
        "pose",
        "phi_c",
        "coarse_plan",
        "advance",
        "drive",
    ]
    assert stack.kinds()[: len(expected)] == expected, stack.kinds()[: len(expected)]
    fine = [c[1:] for c in stack.calls if c[0] == "fine_plan"]
    assert fine[:3] == [(5, 0), (2, 3), (5, 0)]
    sweeps = [c[1] for c in stack.calls if c[0] == "phi_f"]
    assert sweeps[0] == sweeps[1] != sweeps[2]
    assert [c[1] for c in stack.calls if c[0] == "map_update"] == [sweeps[0]]
    steps_executed = [c[1] for c in stack.calls if c[0] == "coarse_plan"]
    assert steps_executed[:2] == [0, 0]  # the detection replan came before any drive

    # every drive fits in the time left; nothing is asked after the end time
    assert all(c[1] <= 90.0 for c in stack.calls if c[0] == "drive")
    assert stack.kinds().count("drive") == done.coarse_steps
    per_step, n = [], 0  # images between drives: T = 5 (the last sweep may hit the end)
    for kind in stack.kinds():
        if kind == "capture":
            n += 1
        elif kind == "drive":
            per_step, n = [*per_step, n], 0
    assert per_step == [5] * done.coarse_steps and n <= 5

    # status after every coarse step (and a last "done"), also on the downlink; plan events
    for _ in range(50):
        if len(statuses) >= done.coarse_steps + 1 and len(downlinked) == len(statuses):
            break
        await asyncio.sleep(0.05)
    assert [s.coarse_step for s in statuses] == [
        *range(1, done.coarse_steps + 1),
        done.coarse_steps,
    ]
    assert statuses[-1].phase == "done" and len(downlinked) == len(statuses)
    assert [p.reason for p in plans][:2] == ["initial", "detection"]
    log = proc.log()
    assert "fine replan" in log and "coarse plan (detection)" in log


async def test_executive_gives_up_when_services_are_missing(bus: Bus, start_service) -> None:
    keys = RoverKeys("ex2")
    done_sub = bus.subscribe(keys.mission_done, MissionDone)
    proc = start_service("services.executive", "--set", "startup_timeout_s=1.0", rover_id="ex2")
    try:
        _, done = await asyncio.wait_for(done_sub.__anext__(), 20.0)
    except TimeoutError:
        raise AssertionError(proc.log()) from None
    assert "not alive" in done.reason and "fine_planner" in done.reason
    assert done.coarse_steps == 0
    assert await asyncio.to_thread(proc.wait, 10.0) == 0, proc.log()


async def test_executive_stops_when_a_service_vanishes(bus: Bus, bus_config, start_service) -> None:
    keys = RoverKeys("ex3")
    stack = FakeStack(bus, keys)
    stack.serve(with_perception=False)
    done_sub = bus.subscribe(keys.mission_done, MissionDone)
    classified = asyncio.Event()
    async with Bus(bus_config) as perception:  # its own session, so it can die alone

        async def classify(image: Image) -> Classification:
            if image.image_id == "img3":
                classified.set()
            return await stack.classify(image)

        perception.serve(keys.classify, classify, Image)
        perception.declare_token(keys.alive("perception"))
        proc = start_service(
            "services.executive",
            "--set",
            "prior_wait_s=0",
            "--set",
            "service_wait_s=1.0",
            "--set",
            "timeouts.classify=1.0",
            rover_id="ex3",
        )
        await asyncio.wait_for(classified.wait(), 20.0)
    try:  # perception is gone: token and queryable
        _, done = await asyncio.wait_for(done_sub.__anext__(), 20.0)
    except TimeoutError:
        raise AssertionError(proc.log()) from None
    assert done.reason.startswith("service perception gone"), done.reason
    assert done.images >= 4 and done.time_s < 90 * 60.0
    assert await asyncio.to_thread(proc.wait, 10.0) == 0, proc.log()
    assert "perception is not alive; waiting up to 1 s" in proc.log()
