"""The nested schedule of BL-ETO: Algorithm 1 of the paper, over a small `Rover` interface.

Paper: "Bi-Level Image-Guided Ergodic Exploration with Applications to Planetary Rovers",
Algorithm 1 and Sec. IV-B/C. One coarse step of `Mission.run`:

1. if the body plan is used up: replan it (pose, Phi_c, coarse planner; charged);
2. camera sweep from the current body pose (method dependent, below);
3. if the sweep applied a detection to Phi_c: replan the body from the current pose (charged);
4. drive to the next waypoint of the body plan (the simulator drives the wheels);
5. publish a `MissionStatus`.

until the mission clock reaches ``minutes``. Methods (paper Sec. V-B, Table I), same stack:

- ``bl-eto``: Phi_f for the sweep from the map server, a fine plan of T = ``images_per_sweep``
  camera poses, one image each (point, capture, classify, map update). After a rock seen at
  camera step s (0-based) changed the sweep's Phi_f, Phi_f is fetched again and the camera
  replanned for the T - s - 1 steps left, so a sweep always spends T image slots (Sec. IV-C).
  A sighting the map server clipped (Phi_f unchanged) needs no replan: the rest of the plan
  is already the optimum of the remaining steps on that map.
- ``fixed``: the camera looks straight ahead (yaw 0, pitch ``fixed_pitch_deg``); one image per
  body step, no fine planning.
- ``random``: T camera poses drawn uniformly over the non-occluded range (yaw in
  (-``random_yaw_limit_deg``, +``random_yaw_limit_deg``), pitch in [``random_pitch_min_deg``,
  ``random_pitch_max_deg``]) from a generator seeded by (``seed``, coarse step), so a mission
  is reproducible. Note: the paper only says "a random trajectory" limited to the non-occluded
  set; independent uniform points are the simplest reading of "the set of potential
  coordinates chosen". The simulator charges the (longer) slews, as for every method.

Body replanning after detections applies to all three methods (same ETO body planner), and
so does the imaged-ground report: every classified image of every method is sent to the map
server (`Rover.imaged`) before its detection, which lowers Phi_c on the ground it showed
(``miss_factor``, docs/design.md).

Time: mission time comes from `Rover.now` (the simulator's clock, never wall time). Driving,
slews and imaging are charged by the simulator itself; each coarse or fine plan is charged here
through `Rover.advance` with `TimeModel.planning_charge(kind, solve_ms / 1000)` once the planner
has replied (a plan that never came back is not charged).

Failures are never fatal: every operation is retried ``retries`` times (a `RoverError` that is
not retryable is not retried), then the step is skipped or falls back:

- coarse planner: a well-formed reply is always adopted (status "failed" or "max_iter": the
  planner's best feasible plan, with a warning); no reply: the remaining steps of the previous
  plan, else one straight step of ``fallback_step_m`` (turned toward the centre near the edge);
- Phi_f or fine planner: a fan of camera poses over +-``fallback_fan_deg`` at the fixed pitch
  (after a detection: the rest of the current camera plan);
- point or capture: the camera step is skipped (no image); classify: the image counts, no label;
- map update: the detection is counted, the maps are unchanged (imaged ground: the same);
- drive: the waypoint is skipped.

A `ServiceGone` (a required service stayed away past the shell's wait bound) stops the mission
with that reason, and so does a mission clock that does not move for ``max_stalled_steps``
coarse steps. Pure logic: no bus and no asyncio here; `Rover` methods are awaited.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Literal, Protocol, TypeVar

import numpy as np
from pydantic import BaseModel, Field, model_validator

from common.messages import (
    AdvanceReply,
    Classification,
    CoarsePlanReply,
    Detection,
    DriveReply,
    FinePlanReply,
    Image,
    MapUpdateReply,
    MissionDone,
    MissionStatus,
    PhiCReply,
    PhiFReply,
    PlanEvent,
    PointCameraReply,
    RoverState,
)
from common.time_model import TimeModel

log = logging.getLogger("executive.schedule")

T = TypeVar("T")

Method = Literal["bl-eto", "fixed", "random"]
PlanReason = Literal["initial", "detection", "exhausted", "failed-fallback"]

#: Mast range of the angle-space map (docs/conventions.md) [deg].
YAW_LIMIT_DEG = 135.0
PITCH_MIN_DEG, PITCH_MAX_DEG = -90.0, 90.0
#: Planner statuses whose (best feasible) plan is used with a warning (coarse_planner.planner).
DEGRADED_STATUS = ("failed", "max_iter")
#: Largest single `advance` the simulator accepts (AdvanceRequest.seconds) [s].
MAX_ADVANCE_S = 600.0


# --------------------------------------------------------------------------------------------
# Errors and the rover interface
# --------------------------------------------------------------------------------------------


class RoverError(Exception):
    """A rover operation failed (timeout, remote error, bad reply); the mission goes on.

    Attributes:
        op: the operation, e.g. ``"capture"``
        reason: what went wrong, for the operator
        retryable: whether trying again can help (False e.g. for a rejected request)
    """

    def __init__(self, op: str, reason: str, retryable: bool = True) -> None:
        super().__init__(f"{op}: {reason}")
        self.op, self.reason, self.retryable = op, reason, retryable


class ServiceGone(RoverError):
    """A required service has no responder and did not come back in time: stop the mission."""

    def __init__(self, op: str, service: str, reason: str) -> None:
        super().__init__(op, reason, retryable=False)
        self.service = service


class Rover(Protocol):
    """What the schedule needs from the rover and its services; every call may raise RoverError.

    The service shell implements it over the bus, tests with in-memory fakes. Angles [rad],
    positions [m], times [s] of mission time.
    """

    def now(self) -> float:
        """Current mission time [s]."""
        ...

    async def pose(self) -> RoverState: ...

    async def phi_c(self) -> PhiCReply: ...

    async def coarse_plan(
        self,
        phi: np.ndarray,
        start: tuple[float, float, float],
        steps_executed: int,
        visited: np.ndarray | None = None,
    ) -> CoarsePlanReply: ...

    async def phi_f(
        self, sweep_id: str, camera_position: np.ndarray, R_world_body: np.ndarray
    ) -> PhiFReply: ...

    async def fine_plan(
        self,
        phi: np.ndarray,
        start: tuple[float, float],
        steps: int,
        visited: np.ndarray | None,
    ) -> FinePlanReply: ...

    async def point(self, yaw: float, pitch: float) -> PointCameraReply: ...

    async def capture(self) -> Image: ...

    async def classify(self, image: Image) -> Classification: ...

    async def update(self, detection: Detection, sweep_id: str | None) -> MapUpdateReply: ...

    async def imaged(self, image: Image) -> MapUpdateReply:
        """Tell the map server which ground ``image`` showed (before its detection)."""
        ...

    async def drive(self, x: float, y: float, timeout_s: float) -> DriveReply: ...

    async def advance(self, seconds: float, reason: str) -> AdvanceReply: ...

    def plan_adopted(self, event: PlanEvent) -> None:
        """A body plan was adopted (published on ``plan_events``)."""
        ...

    def status(self, status: MissionStatus) -> None:
        """Mission status after a coarse step (published and downlinked)."""
        ...


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


class MissionConfig(BaseModel):
    """Parameters of the schedule (the executive's config adds the bus timeouts)."""

    method: Method = Field(
        "bl-eto", description="bl-eto (fine ergodic camera), fixed (camera ahead) or random"
    )
    minutes: float = Field(90.0, gt=0.0, description="mission end time [mission min]")
    seed: int = Field(0, ge=0, description="seed of the random camera path, with the coarse step")
    start_delay_s: float = Field(
        0.0, ge=0.0, description="mission time at which exploration starts [s]"
    )
    images_per_sweep: int = Field(
        5, ge=1, le=50, description="camera steps T per sweep, bl-eto and random [-]"
    )
    fixed_pitch_deg: float = Field(
        -25.0, ge=PITCH_MIN_DEG, le=PITCH_MAX_DEG, description="pitch of the fixed camera [deg]"
    )
    random_yaw_limit_deg: float = Field(
        YAW_LIMIT_DEG,
        gt=0.0,
        le=YAW_LIMIT_DEG,
        description="random camera yaw in (-limit, limit): the non-occluded range [deg]",
    )
    random_pitch_min_deg: float = Field(
        PITCH_MIN_DEG,
        ge=PITCH_MIN_DEG,
        le=PITCH_MAX_DEG,
        description="random camera pitch lower bound (fine planner's bound) [deg]",
    )
    random_pitch_max_deg: float = Field(
        PITCH_MAX_DEG,
        ge=PITCH_MIN_DEG,
        le=PITCH_MAX_DEG,
        description="random camera pitch upper bound (fine planner's bound) [deg]",
    )
    drive_timeout_s: float = Field(
        120.0, gt=0.0, le=600.0, description="mission-time budget of one body step [s]"
    )
    retries: int = Field(1, ge=0, le=5, description="retries of a failed operation [-]")
    workspace_m: float = Field(100.0, gt=0.0, description="side of the square workspace [m]")
    workspace_margin_m: float = Field(
        0.5, ge=0.0, description="waypoints are clipped this far inside the workspace [m]"
    )
    fallback_step_m: float = Field(
        2.0, gt=0.0, description="length of the straight step when no body plan exists [m]"
    )
    fallback_fan_deg: float = Field(
        90.0,
        ge=0.0,
        le=YAW_LIMIT_DEG,
        description="camera fan +-yaw when no fine plan exists (pitch = fixed_pitch_deg) [deg]",
    )
    max_stalled_steps: int = Field(
        5, ge=1, description="coarse steps without mission-time progress before giving up [-]"
    )

    @model_validator(mode="after")
    def _pitch_ordered(self) -> MissionConfig:
        if self.random_pitch_min_deg >= self.random_pitch_max_deg:
            raise ValueError("random_pitch_min_deg must be below random_pitch_max_deg")
        return self

    @property
    def end_s(self) -> float:
        """Mission end time [s]."""
        return self.minutes * 60.0


# --------------------------------------------------------------------------------------------
# The mission
# --------------------------------------------------------------------------------------------


@dataclass
class Counters:
    """What the mission did so far (reported in MissionStatus / MissionDone)."""

    coarse_steps: int = 0  # body steps attempted (sweep + drive)
    images: int = 0  # images captured
    detections: int = 0  # classifications that carried a rock detection
    detections_applied: int = 0  # ... of which changed Phi_c (not clipped)
    imaged_applied: int = 0  # images whose ground lowered Phi_c
    coarse_plans: int = 0  # coarse planner replies adopted, the initial one included
    coarse_replans: int = 0  # ... after the initial one (detection or plan used up)
    fine_plans: int = 0  # fine planner replies adopted
    fine_replans: int = 0  # ... after a detection within a sweep
    fallbacks: int = 0  # plans replaced by a fallback, waypoints skipped
    skipped_images: int = 0  # camera steps without an image (point or capture failed)
    unclassified_images: int = 0  # images whose classification failed


class MissionStopped(Exception):
    """The mission cannot go on (clock stalled, cannot start); carries the reason."""


class Mission:
    """Algorithm 1 over a `Rover`: call `run` once; it returns the `MissionDone` summary."""

    def __init__(self, rover: Rover, config: MissionConfig, time_model: TimeModel) -> None:
        self.rover = rover
        self.config = config
        self.time_model = time_model
        self.count = Counters()
        self.state: RoverState | None = None
        self.mast: tuple[float, float] | None = None
        self.phi_c: np.ndarray | None = None
        self.plan: np.ndarray | None = None  # (T+1, 3) x, y, heading of the adopted body plan
        self.next_index = 1  # next waypoint of `plan`
        self.steps_since_planner = 0  # body steps since the planner's last adopted plan
        self.body_track: list[tuple[float, float]] = []  # position at every coarse step [m]
        self._stalled = 0

    # top level -------------------------------------------------------------------------
    async def run(self) -> MissionDone:
        """Explore until the mission end time; never raises on a failed operation."""
        reason = "end of mission"
        try:
            await self._wait_for_start()
            await self._refresh_pose()
            await self._replan("initial")
            while not self._over():
                await self._coarse_step()
        except MissionStopped as exc:
            reason = str(exc)
            log.error("mission stopped: %s", reason)
        except ServiceGone as exc:
            reason = f"service {exc.service} gone: {exc.reason}"
            log.error("mission stopped: %s", reason)
        self.rover.status(self.mission_status("done"))
        c = self.count
        log.info(
            "mission over at %.1f min (%s): %d steps, %d images, %d detections (%d applied), "
            "%d images lowered Phi_c, replans %d coarse / %d fine, %d fallbacks",
            self.rover.now() / 60.0,
            reason,
            c.coarse_steps,
            c.images,
            c.detections,
            c.detections_applied,
            c.imaged_applied,
            c.coarse_replans,
            c.fine_replans,
            c.fallbacks,
        )
        return MissionDone(
            time_s=self.rover.now(),
            method=self.config.method,
            reason=reason,
            images=c.images,
            detections=c.detections,
            coarse_replans=c.coarse_replans,
            fine_replans=c.fine_replans,
            coarse_steps=c.coarse_steps,
        )

    async def _coarse_step(self) -> None:
        """One iteration of the coarse loop: sweep, maybe replan, drive, report."""
        t0, images0, detections0 = self.rover.now(), self.count.images, self.count.detections
        assert self.state is not None
        self.body_track.append((self.state.x, self.state.y))
        if self._steps_left() == 0:
            await self._replan("exhausted")
        applied = await self._sweep()
        if self._over():
            return
        if applied:
            await self._refresh_pose()
            await self._replan("detection")
        await self._drive_next()
        self.count.coarse_steps += 1
        x, y = self._position()
        log.info(
            "step %d  t %.1f min  at (%.1f, %.1f) m  images %d (+%d)  detections %d (+%d)",
            self.count.coarse_steps,
            self.rover.now() / 60.0,
            x,
            y,
            self.count.images,
            self.count.images - images0,
            self.count.detections,
            self.count.detections - detections0,
        )
        self.rover.status(self.mission_status("exploring"))
        self._check_progress(t0)

    def _over(self) -> bool:
        return self.rover.now() >= self.config.end_s

    def _check_progress(self, t0: float) -> None:
        self._stalled = self._stalled + 1 if self.rover.now() <= t0 else 0
        if self._stalled >= self.config.max_stalled_steps:
            raise MissionStopped(
                f"mission clock stalled at {self.rover.now():.1f} s for {self._stalled} steps"
            )

    async def _wait_for_start(self) -> None:
        """Let mission time reach ``start_delay_s`` (rover parked; the prior may arrive)."""
        while self.rover.now() < self.config.start_delay_s:
            seconds = min(MAX_ADVANCE_S, self.config.start_delay_s - self.rover.now())
            reply = await self._attempt(
                "advance to start", lambda s=seconds: self.rover.advance(s, "start delay")
            )
            if reply is None:
                raise MissionStopped("cannot advance mission time to the start delay")
        log.info(
            "exploration starts at %.1f min (method %s)",
            self.rover.now() / 60.0,
            self.config.method,
        )

    # status ----------------------------------------------------------------------------
    def mission_status(self, phase: str) -> MissionStatus:
        x, y = self._position()
        c = self.count
        return MissionStatus(
            time_s=self.rover.now(),
            method=self.config.method,
            phase=phase,
            coarse_step=c.coarse_steps,
            images=c.images,
            detections=c.detections,
            coarse_replans=c.coarse_replans,
            fine_replans=c.fine_replans,
            odometer_m=self.state.odometer_m if self.state else 0.0,
            x=x,
            y=y,
        )

    def _position(self) -> tuple[float, float]:
        return (self.state.x, self.state.y) if self.state else (0.0, 0.0)

    # retries ---------------------------------------------------------------------------
    async def _attempt(self, what: str, op: Callable[[], Awaitable[T]]) -> T | None:
        """Run ``op`` with up to ``retries`` retries; None if it kept failing.

        `ServiceGone` is not caught: it ends the mission.
        """
        for attempt in range(self.config.retries + 1):
            try:
                return await op()
            except ServiceGone:
                raise
            except RoverError as exc:
                again = exc.retryable and attempt < self.config.retries
                log.warning("%s failed: %s%s", what, exc.reason, "; retrying" if again else "")
                if not again:
                    break
        return None

    async def _charge(self, kind: Literal["coarse", "fine"], solve_ms: float) -> None:
        """Let mission time pass for one plan (time model, common/time_model.py)."""
        seconds = min(MAX_ADVANCE_S, self.time_model.planning_charge(kind, solve_ms / 1000.0))
        if seconds <= 0.0:
            return
        reply = await self._attempt(
            f"charge {kind} plan", lambda: self.rover.advance(seconds, f"{kind} plan")
        )
        if reply is None:
            log.warning("%s plan time (%.1f s) not charged", kind, seconds)

    # body ------------------------------------------------------------------------------
    async def _refresh_pose(self) -> None:
        """getRobotBasePose(); keeps the last known pose when the call fails."""
        state = await self._attempt("pose", self.rover.pose)
        if state is not None:
            self._set_state(state)
        elif self.state is None:
            log.warning("no pose yet: planning from the workspace centre")
            c = self.config.workspace_m / 2.0
            self.state = RoverState(
                time_s=self.rover.now(),
                x=c,
                y=c,
                z=0.0,
                heading=0.0,
                camera_position=np.array([c, c, 0.0]),
            )

    def _set_state(self, state: RoverState) -> None:
        self.state = state
        self.mast = (state.mast_yaw, state.mast_pitch)

    def _steps_left(self) -> int:
        return 0 if self.plan is None else max(0, len(self.plan) - self.next_index)

    async def _replan(self, reason: PlanReason) -> None:
        """ergodicCoarsePlanner(p, Phi_c), charged; falls back when it fails."""
        assert self.state is not None
        phi = await self._attempt("phi_c", self.rover.phi_c)
        if phi is not None:
            self.phi_c = phi.phi
        reply = None
        if self.phi_c is not None:
            start = (self.state.x, self.state.y, self.state.heading)
            steps = self.steps_since_planner if self.count.coarse_plans else 0

            async def plan() -> CoarsePlanReply:
                track = np.array(self.body_track, dtype=float).reshape(-1, 2)
                r = await self.rover.coarse_plan(self.phi_c, start, steps, track)
                await self._charge("coarse", r.solve_ms)
                _check_coarse_plan(r.states)
                return r

            reply = await self._attempt("coarse plan", plan)
        if reply is not None:
            if reply.status in DEGRADED_STATUS:
                log.warning(
                    "coarse planner status %s: adopting its best feasible plan", reply.status
                )
            self.count.coarse_plans += 1
            if reason != "initial":
                self.count.coarse_replans += 1
            self._adopt(np.asarray(reply.states, dtype=float), reply.ergodic_metric, reason)
            self.steps_since_planner = 0
            log.info(
                "coarse plan (%s): %d steps, E = %.4g, status %s, %d iterations, %.0f ms",
                reason,
                len(reply.states) - 1,
                reply.ergodic_metric,
                reply.status,
                reply.iterations,
                reply.solve_ms,
            )
            return
        self.count.fallbacks += 1
        if self._steps_left() > 0:
            log.warning(
                "coarse plan (%s) failed: keeping the %d steps left of the previous plan",
                reason,
                self._steps_left(),
            )
            self._publish_plan(self.plan[self.next_index - 1 :], math.nan, "failed-fallback")
            return
        log.warning(
            "coarse plan (%s) failed and no plan left: one straight step of %.1f m",
            reason,
            self.config.fallback_step_m,
        )
        self._adopt(self._straight_step(), math.nan, "failed-fallback")

    def _adopt(self, states: np.ndarray, metric: float, reason: PlanReason) -> None:
        self.plan = states
        self.next_index = 1
        self._publish_plan(states, metric, reason)

    def _publish_plan(self, states: np.ndarray, metric: float, reason: PlanReason) -> None:
        """PlanEvent of the plan now followed; a fallback has no metric and reports -1."""
        self.rover.plan_adopted(
            PlanEvent(
                time_s=self.rover.now(),
                states=np.array(states, dtype=float),
                ergodic_metric=metric if math.isfinite(metric) else -1.0,
                reason=reason,
            )
        )

    def _straight_step(self) -> np.ndarray:
        """(2, 3) plan: one step ahead, or toward the centre if that leaves the workspace."""
        assert self.state is not None
        x, y, h = self.state.x, self.state.y, self.state.heading
        d = self.config.fallback_step_m
        lo, hi = (
            self.config.workspace_margin_m,
            self.config.workspace_m - self.config.workspace_margin_m,
        )
        tx, ty = x + d * math.cos(h), y + d * math.sin(h)
        if not (lo <= tx <= hi and lo <= ty <= hi):
            c = self.config.workspace_m / 2.0
            h = math.atan2(c - y, c - x)
            tx, ty = x + d * math.cos(h), y + d * math.sin(h)
        return np.array([[x, y, self.state.heading], [tx, ty, h]])

    async def _drive_next(self) -> None:
        """Step robot body pose: drive to the next waypoint within the time left."""
        if self._steps_left() == 0:
            return
        assert self.plan is not None
        m, size = self.config.workspace_margin_m, self.config.workspace_m
        x, y = np.clip(self.plan[self.next_index, :2], m, size - m)
        budget = max(1.0, min(self.config.drive_timeout_s, self.config.end_s - self.rover.now()))
        self.next_index += 1
        self.steps_since_planner += 1
        reply = await self._attempt("drive", lambda: self.rover.drive(float(x), float(y), budget))
        if reply is None:
            self.count.fallbacks += 1
            log.warning("drive to (%.1f, %.1f) m failed: waypoint skipped", x, y)
            return
        self._set_state(reply.state)
        if not reply.reached:
            log.warning(
                "waypoint (%.1f, %.1f) m not reached in %.0f s: at (%.1f, %.1f) m",
                x,
                y,
                reply.elapsed_s,
                reply.state.x,
                reply.state.y,
            )

    # camera ----------------------------------------------------------------------------
    async def _sweep(self) -> bool:
        """The camera sweep of this coarse step; True if a detection changed Phi_c."""
        applied0 = self.count.detections_applied
        if self.config.method == "bl-eto":
            await self._sweep_bl_eto()
        elif self.config.method == "fixed":
            await self._image_at(0.0, math.radians(self.config.fixed_pitch_deg), None)
        else:
            for yaw, pitch in self.random_targets(self.count.coarse_steps):
                if self._over():
                    break
                await self._image_at(yaw, pitch, None)
        return self.count.detections_applied > applied0

    def random_targets(self, step: int) -> np.ndarray:
        """(T, 2) yaw, pitch [rad] of the random camera path at coarse step ``step``."""
        c = self.config
        rng = np.random.default_rng([c.seed, step])
        n = c.images_per_sweep
        yaw = rng.uniform(-c.random_yaw_limit_deg, c.random_yaw_limit_deg, n)
        pitch = rng.uniform(c.random_pitch_min_deg, c.random_pitch_max_deg, n)
        return np.radians(np.stack([yaw, pitch], axis=1))

    def fan_targets(self, n: int) -> np.ndarray:
        """(n, 2) fallback camera poses: yaw over +-fallback_fan_deg at the fixed pitch [rad]."""
        fan = self.config.fallback_fan_deg
        yaw = np.linspace(-fan, fan, n) if n > 1 else np.zeros(1)
        pitch = np.full(n, self.config.fixed_pitch_deg)
        return np.radians(np.stack([yaw, pitch], axis=1))

    def camera_position(self) -> np.ndarray:
        """Camera optical centre in the world (3,) [m], as the simulator reports it."""
        assert self.state is not None
        return np.asarray(self.state.camera_position, dtype=float)

    async def _sweep_bl_eto(self) -> None:
        """Fine loop of Algorithm 1: plan T camera steps on Phi_f, replan after a detection."""
        assert self.state is not None
        T_f = self.config.images_per_sweep
        sweep_id = f"s{self.count.coarse_steps:05d}-t{self.rover.now():.1f}"
        position, R_wb = self.camera_position(), np.asarray(self.state.R_world_body)
        visited: list[tuple[float, float]] = []
        phi_f = await self._attempt(
            f"phi_f {sweep_id}", lambda: self.rover.phi_f(sweep_id, position, R_wb)
        )
        targets = None
        if phi_f is not None:
            targets = await self._fine_plan(phi_f.phi, T_f, visited)
        if targets is None:
            self.count.fallbacks += 1
            log.warning(
                "sweep %s: no fine plan, imaging a fan at %.0f deg pitch",
                sweep_id,
                self.config.fixed_pitch_deg,
            )
            targets = self.fan_targets(T_f)
        j = 0
        for s in range(T_f):
            if self._over():
                return
            if j >= len(targets):  # a short plan: finish the sweep with the fan
                targets, j = self.fan_targets(T_f - s), 0
            yaw, pitch = targets[j]
            j += 1
            imaged, rock, phi_f_changed = await self._image_at(float(yaw), float(pitch), sweep_id)
            if imaged and self.mast is not None:
                visited.append(self.mast)
            left = T_f - s - 1
            if not (rock and phi_f_changed and left > 0):
                continue
            log.info(
                "sweep %s: rock seen at camera step %d, fine replan for %d steps", sweep_id, s, left
            )
            fresh = await self._attempt(
                f"phi_f {sweep_id}", lambda: self.rover.phi_f(sweep_id, position, R_wb)
            )
            replanned = None if fresh is None else await self._fine_plan(fresh.phi, left, visited)
            if replanned is None:
                self.count.fallbacks += 1
                log.warning(
                    "sweep %s: fine replan failed, keeping the current camera plan", sweep_id
                )
                continue
            self.count.fine_replans += 1
            targets, j = replanned, 0

    async def _fine_plan(
        self, phi: np.ndarray, steps: int, visited: list[tuple[float, float]]
    ) -> np.ndarray | None:
        """ergodicFinePlanner(theta, psi, Phi_f) for ``steps`` poses, charged; None on failure."""
        start = self.mast or (0.0, 0.0)
        seen = np.array(visited, dtype=float).reshape(-1, 2) if visited else None

        async def plan() -> FinePlanReply:
            r = await self.rover.fine_plan(phi, start, steps, seen)
            await self._charge("fine", r.solve_ms)
            return r

        reply = await self._attempt("fine plan", plan)
        if reply is None:
            return None
        states = np.asarray(reply.states, dtype=float)
        if states.ndim != 2 or states.shape[1] != 2 or len(states) == 0:
            log.warning("fine plan has shape %s, expected (%d, 2)", states.shape, steps)
            return None
        if not np.all(np.isfinite(states)):
            log.warning("fine plan is not finite")
            return None
        if reply.status in DEGRADED_STATUS:
            log.warning("fine planner status %s: using its best plan", reply.status)
        self.count.fine_plans += 1
        return states[:steps]

    async def _image_at(
        self, yaw: float, pitch: float, sweep_id: str | None
    ) -> tuple[bool, bool, bool]:
        """Point, capture, classify, update the maps.

        Returns:
            (imaged, rock, phi_f_changed): an image was captured; it showed a rock; the map
            server raised the sweep's Phi_f with it.
        """
        yaw = float(np.clip(yaw, -math.radians(YAW_LIMIT_DEG), math.radians(YAW_LIMIT_DEG)))
        pitch = float(np.clip(pitch, math.radians(PITCH_MIN_DEG), math.radians(PITCH_MAX_DEG)))
        if self.mast is None or max(abs(self.mast[0] - yaw), abs(self.mast[1] - pitch)) > 1e-4:
            pointed = await self._attempt("point camera", lambda: self.rover.point(yaw, pitch))
            if pointed is None:
                self.mast = None
                self.count.skipped_images += 1
                log.warning(
                    "camera step at (%.0f, %.0f) deg skipped: could not point",
                    math.degrees(yaw),
                    math.degrees(pitch),
                )
                return False, False, False
            self.mast = (pointed.yaw, pointed.pitch)
        image = await self._attempt("capture", self.rover.capture)
        if image is None:
            self.count.skipped_images += 1
            log.warning(
                "camera step at (%.0f, %.0f) deg skipped: no image",
                math.degrees(yaw),
                math.degrees(pitch),
            )
            return False, False, False
        self.count.images += 1
        label = await self._attempt(
            f"classify {image.image_id}", lambda: self.rover.classify(image)
        )
        if label is None:
            self.count.unclassified_images += 1
            return True, False, False
        await self._report_imaged(image)
        if label.detection is None:
            return True, False, False
        self.count.detections += 1
        det = label.detection
        where = "off-terrain"
        if det.position is not None:
            where = f"({det.position[0]:.1f}, {det.position[1]:.1f}) m"
        update = await self._attempt(
            f"map update {image.image_id}", lambda: self.rover.update(det, sweep_id)
        )
        if update is None:
            log.warning(
                "detection %s (%s at %s) not applied to the maps", image.image_id, det.label, where
            )
            return True, True, False
        if update.applied:
            self.count.detections_applied += 1
        log.info(
            "detection %s: %s (%.2f) at %s, %s",
            image.image_id,
            det.label,
            det.confidence,
            where,
            f"Phi_c v{update.version}" if update.applied else f"clipped ({update.detail})",
        )
        return True, True, update.fine_applied

    async def _report_imaged(self, image: Image) -> None:
        """The image's ground has been seen (Phi_c lowers there), before its detection."""
        reply = await self._attempt(f"imaged {image.image_id}", lambda: self.rover.imaged(image))
        if reply is not None and reply.applied:
            self.count.imaged_applied += 1


def _check_coarse_plan(states: np.ndarray) -> None:
    """Raise a (non-retryable) RoverError unless ``states`` is a finite (T+1, 3) plan."""
    states = np.asarray(states)
    if states.ndim != 2 or states.shape[1] != 3 or len(states) < 2:
        raise RoverError(
            "coarse plan", f"states have shape {states.shape}, expected (T+1, 3)", retryable=False
        )
    if not np.all(np.isfinite(states)):
        raise RoverError("coarse plan", "states are not finite", retryable=False)
