"""Simulator bridge: the PyBullet world behind queryables; owner of the mission clock.

One `Simulation` (one pybullet DIRECT client) serves drive, camera, capture, pose, DEM and
advance requests one at a time, in a worker thread so the event loop stays responsive. Mission
time is the simulation's own (`Simulation.time_s`): it advances with physics while driving and
with the charges of the time model (slews, captures, explicit `advance`), and is published on
the clock key after every request (plus a wall-time heartbeat of the same value for late
joiners). Odometry is published during drives and after every request, every captured `Image`
on ``images`` (for observers: tap, recorder).

Ground truth is served only on the truth keys (`truth`, `image_truth`) for the evaluator.
Every capture's `ImageTruth` is also the simulator's sealed record of it: the image's id, the
content hash of the image as sent (`common.messages.image_sha256`), the true camera pose and
the rocks that camera saw (`sim_bridge.truth.rocks_in_view`); the evaluator scores a
detection only with this evidence (`services.evaluator.evidence`).

Durable (issue #14): after every request that changes the world (drive, point, capture,
advance) its messages are published, then the state is checkpointed (`sim_bridge.checkpoint`,
fsynced) and only then the reply is sent; a restarted bridge rebuilds the world from its seed
and restores the checkpoint, so a request it died in is redone from the state before it. The
odometry and image truth it published are kept in a publication log (``sim_history``) that
the evaluator reads after its own restart.

Issue 33: the commit (the publication log's fsync, then the checkpoint's delta and its fsync)
runs in the worker thread, off the event loop, still before the reply. No reply goes out
before its commit is durable, a capture's neither: the executive may checkpoint its next step
on any reply, and the bridge cannot tell the last request of a step (the argument is in
`sim_bridge.checkpoint`). The cut is in the cost of a commit, not in its timing: a delta of
what the request changed, appended with one fsync, in place of the whole state rewritten to a
new file with two.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np
from pydantic import Field, model_validator

from common.durable import PublicationLog, current_request_id
from common.messages import (
    AdvanceReply,
    AdvanceRequest,
    ClockTick,
    DemReply,
    DriveReply,
    DriveRequest,
    Empty,
    GroundTruth,
    HistoryReply,
    HistoryRequest,
    Image,
    Intrinsics,
    Message,
    OrbitalData,
    PointCameraReply,
    PointCameraRequest,
    RoverState,
)
from common.service import Service, ServiceConfig
from common.wiring import Pub
from common.wiring import SimBridgePorts as S
from common.workspace import settle
from sim_bridge import simulation as sim_mod
from sim_bridge.checkpoint import SimCheckpoint
from sim_bridge.simulation import SimConfig, Simulation
from sim_bridge.truth import capture_pose, ground_truth, image_truth, regions
from sim_bridge.world import World, WorldConfig

T = TypeVar("T")
R = TypeVar("R", bound=Message)
M = TypeVar("M", bound=Message)


#: What `SimConfig` once had that [common.time_model] owns -> the time model's field.
TIME_MODEL_FIELDS = {
    "drive_speed_m_s": "drive_speed_m_s",
    "slew_rate_deg_s": "slew_rate_deg_s",
    "capture_cost_s": "capture_classify_s",
}


class SimBridgeConfig(ServiceConfig):
    world: WorldConfig = Field(
        default_factory=WorldConfig,
        description="the generated world; its size_m is [common.workspace] size_m",
    )
    sim: SimConfig = Field(
        default_factory=SimConfig,
        description="simulator parameters; speed, slew rate and capture cost are "
        "[common.time_model]'s",
    )
    heartbeat_s: float = Field(1.0, gt=0.0, description="wall period of clock re-publication [s]")
    odometry_period_s: float = Field(
        1.0, gt=0.0, description="mission-time period of odometry during drives [s]"
    )

    @model_validator(mode="before")
    @classmethod
    def _no_second_source_of_the_time_model(cls, data: Any) -> Any:
        """Speed, slew rate and capture cost have one source, [common.time_model]; a
        [sim_bridge.sim] that sets one is refused, saying where it belongs."""
        sim = data.get("sim") if isinstance(data, dict) else None
        shadowed = sorted(set(sim) & set(TIME_MODEL_FIELDS)) if isinstance(sim, dict) else []
        if shadowed:
            where = ", ".join(f"{f} -> common.time_model.{TIME_MODEL_FIELDS[f]}" for f in shadowed)
            raise ValueError(f"[sim_bridge.sim] sets what [common.time_model] owns ({where})")
        return data

    @model_validator(mode="after")
    def _world_in_the_workspace(self) -> SimBridgeConfig:
        """The world's side is the workspace's ([common.workspace] size_m)."""
        self.world = settle(
            self.world, {"size_m": self.workspace.size_m}, "[sim_bridge.world]"
        )
        return self



def state_message(s: sim_mod.RoverState, camera_offset: np.ndarray) -> RoverState:
    """The simulator's state as the contract; ``camera_offset`` is the camera centre in the body
    frame (3,) [m] (`RoverSpec.camera_offset`)."""
    R = np.asarray(s.R_world_body, dtype=float)
    return RoverState(
        time_s=s.time_s,
        x=s.x,
        y=s.y,
        z=s.z,
        heading=s.heading,
        roll=s.roll,
        pitch=s.pitch,
        mast_yaw=s.mast_yaw,
        mast_pitch=s.mast_pitch,
        odometer_m=s.odometer_m,
        R_world_body=R,
        camera_position=np.array([s.x, s.y, s.z]) + R @ camera_offset,
    )


class SimBridge(Service):
    name = "sim_bridge"
    config_type = SimBridgeConfig

    config: SimBridgeConfig

    async def start(self) -> None:
        self.world = await asyncio.to_thread(World.generate, self.config.world)
        self.sim = await asyncio.to_thread(
            Simulation, self.world, self.config.sim, self.config.time_model
        )
        self.lock = asyncio.Lock()
        self.loop = asyncio.get_running_loop()
        mission = self.config.mission_id
        self.checkpoint = SimCheckpoint(self.state_path("sim.checkpoint"), mission)
        self.commit_s = 0.0  # wall time of the durable commits [s] (`_commit`)
        self.history = PublicationLog(
            self.state_path("published.journal"), mission, ("odometry", "image_truth")
        )
        self.log.info(
            "world seed %d: %d rocks, regions %s; rover at (%.1f, %.1f)",
            self.config.world.seed,
            len(self.world.rocks),
            ", ".join(r.name for r in self.world.regions),
            self.world.start_pose.x,
            self.world.start_pose.y,
        )
        restored = await asyncio.to_thread(self.checkpoint.restore, self.sim)
        if restored is not None:
            self.history.rewind(restored["published"])
            s = self.sim.pose()
            self.log.warning(
                "restored from the checkpoint: mission time %.1f s, rover at (%.2f, %.2f), "
                "%d images taken",
                s.time_s,
                s.x,
                s.y,
                self.checkpoint.images,
            )
        self.serve(S.drive, self._drive)
        self.serve(S.point_camera, self._point)
        self.serve(S.capture, self._capture)
        self.serve(S.pose, self._pose)
        self.serve(S.dem, self._dem)
        self.serve(S.advance, self._advance)
        self.serve(S.orbital, self._orbital)
        self.serve(S.truth, self._truth)
        self.serve(S.sim_history, self._history)
        if restored is None:
            self._publish_time()
        else:  # the state of the last checkpoint again: published (and logged) before
            self.publish(S.clock, ClockTick(mission_time_s=self.sim.time_s))
            self.publish(S.odometry, self._state(self.sim.pose()))
        self.spawn(self._clock_ticks(), "clock ticks")

    async def shutdown(self) -> None:
        ck = self.checkpoint
        self.log.info(
            "%d checkpoints in %.2f s wall (%.2f ms each), %d of them bases",
            ck.commits,
            ck.commit_s,
            1e3 * ck.commit_s / max(1, ck.commits),
            ck.bases,
        )
        self.log.info(
            "%d durable commits in %.2f s wall (%.2f ms each, the publication log's sync "
            "included)",
            ck.commits,
            self.commit_s,
            1e3 * self.commit_s / max(1, ck.commits),
        )
        # the checkpoint's journal stays open: a commit cut off by a cancellation may still be
        # running in its worker thread, and a closed descriptor's number could be reused by
        # another file before it writes (the process's exit closes it)
        self.history.close()
        self.sim.close()

    # helpers -------------------------------------------------------------------------------
    def _state(self, s: sim_mod.RoverState) -> RoverState:
        return state_message(s, np.asarray(self.sim.spec.camera_offset, dtype=float))

    async def _run(self, fn, *args):
        """Run a simulation call in the worker thread, one at a time."""
        async with self.lock:
            return await asyncio.to_thread(fn, *args)

    async def _request(
        self, key: str, moved: bool, work: Callable[[], T], reply_of: Callable[[T], R]
    ) -> R:
        """One request that changes the world: ``work()`` in the worker thread, its messages
        published, then the checkpoint committed (`_commit`, fsynced), and only then the reply
        ``reply_of(result)`` returned. A request id the last checkpoint answered gets that
        answer again (a retry across a restart)."""
        request_id = current_request_id()
        async with self.lock:
            done = self.checkpoint.answer(request_id, key)
            if done is not None:
                self.log.info("%s %s: answered from the checkpoint", key, request_id)
                return cast(R, done)  # the reply committed for this key: of its reply type
            result = await asyncio.to_thread(work)
            reply = reply_of(result)
            self._publish_time()
            await asyncio.to_thread(self._commit, moved, request_id, key, reply)
        return reply

    def _commit(self, moved: bool, request_id: str | None, key: str, reply: Message) -> None:
        """Make a request durable (in the worker thread, under the lock): the publication log
        first (the checkpoint names a position in it), then the checkpoint."""
        t0 = time.perf_counter()
        self.history.sync()
        self.checkpoint.commit(
            self.sim, moved, request_id, key, reply, self.history.position()
        )
        self.commit_s += time.perf_counter() - t0

    def _publish_logged(self, port: Pub[M], msg: M) -> None:
        """Publish what the evaluator scores from, logged first (`sim_history`)."""
        self.history.record(port.key, self.keys.key(port.key), msg, self.sim.time_s)
        self.publish(port, msg)

    def _publish_time(self) -> None:
        self.publish(S.clock, ClockTick(mission_time_s=self.sim.time_s))
        self._publish_logged(S.odometry, self._state(self.sim.pose()))

    async def _clock_ticks(self) -> None:
        """The mission clock while the rover is idle, every ``heartbeat_s``. (It was called
        ``_heartbeat`` and so replaced the base class's `Heartbeat` on health/sim_bridge: the
        watchdog never heard the simulator and a frozen one was never caught, issue 29.)"""
        while True:
            await asyncio.sleep(self.config.heartbeat_s)
            if not self.lock.locked():
                self.publish(S.clock, ClockTick(mission_time_s=self.sim.time_s))

    def _odometry_from_thread(self, state: sim_mod.RoverState) -> None:
        msg = self._state(state)
        self.loop.call_soon_threadsafe(self._publish_logged, S.odometry, msg)
        self.loop.call_soon_threadsafe(
            self.publish, S.clock, ClockTick(mission_time_s=state.time_s)
        )

    # handlers ------------------------------------------------------------------------------
    async def _drive(self, req: DriveRequest) -> DriveReply:
        def reply(result: sim_mod.DriveResult) -> DriveReply:
            if result.flipped:
                self.log.error("rover flipped driving to (%.1f, %.1f)", req.x, req.y)
            if result.at_edge:
                self.log.warning(
                    "drive to (%.1f, %.1f) stopped at the geofence: at (%.2f, %.2f)",
                    req.x,
                    req.y,
                    result.final.x,
                    result.final.y,
                )
            return DriveReply(
                state=self._state(result.final),
                reached=result.reached,
                flipped=result.flipped,
                at_edge=result.at_edge,
                distance_m=result.distance_m,
                elapsed_s=result.elapsed_s,
                tracking_error_m=result.max_cross_track_m,
            )

        return await self._request("drive", True, lambda: self._drive_blocking(req), reply)

    def _drive_blocking(self, req: DriveRequest) -> sim_mod.DriveResult:
        return self.sim.drive_to(
            req.x,
            req.y,
            req.timeout_s,
            on_odometry=self._odometry_from_thread,
            odometry_period_s=self.config.odometry_period_s,
        )

    async def _point(self, req: PointCameraRequest) -> PointCameraReply:
        def reply(r: sim_mod.CameraResult) -> PointCameraReply:
            return PointCameraReply(
                yaw=r.yaw,
                pitch=r.pitch,
                error_rad=math.hypot(r.yaw_error, r.pitch_error),
                elapsed_s=r.elapsed_s,
                time_s=self.sim.time_s,
            )

        return await self._request(
            "point_camera", False, lambda: self.sim.point_camera(req.yaw, req.pitch), reply
        )

    async def _capture(self, _: Empty) -> Image:
        return await self._request("capture", False, self.sim.capture, self._image)

    def _image(self, cap: sim_mod.Capture) -> Image:
        """The captured image; its truth is published (logged) for the evaluator, the image
        itself for observers (tap, recorder)."""
        self.checkpoint.images += 1
        image_id = f"{self.config.rover_id}-img{self.checkpoint.images:05d}"
        pose, intrinsics = capture_pose(cap)
        self._publish_logged(
            S.image_truth,
            image_truth(
                self.world, image_id, cap.time_s, cap.segmentation, pose, intrinsics, cap.rgb
            ),
        )
        image = Image(
            image_id=image_id,
            time_s=cap.time_s,
            ready_s=self.sim.time_s,
            rgb=cap.rgb,
            pose=pose,
            intrinsics=intrinsics,
        )
        self.publish(S.images, image)  # for observers: the capture as the executive gets it
        return image

    async def _pose(self, _: Empty) -> RoverState:
        return self._state(await self._run(self.sim.pose))

    async def _dem(self, _: Empty) -> DemReply:
        intr = self.sim.intrinsics  # the camera's calibration, known before the mission too
        camera = Intrinsics(
            width=intr.width, height=intr.height, fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy
        )
        return DemReply(
            heights=np.asarray(self.world.heights, dtype=float),
            size_m=self.world.size_m,
            camera=camera,
        )

    async def _advance(self, req: AdvanceRequest) -> AdvanceReply:
        return await self._request(
            "advance",
            False,
            lambda: self.sim.advance(req.seconds),
            lambda _: AdvanceReply(time_s=self.sim.time_s),
        )

    async def _history(self, req: HistoryRequest) -> HistoryReply:
        return self.history.page(req)

    async def _orbital(self, _: Empty) -> OrbitalData:
        return OrbitalData(regions=regions(self.world), size_m=self.world.size_m)

    async def _truth(self, _: Empty) -> GroundTruth:
        return ground_truth(self.world)
