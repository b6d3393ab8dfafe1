"""PyBullet simulation of the Mars rover in a generated world (pure logic, no bus).

Paper Sec. IV-A: a simulated Martian environment in PyBullet with a six-wheeled rover modelled
on the JPL Open Source Rover, controlled "by corner wheel axle angle and wheel velocity ... similar
to that of a car", and a pan/tilt mast camera whose images are classified (~1.5 s per capture
and classification, Sec. V).

:class:`Simulation` owns one pybullet DIRECT client (TinyRenderer, never EGL) and offers
blocking, mission-time-stamped primitives: :meth:`Simulation.drive_to`,
:meth:`Simulation.point_camera`, :meth:`Simulation.capture`, :meth:`Simulation.advance`, plus
ground truth and instant placement for dataset generation only. Its parts, one concern each:

- `sim_bridge.sim_config`: the parameters (`SimConfig`);
- `sim_bridge.scene`: physics, terrain, rocks and rover built on the client;
- `sim_bridge.drive_control`: the drive controller and hazard detour, pure functions (no
  pybullet); :meth:`Simulation.drive_to` calls its `drive_step` once per control tick;
- `sim_bridge.camera`: the pinhole camera as pybullet matrices, the render, the sky;
- `sim_bridge.results`: what the methods return.

The names of those modules that callers used from here (`SimConfig`, `RoverState`,
`DriveResult`, `Capture`, `view_matrix`, `pb`, `quiet_stdout`, ...) are still importable here.

Time model. Mission time advances with physics while driving (``physics_hz`` steps, 120 Hz by
default, run in batches of ``physics_hz / control_hz`` sub-steps per control tick). When the
rover is parked (after every drive it is braked and settled), nothing moves, so
:meth:`advance`, mast slews and captures advance the clock without integrating physics: the mast
joints are moved kinematically and the clock advances by the slew duration (a simplification
that is exact for a braked, settled body). This keeps the parked part of a 90-minute mission
nearly free in wall time.

Split rover model (performance). The chassis and the mast head are two bodies
(`sim_bridge.scene`); the head's base is re-mounted on the mast top at every control tick. The
mast joints are only ever moved while parked, so simulating them inside the chassis would cost
~15-20% of the physics time for no effect on the motion (measured: 16 vs 14 links).

Coordinates follow ``docs/conventions.md``; angles are [rad] inside, degrees only in config.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.geometry import DEM, camera_rotation, quaternion_xyzw
from common.mast import PITCH_LIMIT, YAW_LIMIT  # the mast range; the rest of the yaw is the body
from common.time_model import TimeModel
from sim_bridge.bullet import pb, quiet_stdout
from sim_bridge.camera import Camera, projection_matrix, view_matrix
from sim_bridge.drive_control import (
    DriveLimits,
    DriveState,
    DriveTrack,
    PursuitParams,
    Stop,
    Wheels,
    drive_legs,
    drive_step,
    geofence,
)
from sim_bridge.results import CameraResult, Capture, DriveResult, RoverState
from sim_bridge.results import finite as _finite
from sim_bridge.rover_urdf import STEERED, WHEELS, RoverSpec
from sim_bridge.scene import (
    MARS_GRAVITY,
    configure_physics,
    load_rocks,
    load_rover,
    load_terrain,
    segmentation_lut,
)
from sim_bridge.sim_config import SimConfig
from sim_bridge.world import Rock, World

__all__ = [
    "MARS_GRAVITY",
    "CameraResult",
    "Capture",
    "DriveResult",
    "RoverState",
    "SimConfig",
    "Simulation",
    "SimulationError",
    "pb",
    "projection_matrix",
    "quiet_stdout",
    "view_matrix",
]


class SimulationError(RuntimeError):
    """The simulator failed (pybullet error, or used after close())."""


class Simulation:
    """The rover in a world, on its own pybullet DIRECT client.

    Args:
        world: the generated world.
        config: simulator parameters (default ``SimConfig()``).
        time_model: what driving, slewing and capturing cost in mission time: the cruise
            speed, the slew rate (``charged_slew_rate_deg_s``: infinite when slews are free)
            and the capture cost (default ``TimeModel()``, deploy/mission.toml's).

    The rover starts at ``world.start_pose``, settled on the terrain, mast at (0, 0).
    Not thread-safe; call from one thread. Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self, world: World, config: SimConfig | None = None, time_model: TimeModel | None = None
    ) -> None:
        self._cid: Any = None  # pybullet client id (int); None until connected and after close()
        self.world = world
        self.config = cfg = config if config is not None else SimConfig()
        self.time_model = tm = time_model if time_model is not None else TimeModel()
        self._slew_rate_rad_s = math.radians(tm.charged_slew_rate_deg_s())
        self.spec = RoverSpec(mast_height=cfg.mast_height_m)
        self._dem = world.dem()
        self._substeps = cfg.physics_hz // cfg.control_hz
        self._steps = 0  # physics steps taken
        self._parked_s = 0.0  # mission time spent parked [s]
        self._odometer = 0.0
        self._mast = (0.0, 0.0)  # commanded = achieved (kinematic) mast yaw, pitch [rad]
        self._steer = np.zeros(len(STEERED))  # current steering targets [rad]
        self._rock_discs = [(r.x, r.y, 0.5 * r.size_m) for r in world.rocks]
        self._pursuit = PursuitParams(
            speed=tm.drive_speed_m_s,
            max_yaw_rate=math.radians(cfg.turn_rate_deg_s),
            max_curvature=1.0 / cfg.min_turn_radius_m,
            heading_gain=cfg.heading_gain,
            turn_enter=math.radians(cfg.point_turn_enter_deg),
            turn_exit=math.radians(cfg.point_turn_exit_deg),
            slowdown_m=cfg.slowdown_distance_m,
        )
        self._camera = Camera(cfg)
        self.intrinsics = self._camera.intrinsics
        self._proj = self._camera.projection  # deploy.occlusion renders with it

        with quiet_stdout():
            self._cid = pb.connect(pb.DIRECT)
        if self._cid < 0:
            raise SimulationError("pybullet DIRECT connection failed")
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------------------------
    # Construction
    # ------------------------------------------------------------------------------------

    def _build(self) -> None:
        cfg, cid, world = self.config, self._cid, self.world
        assets = world.write_assets(cfg.cache_dir, cfg.terrain_texture_tile_m)
        configure_physics(cid, cfg, self._substeps)
        with quiet_stdout():
            self._terrain = load_terrain(cid, world, assets.terrain_mesh, assets.terrain_texture)
            self._rock_bodies = load_rocks(cid, world, assets)
            self._body = load_rover(cid, self.spec, cfg, assets.directory)
        self._rover, self._head = self._body.rover, self._body.head
        self._cam_link = self._body.cam_link
        # Wheel contact points in the body frame, for the twist -> wheel command mapping.
        self._wheel_xy = np.array([self.spec.wheel_position(w) for w in WHEELS])
        steered = np.array([w in STEERED for w in WHEELS])
        self._wheels = Wheels(self._wheel_xy, steered, self.spec.wheel_radius)
        self._seg_lut = segmentation_lut(
            [self._terrain, self._rover, self._head],
            self._rock_bodies,
            [r.id for r in world.rocks],
        )
        start = world.start_pose
        self._place(start.x, start.y, start.heading)

    # ------------------------------------------------------------------------------------
    # State
    # ------------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._cid is None:
            raise SimulationError("simulation is closed")

    @property
    def time_s(self) -> float:
        """Mission time [s]: physics time plus parked time."""
        return self._steps / self.config.physics_hz + self._parked_s

    def _body_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple]:
        pos, orn = pb.getBasePositionAndOrientation(self._rover, physicsClientId=self._cid)
        R = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(pos), R, orn

    def pose(self) -> RoverState:
        """Current rover state."""
        self._check_open()
        pos, R, _ = self._body_pose()
        heading = math.atan2(R[1, 0], R[0, 0])
        pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
        roll = math.atan2(R[2, 1], R[2, 2])
        return RoverState(
            x=float(pos[0]),
            y=float(pos[1]),
            z=float(pos[2]),
            heading=heading,
            roll=roll,
            pitch=pitch,
            R_world_body=R,
            mast_yaw=self._mast[0],
            mast_pitch=self._mast[1],
            time_s=self.time_s,
            odometer_m=self._odometer,
        )

    def dem(self) -> DEM:
        """The terrain as an orbital DEM would give it (the simulated heightfield)."""
        return self._dem

    def truth(self) -> tuple[Rock, ...]:
        """Ground-truth rocks. For the evaluator and dataset generation only."""
        return self.world.rocks

    # ------------------------------------------------------------------------------------
    # Physics helpers
    # ------------------------------------------------------------------------------------

    def _mount_head(self) -> None:
        """Put the mast head's base on the mast top of the chassis' current pose."""
        cid = self._cid
        pos, orn = pb.getBasePositionAndOrientation(self._rover, physicsClientId=cid)
        top, _ = pb.multiplyTransforms(
            pos, orn, self.spec.mast_top_offset.tolist(), [0, 0, 0, 1], physicsClientId=cid
        )
        pb.resetBasePositionAndOrientation(self._head, top, orn, physicsClientId=cid)

    def _set_mast_joints(self, yaw: float, pitch: float) -> None:
        cid = self._cid
        pb.resetJointState(self._head, self._body.pan_j, yaw, 0.0, physicsClientId=cid)
        pb.resetJointState(self._head, self._body.tilt_j, pitch, 0.0, physicsClientId=cid)
        pb.setJointMotorControlArray(
            self._head,
            [self._body.pan_j, self._body.tilt_j],
            pb.POSITION_CONTROL,
            targetPositions=[yaw, pitch],
            forces=[10.0, 10.0],
            physicsClientId=cid,
        )
        self._mast = (yaw, pitch)

    def _command(self, steer: NDArray[np.float64], wheel_rates: NDArray[np.float64]) -> None:
        cid, cfg = self._cid, self.config
        pb.setJointMotorControlArray(
            self._rover,
            self._body.steer_j,
            pb.POSITION_CONTROL,
            targetPositions=steer.tolist(),
            forces=[cfg.steer_torque_nm] * len(self._body.steer_j),
            physicsClientId=cid,
        )
        pb.setJointMotorControlArray(
            self._rover,
            self._body.wheel_j,
            pb.VELOCITY_CONTROL,
            targetVelocities=wheel_rates.tolist(),
            forces=[cfg.wheel_torque_nm] * len(self._body.wheel_j),
            physicsClientId=cid,
        )

    def _tick(self) -> None:
        """One control period: re-mount the head and run the physics sub-steps."""
        self._mount_head()
        pb.stepSimulation(physicsClientId=self._cid)
        self._steps += self._substeps

    def _settle(self) -> None:
        """Brake (wheels held at zero rate) until the body is still, at most settle_max_s."""
        cfg = self.config
        self._command(self._steer, np.zeros(len(self._body.wheel_j)))
        max_ticks = math.ceil(cfg.settle_max_s * cfg.control_hz)
        still = 0
        for _ in range(max_ticks):
            self._tick()
            lin, ang = pb.getBaseVelocity(self._rover, physicsClientId=self._cid)
            if math.hypot(*lin) < 0.01 and math.hypot(*ang) < 0.02:
                still += 1
                if still >= 3:
                    break
            else:
                still = 0
        self._mount_head()

    def _place(self, x: float, y: float, heading: float) -> None:
        """Reset the rover onto the terrain at (x, y, heading), joints zeroed, then settle."""
        cid, spec = self._cid, self.spec
        c, s = math.cos(heading), math.sin(heading)
        wx = x + c * self._wheel_xy[:, 0] - s * self._wheel_xy[:, 1]
        wy = y + s * self._wheel_xy[:, 0] + c * self._wheel_xy[:, 1]
        ground = self._dem.height_at(wx, wy)
        # Body tilt from a plane fitted through the ground under the wheels.
        A = np.stack([self._wheel_xy[:, 0], self._wheel_xy[:, 1], np.ones(len(wx))], 1)
        gx, gy, _ = np.linalg.lstsq(A, ground, rcond=None)[0]
        pitch = math.atan(-gx)  # Z-Y-X pitch: nose down positive
        roll = math.atan(gy)
        z = float(ground.max()) + spec.ride_height + 0.02
        orn = pb.getQuaternionFromEuler([roll, pitch, heading])
        pb.resetBasePositionAndOrientation(self._rover, [x, y, z], orn, physicsClientId=cid)
        pb.resetBaseVelocity(self._rover, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        for j in self._body.all_j:
            pb.resetJointState(self._rover, j, 0.0, 0.0, physicsClientId=cid)
        self._steer = np.zeros(len(self._body.steer_j))
        self._set_mast_joints(*self._mast)
        self._settle()

    # ------------------------------------------------------------------------------------
    # Driving
    # ------------------------------------------------------------------------------------

    def _drive_goal(
        self, x: float, y: float, timeout_s: float | None, odometry_period_s: float
    ) -> tuple[float, float, float | None, float]:
        """`drive_to`'s arguments checked: the goal clamped inside the edge margin [m], the
        timeout [s] (None: default) and the odometry period [s]. Raises ValueError."""
        x, y = _finite("x", x), _finite("y", y)
        odometry_period_s = _finite("odometry_period_s", odometry_period_s)
        if odometry_period_s <= 0.0:
            raise ValueError(f"odometry_period_s must be positive, got {odometry_period_s}")
        size = self.world.size_m
        if not (0.0 <= x <= size and 0.0 <= y <= size):
            raise ValueError(f"waypoint ({x:.3f}, {y:.3f}) m is outside the square [0, {size}] m")
        if timeout_s is not None:
            timeout_s = _finite("timeout_s", timeout_s)
            if timeout_s <= 0.0:
                raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        m = self.config.edge_margin_m
        return min(max(x, m), size - m), min(max(y, m), size - m), timeout_s, odometry_period_s

    def _drive_plan(
        self, start: NDArray[np.float64], goal: tuple[float, float], budget_s: float
    ) -> tuple[list[tuple[float, float]], DriveLimits]:
        """The points [m] a drive from ``start`` to ``goal`` passes (with hazard avoidance on,
        `drive_legs`: detour points, then the goal moved out of any keep-out) and its limits
        (``budget_s`` [s] of mission time; the geofence as of ``start``)."""
        cfg, size = self.config, self.world.size_m
        if cfg.hazard_avoidance:
            bounds = (cfg.edge_margin_m, size - cfg.edge_margin_m)
            legs = drive_legs(start, goal, self._rock_discs, cfg.hazard_clearance_m, bounds)
        else:
            legs = [goal]
        limits = DriveLimits(
            arrival_m=cfg.arrival_tolerance_m,
            via_m=cfg.via_tolerance_m,
            cos_flip=math.cos(math.radians(cfg.flip_limit_deg)),
            fence_m=geofence(start, size, self.spec.footprint_radius),
            size_m=size,
            budget_s=budget_s,
            steer_step=math.radians(cfg.steer_rate_deg_s) / cfg.control_hz,
            align=math.radians(cfg.steer_align_deg),
        )
        return legs, limits

    def drive_to(
        self,
        x: float,
        y: float,
        timeout_s: float | None = None,
        on_odometry: Callable[[RoverState], None] | None = None,
        odometry_period_s: float = 1.0,
    ) -> DriveResult:
        """Drive the rover on its wheels to (x, y) [m] and park it there.

        The controller of `sim_bridge.drive_control` at ``control_hz``: with hazard avoidance
        on, the goal is moved out of any rock's keep-out and detour points are put beside the
        rocks in the way (`drive_legs`); then, every control tick, `drive_step` from the body
        pose: towards each point in turn, pure-pursuit curvature kappa = 2 sin(alpha) / d, or
        a point turn while |alpha| is large, realised by steered corner wheels whose servos
        slew at ``steer_rate_deg_s``. A detour point counts as passed within
        ``via_tolerance_m``. The drive ends (`Stop`) on arrival (within
        ``arrival_tolerance_m``), timeout, when the body tilts past ``flip_limit_deg``, or at
        the geofence: when the body centre moves outwards within the rover's footprint radius
        of the square's edge (the terrain ends there, and a pursuit curve from near the edge
        can swing out over it; inwards it may always drive); the rover is then braked and
        settled.

        Args:
            x, y: goal in the world [m], inside the square [0, size]. Goals closer than
                ``edge_margin_m`` to an edge are clamped inwards (reported in the result).
            timeout_s: mission-time budget [s]; default ``timeout_factor`` x straight-line time
                at cruise speed + ``timeout_margin_s``.
            on_odometry: called with the rover state every ``odometry_period_s`` of mission
                time while driving (from the calling thread; keep it short).
            odometry_period_s: mission-time period of ``on_odometry`` [s].

        Returns:
            A :class:`DriveResult`.

        Raises:
            ValueError: non-finite or out-of-square goal, non-positive timeout or odometry
                period. The state is unchanged.
        """
        self._check_open()
        cfg = self.config
        gx, gy, timeout_s, odometry_period_s = self._drive_goal(x, y, timeout_s, odometry_period_s)
        t0 = self.time_s
        start = self._body_pose()[0][:2].copy()
        track = DriveTrack(start, np.array([gx, gy]))
        if timeout_s is None:
            straight_s = cfg.timeout_factor * track.length / self.time_model.drive_speed_m_s
            timeout_s = straight_s + cfg.timeout_margin_s
        legs, limits = self._drive_plan(start, (gx, gy), timeout_s)
        state = DriveState(tuple(legs), turning=False, steer=self._steer)
        next_odometry = t0 + odometry_period_s
        while True:
            pos, R, _ = self._body_pose()
            self._odometer += track.step(pos[:2])
            heading = math.atan2(R[1, 0], R[0, 0])
            elapsed = self.time_s - t0
            pose = (pos[0], pos[1], heading, R[2, 2])
            step = drive_step(state, *pose, elapsed, limits, self._pursuit, self._wheels)
            state = step.state
            if step.stop is not None:
                break
            if step.steer is None or step.wheel_rates is None:
                continue  # a detour point passed: on to the next leg from the same pose
            if on_odometry is not None and self.time_s >= next_odometry:
                next_odometry += odometry_period_s
                on_odometry(self.pose())
            self._steer = step.steer
            self._command(self._steer, step.wheel_rates)
            self._tick()

        self._settle()
        final = self.pose()
        gx, gy = legs[-1]
        max_cross, mean_cross = track.cross_track()
        return DriveResult(
            final=final,
            target_x=gx,
            target_y=gy,
            reached=step.stop is Stop.REACHED,
            flipped=step.stop is Stop.FLIPPED,
            distance_m=track.distance,
            elapsed_s=self.time_s - t0,
            final_error_m=math.hypot(gx - final.x, gy - final.y),
            max_cross_track_m=max_cross,
            mean_cross_track_m=mean_cross,
            at_edge=step.stop is Stop.AT_EDGE,
        )

    # ------------------------------------------------------------------------------------
    # Camera
    # ------------------------------------------------------------------------------------

    @staticmethod
    def _check_angles(yaw: float, pitch: float) -> tuple[float, float]:
        yaw, pitch = _finite("yaw", yaw), _finite("pitch", pitch)
        if abs(yaw) > YAW_LIMIT + 1e-9:
            raise ValueError(
                f"yaw {math.degrees(yaw):.2f} deg outside the mast range [-135, 135] deg"
            )
        if abs(pitch) > PITCH_LIMIT + 1e-9:
            raise ValueError(
                f"pitch {math.degrees(pitch):.2f} deg outside the mast range [-90, 90] deg"
            )
        return yaw, pitch

    def point_camera(self, yaw: float, pitch: float) -> CameraResult:
        """Slew the mast to (yaw, pitch) [rad] at the time model's slew rate, per axis.

        The rover is parked, so the joints are set kinematically and the clock advances by the
        slew time max(|d yaw|, |d pitch|) / slew rate; achieved angles equal the command.

        Raises:
            ValueError: non-finite angles, |yaw| > 135 deg or |pitch| > 90 deg; state unchanged.
        """
        self._check_open()
        yaw, pitch = self._check_angles(yaw, pitch)
        y0, p0 = self._mast
        dt = max(abs(yaw - y0), abs(pitch - p0)) / self._slew_rate_rad_s
        self._set_mast_joints(yaw, pitch)
        self._parked_s += dt
        ya, pa = self._mast
        return CameraResult(
            yaw=ya, pitch=pa, yaw_error=yaw - ya, pitch_error=pitch - pa, elapsed_s=dt
        )

    def set_camera(self, yaw: float, pitch: float) -> None:
        """Set the mast instantly (no mission time). For dataset generation only."""
        self._check_open()
        yaw, pitch = self._check_angles(yaw, pitch)
        self._set_mast_joints(yaw, pitch)

    def look_at_angles(self, x: float, y: float, z: float) -> tuple[float, float]:
        """Mast (yaw, pitch) [rad] that centre the world point (x, y, z) [m] in the image.

        Exact because the optical centre sits on both mast axes. Yaw is not clamped to the
        mast range. Does not move anything.
        """
        self._check_open()
        pos, R, _ = self._body_pose()
        cam = pos + R @ self.spec.camera_offset
        d = R.T @ (np.array([_finite("x", x), _finite("y", y), _finite("z", z)]) - cam)
        return math.atan2(d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))

    def camera_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Optical centre (3,) [m] and R_world_cam (3, 3) of the current mast state."""
        self._check_open()
        pos, R, _ = self._body_pose()
        cam = pos + R @ self.spec.camera_offset
        return cam, camera_rotation(R, *self._mast)

    def capture(self) -> Capture:
        """Render the camera image and segmentation; costs the time model's
        ``capture_classify_s`` of mission time.

        The view and projection matrices reproduce ``common.geometry``'s pinhole model exactly
        (see :func:`projection_matrix`); pixels that hit nothing get a Mars sky gradient.
        """
        self._check_open()
        t = self.time_s
        state = self.pose()
        cam, R_wc = self.camera_pose()
        rgb, seg = self._render(cam, R_wc)
        self._parked_s += self.time_model.capture_classify_s
        return Capture(
            rgb=rgb,
            segmentation=seg,
            camera_position=cam,
            R_world_cam=R_wc,
            intrinsics=self.intrinsics,
            yaw=self._mast[0],
            pitch=self._mast[1],
            time_s=t,
            rover=state,
        )

    def camera_image(self, cam: NDArray[np.float64], R_wc: NDArray[np.float64]) -> Any:
        """pybullet's TinyRenderer image from camera position ``cam`` and rotation ``R_wc``,
        with the scene's projection and lights, as pybullet returns it (width, height, rgba,
        depth, segmentation): the bare render a capture is made from."""
        return self._camera.image(self._cid, cam, R_wc)

    def _render(
        self, cam: NDArray[np.float64], R_wc: NDArray[np.float64]
    ) -> tuple[NDArray[np.uint8], NDArray[np.int32]]:
        _, _, rgba, _, seg_raw = self.camera_image(cam, R_wc)
        return self._camera.arrays(rgba, seg_raw, R_wc, self._seg_lut)

    def segment_view(
        self,
        R_world_body: NDArray[np.float64],
        yaw: float,
        pitch: float,
        camera_position: NDArray[np.float64],
        R_world_cam: NDArray[np.float64],
    ) -> NDArray[np.int32]:
        """The segmentation (rock id per pixel, -1 elsewhere) of a view taken before, from its
        recorded camera pose, with the rover's body and mast put back where they stood (the
        body from the camera centre and ``R_world_body``, the mast at ``yaw``, ``pitch``
        [rad]), so the body hides what it hid. Kinematic: wheels and suspension stay as they
        are here. For ground truth of a recorded mission (`deploy.replay`); does not move
        mission time.
        """
        self._check_open()
        R = np.asarray(R_world_body, dtype=float)
        cam = np.asarray(camera_position, dtype=float)
        body = cam - R @ self.spec.camera_offset
        quat = list(quaternion_xyzw(R))
        pb.resetBasePositionAndOrientation(
            self._rover, body.tolist(), quat, physicsClientId=self._cid
        )
        self._mount_head()
        self._set_mast_joints(float(yaw), float(pitch))
        _, seg = self._render(cam, np.asarray(R_world_cam, dtype=float))
        return seg

    # ------------------------------------------------------------------------------------
    # Time and placement
    # ------------------------------------------------------------------------------------

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` [s] of mission time pass while parked (nothing moves)."""
        self._check_open()
        seconds = _finite("seconds", seconds)
        if seconds < 0.0:
            raise ValueError(f"seconds must be >= 0, got {seconds}")
        self._parked_s += seconds

    def place_rover(self, x: float, y: float, heading: float) -> RoverState:
        """Teleport the rover to (x, y) [m] with ``heading`` [rad] and settle it on the
        terrain. For dataset generation and tests only; missions drive.

        Raises:
            ValueError: non-finite values or a position outside the edge margin.
        """
        self._check_open()
        x, y, heading = _finite("x", x), _finite("y", y), _finite("heading", heading)
        m, size = self.config.edge_margin_m, self.world.size_m
        if not (m <= x <= size - m and m <= y <= size - m):
            raise ValueError(
                f"placement ({x:.3f}, {y:.3f}) m is outside [{m}, {size - m}] m of the square"
            )
        self._place(x, y, heading)
        return self.pose()

    # ------------------------------------------------------------------------------------
    # Checkpoint and restore (issue #14: the simulator may die mid-mission)
    # ------------------------------------------------------------------------------------

    def physics_state(self) -> bytes:
        """pybullet's own serialisation of every body, joint and contact (``saveBullet``):
        with the fields of `snapshot` it restores a simulation bit for bit."""
        self._check_open()
        fd, name = tempfile.mkstemp(suffix=".bullet")
        os.close(fd)
        try:
            pb.saveBullet(name, physicsClientId=self._cid)
            return Path(name).read_bytes()
        finally:
            os.unlink(name)

    def snapshot(self, physics: bytes | None = None) -> dict[str, Any]:
        """The simulation's whole dynamic state (take it parked, between requests).

        ``physics`` reuses a `physics_state` taken since the last drive or placement (slews,
        captures and advances move no body: the mast head's joints are set from ``mast``).
        """
        return {
            "physics": physics if physics is not None else self.physics_state(),
            "steps": self._steps,
            "parked_s": self._parked_s,
            "odometer_m": self._odometer,
            "mast": list(self._mast),
            "steer": [float(a) for a in self._steer],
        }

    def restore(self, snap: dict[str, Any]) -> None:
        """Put a simulation of the same world and config into the state of `snapshot`.

        pybullet restores the bodies, joints and contact manifolds from its serialisation
        (measured: a drive after a restore in a fresh process is bit-identical to the drive
        without one, tests/unit/test_simulation.py); the clock, odometer, mast and the held
        steering are this object's, and the wheels are at rest (braked) as after every drive.
        """
        self._check_open()
        fd, name = tempfile.mkstemp(suffix=".bullet")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(snap["physics"])
            pb.restoreState(fileName=name, physicsClientId=self._cid)
        finally:
            os.unlink(name)
        self._steps = int(snap["steps"])
        self._parked_s = float(snap["parked_s"])
        self._odometer = float(snap["odometer_m"])
        self._steer = np.asarray(snap["steer"], dtype=float)
        self._set_mast_joints(*(float(a) for a in snap["mast"]))
        self._command(self._steer, np.zeros(len(self._body.wheel_j)))
        self._mount_head()

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        cid, self._cid = self._cid, None
        if cid is not None and cid >= 0:
            with contextlib.suppress(Exception):
                pb.disconnect(physicsClientId=cid)

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()
