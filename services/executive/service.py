"""Executive service: runs the BL-ETO mission schedule (`schedule.Mission`) over the bus.

``python -m services.executive [--set method="fixed"] [--set workspace.minutes=90]``

Waits (bounded) for the liveliness tokens of the services it drives, then runs the mission to
its end time and exits 0 after publishing `MissionDone` (or, with ``stay_after_done``, keeps
serving its history until it is stopped). Every request has a wall-clock timeout
(``timeouts``); a service that vanishes (no responder) is waited for up to ``service_wait_s``,
then the mission stops with that reason. Mission time is the time stamp of the simulator's
latest reply (the mission's decisions are taken between replies), never wall time.

Durable (issue #14): the mission's progress is checkpointed at the start of every coarse step
(`schedule.Mission.progress`, fsynced, tagged with the mission id); a restarted executive
resumes there and redoes the step. Its requests are named after the step and their order in
it (``<mission>:<step>:<n>``; a retry after a failure keeps its name), so the servers answer
the requests they had done from their reply windows, and its mission time comes from those
replies, so the redone step is the same step. What it publishes (status, plans, downlinks,
`MissionDone`) is logged first (``executive_history``): a subscriber that was down reads it.
"""

from __future__ import annotations

import asyncio
import hashlib
import time
from collections import defaultdict
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, Field, model_validator

from common.durable import Checkpoint, PublicationLog
from common.keys import service_from_alive_key
from common.messages import (
    AdvanceReply,
    AdvanceRequest,
    Classification,
    CoarsePlanReply,
    CoarsePlanRequest,
    Detection,
    DetectionUpdate,
    DriveReply,
    DriveRequest,
    Empty,
    FinePlanEvent,
    FinePlanReply,
    FinePlanRequest,
    GroundImaged,
    HistoryReply,
    HistoryRequest,
    Image,
    MapUpdateReply,
    Message,
    MissionDone,
    MissionStatus,
    PhiCKind,
    PhiCReply,
    PhiCRequest,
    PhiFKind,
    PhiFReply,
    PlanEvent,
    PointCameraReply,
    PointCameraRequest,
    RoverState,
    SweepRequest,
    decode,
    encode,
)
from common.requests import BusError, NoResponder, RemoteError, RequestTimeout
from common.service import Service, ServiceConfig
from common.wiring import Call, Pub, server_of
from common.wiring import ExecutivePorts as P
from common.workspace import adopt
from services.executive.config import MissionConfig
from services.executive.rover import RoverError, ServiceGone
from services.executive.schedule import Counters, Mission

M = TypeVar("M", bound=Message)
Q = TypeVar("Q", bound=Message)
R = TypeVar("R", bound=Message)


class CallTimeouts(BaseModel):
    """Wall-clock timeout of each request kind [s] (the key attribute names of RoverKeys)."""

    pose: float = Field(5.0, gt=0.0, description="body pose from the simulator [s wall]")
    phi_c: float = Field(10.0, gt=0.0, description="Phi_c from the map server [s wall]")
    coarse_plan: float = Field(30.0, gt=0.0, description="coarse (body) plan [s wall]")
    phi_f: float = Field(30.0, gt=0.0, description="build Phi_f of a sweep [s wall]")
    fine_plan: float = Field(20.0, gt=0.0, description="fine (camera) plan [s wall]")
    point_camera: float = Field(15.0, gt=0.0, description="mast slew [s wall]")
    capture: float = Field(15.0, gt=0.0, description="render an image [s wall]")
    classify: float = Field(10.0, gt=0.0, description="classify an image [s wall]")
    map_update: float = Field(10.0, gt=0.0, description="apply a detection [s wall]")
    drive: float = Field(120.0, gt=0.0, description="drive one body step [s wall]")
    advance: float = Field(30.0, gt=0.0, description="charge parked time [s wall]")




class ExecutiveConfig(ServiceConfig, MissionConfig):
    """The schedule's parameters (`MissionConfig`) plus how to reach the other services."""

    timeouts: CallTimeouts = Field(
        default_factory=CallTimeouts, description="wall-clock timeout per request kind [s]"
    )
    required_services: list[str] = Field(
        default_factory=lambda: [
            "sim_bridge",
            "perception",
            "map_server",
            "coarse_planner",
            "fine_planner",
        ],
        description="liveliness tokens awaited before the mission starts",
    )
    startup_timeout_s: float = Field(
        120.0, gt=0.0, description="wait for the required services at start [s wall]"
    )
    service_wait_s: float = Field(
        30.0, gt=0.0, description="wait for a vanished service to come back [s wall]"
    )
    linger_s: float = Field(
        0.3, ge=0.0, description="let the last messages leave before the session closes [s wall]"
    )
    prior_wait_s: float = Field(
        30.0,
        ge=0.0,
        description="wait for the uplinked science prior to be on board (Phi_c version >= 1) "
        "before the first plan; the rover never waits longer [s wall]",
    )
    stay_after_done: bool = Field(
        False,
        description="after MissionDone keep serving the history until stopped, so a "
        "subscriber restarted later still reads the mission's last word (deploy/up.py)",
    )
    history_idle_s: float = Field(
        60.0,
        gt=0.0,
        description="with stay_after_done: exit 0 once no evaluator has been alive for this "
        "long after MissionDone (nobody is left to read the history: an evaluator lost for "
        "good must not keep the mission from ending) [s wall]",
    )

    @model_validator(mode="after")
    def _mission_in_the_workspace(self) -> ExecutiveConfig:
        """The mission's length and square are the workspace's ([common.workspace])."""
        ws = self.workspace
        adopt(self, {"minutes": ws.minutes, "workspace_m": ws.size_m}, "[executive]")
        return self


#: What the executive publishes that a restarted subscriber must be able to read again.
LOGGED_TOPICS = (
    "mission_status",
    "plan_events",
    "mission_done",
    "downlink_status",
    "downlink_detections",
)


class BusRover:
    """`rover.Rover` over the bus: one request per operation, bus errors as RoverError.

    Requests are named ``<mission tag>:<step>:<n>``: the n-th operation of the step named by
    `begin`; a request that repeats the one that just failed (a retry) keeps its name. Mission
    time is the latest time stamp of a simulator reply (`now`), from the step's start on.
    """

    def __init__(self, service: ExecutiveService) -> None:
        self.svc = service
        self.config: ExecutiveConfig = service.config  # type: ignore[assignment]
        self.wall_s: defaultdict[str, float] = defaultdict(float)
        self.calls: defaultdict[str, int] = defaultdict(int)
        self.time_s = 0.0
        self._tag = hashlib.blake2b(self.config.mission_id.encode(), digest_size=4).hexdigest()
        self._step = "start"
        self._ops = 0
        self._failed: tuple[str, bytes, str] | None = None  # key, request digest, its id

    def begin(self, step: str, time_s: float) -> None:
        self._step, self._ops, self._failed = step, 0, None
        self.time_s = time_s

    def _request_id(self, key_attr: str, msg: Message) -> tuple[str, bytes]:
        digest = hashlib.blake2b(encode(msg), digest_size=16).digest()
        if self._failed is not None and self._failed[:2] == (key_attr, digest):
            return self._failed[2], digest  # the retry of the request that just failed
        self._ops += 1
        return f"{self._tag}:{self._step}:{self._ops}", digest

    def wall_summary(self) -> str:
        """Where the mission's wall time went: seconds and calls per request kind, largest
        first. The schedule is sequential, so these add up to nearly all of the mission."""
        total = sum(self.wall_s.values())
        parts = [
            f"{k} {v:.1f} s/{self.calls[k]}"
            for k, v in sorted(self.wall_s.items(), key=lambda kv: -kv[1])
        ]
        return f"wall time in requests {total:.1f} s: " + ", ".join(parts)

    def now(self) -> float:
        return self.time_s

    async def _call(self, port: Call[Q, R], msg: Q) -> R:
        """One request; a vanished service is waited for (once) before giving up.

        Raises:
            RoverError: timeout, remote error, or no responder although the service is alive.
            ServiceGone: no responder and no liveliness token for ``service_wait_s``.
        """
        request_id, digest = self._request_id(port.key, msg)
        self._failed = (port.key, digest, request_id)  # until it succeeds
        reply = await self._call_as(port, msg, request_id)
        self._failed = None
        return reply

    async def _call_as(self, port: Call[Q, R], msg: Q, request_id: str) -> R:
        key_attr = port.key
        timeout = getattr(self.config.timeouts, key_attr)
        owner = server_of(key_attr)
        for waited in (False, True):
            t0 = time.perf_counter()
            try:
                return await self.svc.call(port, msg, timeout=timeout, request_id=request_id)
            except RequestTimeout as exc:
                await self._wait_for(owner, key_attr, "no answer", exc)
                raise RoverError(key_attr, str(exc)) from exc
            except RemoteError as exc:
                retryable = exc.code in ("internal", "unavailable", "timeout", "unknown")
                raise RoverError(key_attr, f"{exc.code}: {exc.reason}", retryable) from exc
            except NoResponder as exc:
                if waited:
                    raise RoverError(key_attr, f"no responder although {owner} is alive") from exc
                await self._wait_for(owner, key_attr, "no responder", exc)
            finally:
                self.wall_s[key_attr] += time.perf_counter() - t0
                self.calls[key_attr] += 1
        raise AssertionError("unreachable")

    async def _wait_for(self, owner: str, key_attr: str, what: str, exc: Exception) -> None:
        """Return at once if ``owner`` is alive, else wait for it; ServiceGone if it stays away."""
        token = self.svc.keys.alive(owner)
        if await self.svc.bus.alive(token):
            return
        wait = self.config.service_wait_s
        self.svc.log.warning(
            "%s: %s and %s is not alive; waiting up to %.0f s for it", key_attr, what, owner, wait
        )
        if await self.svc.bus.wait_alive([token], timeout=wait):
            raise ServiceGone(key_attr, owner, f"not alive for {wait:.0f} s") from exc
        self.svc.log.info("%s is back", owner)

    def _stamp(self, time_s: float) -> None:
        self.time_s = max(self.time_s, time_s)

    async def pose(self) -> RoverState:
        state = await self._call(P.pose, Empty())
        self._stamp(state.time_s)
        return state

    async def phi_c(self, kind: PhiCKind = "paper") -> PhiCReply:
        return await self._call(P.phi_c, PhiCRequest(kind=kind))

    async def coarse_plan(
        self,
        phi: np.ndarray,
        start: tuple[float, float, float],
        steps_executed: int,
        visited: np.ndarray | None = None,
    ) -> CoarsePlanReply:
        req = CoarsePlanRequest(
            phi=phi, start=start, steps_executed=steps_executed, visited=visited
        )
        return await self._call(P.coarse_plan, req)

    async def phi_f(
        self,
        sweep_id: str,
        camera_position: np.ndarray,
        R_world_body: np.ndarray,
        kind: PhiFKind = "paper",
        body_position: np.ndarray | None = None,
        with_view: bool = False,
    ) -> PhiFReply:
        req = SweepRequest(
            sweep_id=sweep_id,
            camera_position=camera_position,
            R_world_body=R_world_body,
            kind=kind,
            body_position=body_position,
            with_view=with_view,
        )
        return await self._call(P.phi_f, req)

    async def fine_plan(
        self,
        phi: np.ndarray,
        start: tuple[float, float],
        steps: int,
        visited: np.ndarray | None,
        footprint_deg: tuple[float, float] | None = None,
        max_slew_deg: float | None = None,
    ) -> FinePlanReply:
        req = FinePlanRequest(
            phi=phi,
            start=start,
            steps=steps,
            visited=visited,
            footprint_deg=footprint_deg,
            max_slew_deg=max_slew_deg,
        )
        reply = await self._call(P.fine_plan, req)
        self.svc.publish(  # for observers: the camera plan as it came back
            P.fine_plan_events,
            FinePlanEvent(
                time_s=self.now(),
                start=start,
                states=reply.states,
                ergodic_metric=reply.ergodic_metric,
                status=reply.status,
            ),
        )
        return reply

    async def point(self, yaw: float, pitch: float) -> PointCameraReply:
        reply = await self._call(P.point_camera, PointCameraRequest(yaw=yaw, pitch=pitch))
        self._stamp(reply.time_s)
        return reply

    async def capture(self) -> Image:
        image = await self._call(P.capture, Empty())
        self._stamp(image.time_s if image.ready_s is None else image.ready_s)
        return image

    async def classify(self, image: Image) -> Classification:
        reply = await self._call(P.classify, image)
        if reply.detection is not None:  # the ground hears of every rock, a light time later
            self.svc.publish_logged(P.downlink_detections, reply.detection)
        return reply

    async def update(self, detection: Detection, sweep_id: str | None) -> MapUpdateReply:
        return await self._call(
            P.map_update, DetectionUpdate(detection=detection, sweep_id=sweep_id)
        )

    async def imaged(self, image: Image) -> MapUpdateReply:
        msg = GroundImaged(
            image_id=image.image_id,
            time_s=image.time_s,
            pose=image.pose,
            intrinsics=image.intrinsics,
        )
        return await self._call(P.map_update, msg)

    async def drive(self, x: float, y: float, timeout_s: float) -> DriveReply:
        reply = await self._call(P.drive, DriveRequest(x=x, y=y, timeout_s=timeout_s))
        self._stamp(reply.state.time_s)
        return reply

    async def advance(self, seconds: float, reason: str) -> AdvanceReply:
        reply = await self._call(P.advance, AdvanceRequest(seconds=seconds, reason=reason))
        self._stamp(reply.time_s)
        return reply

    def plan_adopted(self, event: PlanEvent) -> None:
        self.svc.publish_logged(P.plan_events, event)

    def status(self, status: MissionStatus) -> None:
        self.svc.publish_logged(P.mission_status, status)
        self.svc.publish_logged(P.downlink_status, status)


class ExecutiveService(Service):
    """Runs one mission, then returns (the process exits 0)."""

    name = "executive"
    config_type = ExecutiveConfig

    async def start(self) -> None:
        mission = self.config.mission_id
        self.checkpoint = Checkpoint(self.state_path("mission.checkpoint"), mission)
        self.history = PublicationLog(
            self.state_path("published.journal"), mission, LOGGED_TOPICS
        )
        self.saved = self.checkpoint.load()
        if self.saved is not None:
            self.history.rewind(self.saved["published"])
        self.rover = BusRover(self)
        self.serve(P.executive_history, self._history)

    async def shutdown(self) -> None:
        self.history.close()

    async def _history(self, req: HistoryRequest) -> HistoryReply:
        return self.history.page(req)

    def publish_logged(self, port: Pub[M], msg: M) -> None:
        """Publish on ``port``, logged first (``executive_history``)."""
        self.history.record(port.key, self.keys.key(port.key), msg, self.rover.now())
        self.publish(port, msg)

    def _save(self, progress: dict[str, Any] | None, done: MissionDone | None = None) -> None:
        """Checkpoint the mission's progress (or its end), after the log it goes with."""
        self.history.sync()
        self.checkpoint.save(
            {
                "progress": progress,
                "done": None if done is None else encode(done),
                "published": self.history.position(),
            }
        )

    async def _wait_for_prior(self, wait_s: float) -> None:
        """Bounded wait until the map server has applied an update (the prior) [s wall]."""
        deadline = asyncio.get_running_loop().time() + wait_s
        while wait_s > 0:
            try:
                reply = await self.call(P.phi_c, PhiCRequest(), timeout=5.0)
                if reply.version >= 1:
                    self.log.info("science prior on board (map version %d)", reply.version)
                    return
            except BusError as exc:
                self.log.warning("map server not answering yet: %s", exc)
            if asyncio.get_running_loop().time() > deadline:
                self.log.warning("no science prior after %.0f s: exploring without it", wait_s)
                return
            await asyncio.sleep(0.2)

    async def _wait_routable(self, timeout_s: float) -> None:
        """The readiness rule (`Bus.wait_queryable`): a service's token can be seen before the
        router routes its queryables, so before the first request every key the executive
        calls must be routable, not only its server alive. A key that is not in time is
        logged; the requests' own retries then take over."""
        keys = sorted({self.keys.key(p.key) for p in self.ports if p.kind == "call"})
        waits = [self.bus.wait_queryable(k, timeout_s) for k in keys]
        late = [k for k, ok in zip(keys, await asyncio.gather(*waits), strict=True) if not ok]
        if late:
            self.log.warning("not routable after %.0f s: %s", timeout_s, ", ".join(late))

    async def run(self) -> None:
        config: ExecutiveConfig = self.config  # type: ignore[assignment]
        names = config.required_services
        self.log.info("waiting up to %.0f s for %s", config.startup_timeout_s, ", ".join(names))
        missing = await self.bus.wait_alive(
            [self.keys.alive(n) for n in names], timeout=config.startup_timeout_s
        )
        saved = self.saved
        if saved is not None and saved["done"] is not None:
            done = decode(saved["done"], MissionDone)
            self.log.warning("restarted after the mission's end: publishing MissionDone again")
        elif missing:
            reason = "services not alive at start: " + ", ".join(
                service_from_alive_key(k) for k in missing
            )
            self.log.error("mission not started: %s", reason)
            done = Counters().done(self.clock.now, config.method, reason)
        else:
            await self._wait_routable(config.startup_timeout_s)
            resume = None if saved is None else saved["progress"]
            if resume is None:
                await self._wait_for_prior(config.prior_wait_s)
            self.log.info(
                "method %s, %.1f min, seed %d", config.method, config.minutes, config.seed
            )
            mission = Mission(
                self.rover, config, config.time_model, on_boundary=self._save, resume=resume
            )
            done = await mission.run()
            self._save(mission.progress(), done)
            self.log.info(self.rover.wall_summary())
        self.publish_logged(P.mission_done, done)
        if config.stay_after_done:
            self.log.info("mission done: serving the history until stopped")
            await self._serve_history_while_read(config.history_idle_s)
        await asyncio.sleep(config.linger_s)

    async def _serve_history_while_read(self, idle_s: float) -> None:
        """Until stopped, or until no evaluator has been alive for ``idle_s`` (wall): then its
        restarts are over and nobody will read the history again."""
        token = self.keys.alive("evaluator")
        watch = self.bus.watch_alive(token)
        alive, since = False, asyncio.get_running_loop().time()
        stop = asyncio.ensure_future(self.stopping.wait())
        try:
            while not self.stopping.is_set():
                left = since + idle_s - asyncio.get_running_loop().time()
                if not alive and left <= 0:
                    self.log.warning(
                        "no evaluator alive for %.0f s after the mission's end: nobody left to "
                        "read the history, exiting", idle_s,
                    )
                    return
                event = asyncio.ensure_future(watch.__anext__())
                done, _ = await asyncio.wait(
                    {event, stop}, timeout=None if alive else left,
                    return_when=asyncio.FIRST_COMPLETED,
                )
                if event in done:
                    _key, alive = event.result()
                    if not alive:
                        since = asyncio.get_running_loop().time()
                else:
                    event.cancel()
        finally:
            stop.cancel()
            watch.close()
