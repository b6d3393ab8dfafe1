"""The nested schedule of BL-ETO: Algorithm 1 of the paper, over a small `Rover` interface.

Paper: "Bi-Level Image-Guided Ergodic Exploration with Applications to Planetary Rovers",
Algorithm 1 and Sec. IV-B/C. One coarse step of `Mission.run`:

1. if the body plan is used up: replan it (pose, Phi_c, coarse planner; charged);
2. camera sweep from the current body pose (method dependent, below);
3. if the sweep applied a detection to Phi_c: replan the body from the current pose (charged);
4. drive to the next waypoint of the body plan (the simulator drives the wheels);
5. publish a `MissionStatus`.

until the mission clock reaches ``minutes``. The camera sweep is the method's (paper Sec. V-B,
Table I; one module each in `services.executive.methods`): ``bl-eto`` plans T =
``images_per_sweep`` camera poses on Phi_f and replans after a detection, ``fixed`` takes one
image straight ahead, ``random`` T images at random poses, and so on. A method sees one sweep
through a `SweepContext` (services/executive/sweep_context.py; `_Sweep` here builds it), never
the `Mission`. Each image is one `Mission.image_at` (point, capture, classify, imaged ground,
map update), which returns an `ImageOutcome` and counts it; `Counters` builds the mission's
`MissionStatus` and `MissionDone`. The parameters are `MissionConfig` (services/executive/
config.py).

Body replanning after detections applies to every method (same ETO body planner), and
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

Resuming (issue #14): at the start of every coarse step the mission's progress (`progress`:
counters, pose, plan, track, mission time) goes to ``on_boundary`` (the shell checkpoints
it), and `Rover.begin` names the step. A restarted executive resumes from the last progress and
redoes that step from its beginning: its requests are the same, in the same order, under the
same names, so the servers answer those they had done from their reply windows and nothing is
applied twice; the counters come out as in a run without the restart.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal, TypeVar

import numpy as np

from common.mast import clamp_to_mast
from common.messages import (
    END_OF_MISSION,
    MAX_HORIZON,
    CoarsePlanReply,
    FinePlanReply,
    Image,
    MissionDone,
    MissionStatus,
    PhiCKind,
    PhiFKind,
    PhiFReply,
    PlanEvent,
    PlannerStatus,
    RoverState,
    decode,
    encode,
)
from common.time_model import TimeModel
from services.executive.config import MissionConfig
from services.executive.methods import METHODS, CameraMethod
from services.executive.rover import Rover, RoverError, ServiceGone
from services.executive.spiral import route_plan, spiral_route
from services.executive.sweep_context import ImageOutcome

log = logging.getLogger("executive.schedule")

T = TypeVar("T")

PlanReason = Literal["initial", "detection", "exhausted", "failed-fallback"]

#: Planner statuses whose (best feasible) plan is used with a warning.
DEGRADED_STATUS: tuple[PlannerStatus, ...] = ("failed", "max_iter")
#: Largest single `advance` the simulator accepts (AdvanceRequest.seconds) [s].
MAX_ADVANCE_S = 600.0


# --------------------------------------------------------------------------------------------
# The mission
# --------------------------------------------------------------------------------------------


@dataclass
class Counters:
    """What the mission did so far; the one source of its MissionStatus and MissionDone."""

    coarse_steps: int = 0  # body steps attempted (sweep + drive)
    images: int = 0  # images captured
    detections: int = 0  # classifications that carried a rock detection
    detections_applied: int = 0  # ... of which changed Phi_c (not clipped)
    imaged_applied: int = 0  # images whose ground lowered Phi_c
    coarse_plans: int = 0  # coarse planner replies adopted, the initial one included
    coarse_replans: int = 0  # ... after the initial one (detection or plan used up)
    fine_plans: int = 0  # fine planner replies adopted
    fine_replans: int = 0  # ... after a detection within a sweep
    planning_s: float = 0.0  # mission time charged for plans (common/time_model.py) [s]
    fallbacks: int = 0  # plans replaced by a fallback, waypoints skipped
    skipped_images: int = 0  # camera steps without an image (point or capture failed)
    unclassified_images: int = 0  # images whose classification failed

    def add_image(self, outcome: ImageOutcome) -> None:
        """Count one camera step."""
        if not outcome.captured:
            self.skipped_images += 1
            return
        self.images += 1
        self.unclassified_images += not outcome.classified
        self.imaged_applied += outcome.ground_lowered
        self.detections += outcome.detection
        self.detections_applied += outcome.phi_c_changed

    def add_plan(self, kind: Literal["coarse", "fine"], replan: bool) -> None:
        """Count one adopted plan (``replan``: not the first of the mission / of the sweep)."""
        if kind == "coarse":
            self.coarse_plans += 1
            self.coarse_replans += replan
        else:
            self.fine_plans += 1
            self.fine_replans += replan

    def _reported(self) -> dict[str, int]:
        return {
            "images": self.images,
            "detections": self.detections,
            "coarse_replans": self.coarse_replans,
            "fine_replans": self.fine_replans,
        }

    def status(
        self, time_s: float, method: str, phase: str, state: RoverState | None
    ) -> MissionStatus:
        """The mission's status after a coarse step (``phase`` "exploring") or at its end."""
        return MissionStatus(
            time_s=time_s,
            method=method,
            phase=phase,
            coarse_step=self.coarse_steps,
            odometer_m=state.odometer_m if state else 0.0,
            x=state.x if state else 0.0,
            y=state.y if state else 0.0,
            **self._reported(),
        )

    def done(self, time_s: float, method: str, reason: str) -> MissionDone:
        """The mission's summary when it ends (for whatever ``reason``)."""
        return MissionDone(
            time_s=time_s,
            method=method,
            reason=reason,
            coarse_steps=self.coarse_steps,
            planning_s=self.planning_s,
            **self._reported(),
        )


class MissionStopped(Exception):
    """The mission cannot go on (clock stalled, cannot start, rover tipped over); carries the
    reason."""


def _array_out(a: np.ndarray | None) -> dict[str, Any] | None:
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype=np.float64)
    return {"shape": list(a.shape), "data": a.tobytes()}


def _array_in(d: dict[str, Any] | None) -> np.ndarray | None:
    if d is None:
        return None
    return np.frombuffer(d["data"], dtype=np.float64).reshape(d["shape"]).copy()


class Mission:
    """Algorithm 1 over a `Rover`: call `run` once; it returns the `MissionDone` summary.

    ``on_boundary`` receives the mission's `progress` at the start of every coarse step (the
    shell checkpoints it); ``resume`` is such a progress to go on from instead of starting.
    """

    def __init__(
        self,
        rover: Rover,
        config: MissionConfig,
        time_model: TimeModel,
        on_boundary: Callable[[dict[str, Any]], None] | None = None,
        resume: dict[str, Any] | None = None,
    ) -> None:
        self.rover = rover
        self.config = config
        self.time_model = time_model
        self.camera: CameraMethod = METHODS[config.method](config)
        self.on_boundary = on_boundary
        self.count = Counters()
        self.state: RoverState | None = None
        self.mast: tuple[float, float] | None = None
        self.phi_c: np.ndarray | None = None
        self.plan: np.ndarray | None = None  # (T+1, 3) x, y, heading of the adopted body plan
        self.next_index = 1  # next waypoint of `plan`
        self.steps_since_planner = 0  # body steps since the planner's last adopted plan
        self.body_track: list[tuple[float, float]] = []  # position at every coarse step [m]
        self.route_origin: tuple[float, float, float] | None = None  # spiral body: its start
        self.route_first = 0  # spiral body: route index of the plan's first waypoint
        self._stalled = 0
        self._resume = resume

    # progress (checkpoint and resume) --------------------------------------------------
    def progress(self) -> dict[str, Any]:
        """Everything the mission knows at a coarse step's start, as plain data (msgpack)."""
        return {
            "step": f"s{self.count.coarse_steps}",
            "time_s": self.rover.now(),
            "count": asdict(self.count),
            "state": None if self.state is None else encode(self.state),
            "mast": None if self.mast is None else list(self.mast),
            "phi_c": _array_out(self.phi_c),
            "plan": _array_out(self.plan),
            "next_index": self.next_index,
            "steps_since_planner": self.steps_since_planner,
            "body_track": [list(p) for p in self.body_track],
            "stalled": self._stalled,
            "route_origin": None if self.route_origin is None else list(self.route_origin),
            "route_first": self.route_first,
        }

    def _restore(self, p: dict[str, Any]) -> None:
        self.count = Counters(**p["count"])
        self.state = None if p["state"] is None else decode(p["state"], RoverState)
        self.mast = None if p["mast"] is None else (float(p["mast"][0]), float(p["mast"][1]))
        self.phi_c = _array_in(p["phi_c"])
        self.plan = _array_in(p["plan"])
        self.next_index = int(p["next_index"])
        self.steps_since_planner = int(p["steps_since_planner"])
        self.body_track = [(float(x), float(y)) for x, y in p["body_track"]]
        self._stalled = int(p["stalled"])
        origin = p.get("route_origin")
        self.route_origin = None if origin is None else (
            float(origin[0]), float(origin[1]), float(origin[2]))
        self.route_first = int(p.get("route_first", 0))
        self.rover.begin(p["step"], float(p["time_s"]))
        log.warning(
            "resuming at coarse step %d (%s), mission time %.1f s: %d images, %d detections",
            self.count.coarse_steps,
            p["step"],
            float(p["time_s"]),
            self.count.images,
            self.count.detections,
        )

    def _boundary(self) -> None:
        """A coarse step begins: name it, hand the progress to ``on_boundary``."""
        progress = self.progress()
        self.rover.begin(progress["step"], progress["time_s"])
        if self.on_boundary is not None:
            self.on_boundary(progress)

    # top level -------------------------------------------------------------------------
    async def run(self) -> MissionDone:
        """Explore until the mission end time; never raises on a failed operation."""
        reason = END_OF_MISSION
        try:
            if self._resume is None:
                self.rover.begin("start", self.rover.now())
                await self._wait_for_start()
                await self._refresh_pose()
                await self._replan("initial")
            else:
                self._restore(self._resume)
            while not self.over():
                self._boundary()
                await self._coarse_step()
        except MissionStopped as exc:
            reason = str(exc)
            log.error("mission stopped: %s", reason)
        except ServiceGone as exc:
            reason = f"service {exc.service} gone: {exc.reason}"
            log.error("mission stopped: %s", reason)
        self.rover.begin("end", self.rover.now())
        self._report("done")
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
        return c.done(self.rover.now(), self.config.method, reason)

    async def _coarse_step(self) -> None:
        """One iteration of the coarse loop: sweep, maybe replan, drive, report."""
        t0, images0, detections0 = self.rover.now(), self.count.images, self.count.detections
        assert self.state is not None
        self.body_track.append((self.state.x, self.state.y))
        if self._steps_left() == 0:
            await self._replan("exhausted")
        applied = await self._sweep()
        if self.over():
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
        self._report("exploring")
        self._check_progress(t0)

    def _report(self, phase: str) -> None:
        """Publish the mission's status (`Rover.status`)."""
        status = self.count.status(self.rover.now(), self.config.method, phase, self.state)
        self.rover.status(status)

    def over(self) -> bool:
        """The mission's end time has come."""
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
                "advance to start", functools.partial(self.rover.advance, seconds, "start delay")
            )
            if reply is None:
                raise MissionStopped("cannot advance mission time to the start delay")
        log.info(
            "exploration starts at %.1f min (method %s)",
            self.rover.now() / 60.0,
            self.config.method,
        )

    def _position(self) -> tuple[float, float]:
        return (self.state.x, self.state.y) if self.state else (0.0, 0.0)

    # retries and fallbacks -------------------------------------------------------------
    def fallback(self, message: str, *args: object) -> None:
        """A plan replaced by a fallback or a waypoint skipped: counted and logged."""
        self.count.fallbacks += 1
        log.warning(message, *args)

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
        else:
            self.count.planning_s += seconds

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
        if self.config.body == "spiral":
            self._follow_spiral(reason)
            return
        kind: PhiCKind = getattr(self.camera, "body_map", "paper")
        if kind == "paper":  # the paper's request, as it always was
            phi = await self._attempt("phi_c", self.rover.phi_c)
        else:
            phi = await self._attempt("phi_c", lambda: self.rover.phi_c(kind))
        if phi is not None:
            self.phi_c = phi.phi
        reply = None
        if self.phi_c is not None:
            start = (self.state.x, self.state.y, self.state.heading)
            # the warm start shifts by the steps driven since; beyond the message's bound
            # (plans failing for a long time) nothing of the old plan is left to shift
            steps = min(self.steps_since_planner, MAX_HORIZON) if self.count.coarse_plans else 0

            async def plan() -> CoarsePlanReply:
                track = np.array(self.body_track, dtype=float).reshape(-1, 2)
                assert self.phi_c is not None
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
            self.count.add_plan("coarse", replan=reason != "initial")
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
        if self._steps_left() > 0:
            self.fallback(
                "coarse plan (%s) failed: keeping the %d steps left of the previous plan",
                reason,
                self._steps_left(),
            )
            assert self.plan is not None  # steps are left of it
            self._publish_plan(self.plan[self.next_index - 1 :], math.nan, "failed-fallback")
            return
        self.fallback(
            "coarse plan (%s) failed and no plan left: one straight step of %.1f m",
            reason,
            self.config.fallback_step_m,
        )
        self._adopt(self._straight_step(), math.nan, "failed-fallback")

    def _follow_spiral(self, reason: PlanReason) -> None:
        """The spiral body (`services.executive.spiral`): the next waypoints of the route,
        from where the rover is; no planner, so no plan counted and nothing charged."""
        assert self.state is not None
        c = self.config
        if self.route_origin is None:
            self.route_origin = (self.state.x, self.state.y, self.state.heading)
        x0, y0, h0 = self.route_origin
        route = spiral_route((x0, y0), h0, c.spiral_spacing_m, c.spiral_step_m,
                             c.workspace_m, c.spiral_spacing_m / 2.0)
        driven = max(0, self.next_index - 2) if self.plan is not None else 0
        states, self.route_first = route_plan(
            route, (self.state.x, self.state.y), self.state.heading,
            self.route_first + driven, c.spiral_horizon)
        self._adopt(states, math.nan, reason)
        self.steps_since_planner = 0
        log.info("spiral body (%s): route waypoint %d of %d", reason, self.route_first,
                 len(route))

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
            self.fallback("drive to (%.1f, %.1f) m failed: waypoint skipped", x, y)
            return
        self._set_state(reply.state)
        if reply.flipped:  # no drive, image or plan can help a rover on its side
            raise MissionStopped(
                f"rover tipped over driving to ({x:.1f}, {y:.1f}) m, at "
                f"({reply.state.x:.1f}, {reply.state.y:.1f}) m"
            )
        if not reply.reached:
            log.warning(
                "waypoint (%.1f, %.1f) m not reached in %.0f s: at (%.1f, %.1f) m",
                x,
                y,
                reply.elapsed_s,
                reply.state.x,
                reply.state.y,
            )

    # camera: what a method's sweep uses ------------------------------------------------
    async def _sweep(self) -> bool:
        """The camera sweep of this coarse step; True if a detection changed Phi_c."""
        applied0 = self.count.detections_applied
        await self.camera.sweep(_Sweep(self))
        return self.count.detections_applied > applied0

    def fan_targets(self, n: int) -> np.ndarray:
        """(n, 2) fallback camera poses: yaw over +-fallback_fan_deg at the fixed pitch [rad]."""
        fan = self.config.fallback_fan_deg
        yaw = np.linspace(-fan, fan, n) if n > 1 else np.zeros(1)
        pitch = np.full(n, self.config.fixed_pitch_deg)
        return np.radians(np.stack([yaw, pitch], axis=1))

    async def sweep_map(
        self, sweep_id: str, kind: PhiFKind = "paper", with_view: bool = False
    ) -> PhiFReply | None:
        """The map server's Phi_f of sweep ``sweep_id`` (of ``kind``, with the ground in view
        from this stop if ``with_view``) from the current body pose; None on failure."""
        assert self.state is not None
        state = self.state
        # the camera's optical centre in the world (3,) [m], as the simulator reports it
        position = np.asarray(state.camera_position, dtype=float)
        R_wb = np.asarray(state.R_world_body)
        if kind == "paper" and not with_view:  # the paper's request, as it always was
            return await self._attempt(
                f"phi_f {sweep_id}", lambda: self.rover.phi_f(sweep_id, position, R_wb)
            )
        body = np.array([state.x, state.y, state.z])
        return await self._attempt(
            f"phi_f {sweep_id}",
            lambda: self.rover.phi_f(sweep_id, position, R_wb, kind, body, with_view),
        )

    async def fine_plan(
        self,
        phi: np.ndarray,
        steps: int,
        visited: list[tuple[float, float]],
        replan: bool = False,
        footprint_deg: tuple[float, float] | None = None,
        max_slew_deg: float | None = None,
    ) -> np.ndarray | None:
        """ergodicFinePlanner(theta, psi, Phi_f) for ``steps`` poses, charged and counted
        (``replan``: after a detection in the sweep; ``footprint_deg`` and ``max_slew_deg``:
        the metric of the images' footprints and the slew bound, bl-eto+; None: the
        planner's own); (<= steps, 2) [rad], None on failure."""
        start = self.mast or (0.0, 0.0)
        seen = np.array(visited, dtype=float).reshape(-1, 2) if visited else None

        async def plan() -> FinePlanReply:
            if footprint_deg is None and max_slew_deg is None:  # the paper's request
                r = await self.rover.fine_plan(phi, start, steps, seen)
            else:
                r = await self.rover.fine_plan(
                    phi, start, steps, seen, footprint_deg, max_slew_deg
                )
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
        self.count.add_plan("fine", replan)
        return states[:steps]

    async def charge_camera_plan(self, solve_ms: float, replan: bool = False) -> None:
        """A camera plan made by the method itself (nbv): charged and counted as a fine plan,
        so every planned camera pays the time model's ``fine_plan_s``."""
        await self._charge("fine", solve_ms)
        self.count.add_plan("fine", replan)

    async def image_at(self, yaw: float, pitch: float, sweep_id: str | None = None) -> ImageOutcome:
        """Point, capture, classify, report the imaged ground, apply a detection; counted.

        ``sweep_id`` names the sweep whose Phi_f a detection raises (bl-eto), None for none.
        """
        outcome = await self._take_image(yaw, pitch, sweep_id)
        self.count.add_image(outcome)
        return outcome

    async def _take_image(self, yaw: float, pitch: float, sweep_id: str | None) -> ImageOutcome:
        yaw, pitch = clamp_to_mast(yaw, pitch)
        if self.mast is None or max(abs(self.mast[0] - yaw), abs(self.mast[1] - pitch)) > 1e-4:
            pointed = await self._attempt("point camera", lambda: self.rover.point(yaw, pitch))
            if pointed is None:
                self.mast = None
                log.warning(
                    "camera step at (%.0f, %.0f) deg skipped: could not point",
                    math.degrees(yaw),
                    math.degrees(pitch),
                )
                return ImageOutcome()
            self.mast = (pointed.yaw, pointed.pitch)
        image = await self._attempt("capture", self.rover.capture)
        if image is None:
            log.warning(
                "camera step at (%.0f, %.0f) deg skipped: no image",
                math.degrees(yaw),
                math.degrees(pitch),
            )
            return ImageOutcome()
        label = await self._attempt(
            f"classify {image.image_id}", lambda: self.rover.classify(image)
        )
        if label is None:
            return ImageOutcome(captured=True)
        seen = ImageOutcome(
            captured=True, classified=True, ground_lowered=await self._report_imaged(image)
        )
        if label.detection is None:
            return seen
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
            return replace(seen, detection=True)
        log.info(
            "detection %s: %s (%.2f) at %s, %s",
            image.image_id,
            det.label,
            det.confidence,
            where,
            f"Phi_c v{update.version}" if update.applied else f"clipped ({update.detail})",
        )
        return replace(
            seen,
            detection=True,
            phi_c_changed=update.applied,
            phi_f_changed=update.fine_applied,
        )

    async def _report_imaged(self, image: Image) -> bool:
        """The image's ground has been seen (Phi_c lowers there), before its detection;
        True if the map server applied it."""
        reply = await self._attempt(f"imaged {image.image_id}", lambda: self.rover.imaged(image))
        return reply is not None and reply.applied


class _Sweep:
    """One sweep of ``mission`` as its camera method sees it (`SweepContext`): the mission's
    camera operations, the camera's pose and the sweep's name, nothing else of the mission."""

    def __init__(self, mission: Mission) -> None:
        self._mission = mission
        self.step = mission.count.coarse_steps
        self.sweep_id = f"s{self.step:05d}-t{mission.rover.now():.1f}"
        self.over = mission.over
        self.image_at = mission.image_at
        self.sweep_map = mission.sweep_map
        self.fine_plan = mission.fine_plan
        self.fan_targets = mission.fan_targets
        self.fallback = mission.fallback
        self.charge_camera_plan = mission.charge_camera_plan

    @property
    def mast(self) -> tuple[float, float] | None:
        return self._mission.mast


def _check_coarse_plan(states: np.ndarray) -> None:
    """Raise a (non-retryable) RoverError unless ``states`` is a finite (T+1, 3) plan."""
    states = np.asarray(states)
    if states.ndim != 2 or states.shape[1] != 3 or len(states) < 2:
        raise RoverError(
            "coarse plan", f"states have shape {states.shape}, expected (T+1, 3)", retryable=False
        )
    if not np.all(np.isfinite(states)):
        raise RoverError("coarse plan", "states are not finite", retryable=False)
