"""``nbv``: greedy next-best-view, the coverage baseline a reviewer asks for first.

Each of the T = ``images_per_sweep`` images of a sweep goes to the mast pose that adds the
most ground not yet seen within the identification range: the map server gives the ground
in view from this stop (`common.messages.GroundInView`: the cells of its seen-ground grid
that an image could show, with whether an earlier image did), the frame test
(`common.coverage.in_frame`) says which cells each candidate pose shows, and after each
choice the cells it shows count as seen. Candidate poses: a ``view_pose_step_deg`` lattice
over yaw (-135, 135) deg and the baselines' pitch range (`MissionConfig.baseline_pitch_deg`);
no slew bound (the mast can point anywhere; the time model charges slews where configured).
``nbv_weight = "phi_c"`` weighs the ground by Phi_c instead of area. When nothing in view is
left unseen, an image goes where it shows the most ground in view (re-imaging).

It plans, so it is charged as a fine plan once per sweep (`SweepContext.charge_camera_plan`, the
time model's ``fine_plan_s``), like the ergodic camera; same body planner as every method.
No replan after a detection: the greedy choice does not depend on what the images show.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from common.coverage import in_frame, pose_grid
from common.geometry import PinholeIntrinsics
from common.mast import YAW_MAX_DEG

if TYPE_CHECKING:
    from common.messages import GroundInView, Intrinsics
    from services.executive.sweep_context import CameraConfig, SweepContext

log = logging.getLogger("executive.schedule")


def greedy_views(
    shows: NDArray[np.bool_], weight: NDArray[np.float64], seen: NDArray[np.bool_], n: int
) -> list[int]:
    """Indices of ``n`` candidate poses chosen greedily: each the one whose image adds the
    most ``weight`` of cells not yet seen, given ``shows`` (P, N): which cells each pose's
    image shows, and ``seen`` (N,). A pose adding nothing falls back to the pose showing the
    most weight in all (the first such on ties, in candidate order)."""
    fresh = np.where(seen, 0.0, np.asarray(weight, dtype=float))
    every = shows @ np.asarray(weight, dtype=float)
    chosen = []
    for _ in range(n):
        gains = shows @ fresh
        k = int(np.argmax(gains))
        if gains[k] <= 0.0:
            k = int(np.argmax(every))
        chosen.append(k)
        fresh = np.where(shows[k], 0.0, fresh)
    return chosen


def next_best_views(
    shows: NDArray[np.bool_],
    weight: NDArray[np.float64],
    seen: NDArray[np.bool_],
    poses: NDArray[np.float64],
    n: int,
) -> NDArray[np.float64]:
    """(n, 2) poses [rad] of ``poses`` (P, 2) chosen by `greedy_views`."""
    return np.array([poses[k] for k in greedy_views(shows, weight, seen, n)]).reshape(n, 2)


def view_shows(
    view: GroundInView, camera: PinholeIntrinsics, poses: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """The candidate poses that show any of the ground in view, and (P', N) which cells each
    shows (`common.coverage.in_frame`)."""
    shows = in_frame(view.yaw, view.pitch, poses[:, 0], poses[:, 1], camera)
    useful = shows.any(axis=1)
    return poses[useful], shows[useful]


def intrinsics(c: Intrinsics) -> PinholeIntrinsics:
    """A wire `Intrinsics` as the geometry's `PinholeIntrinsics`."""
    return PinholeIntrinsics(c.width, c.height, c.fx, c.fy, c.cx, c.cy)


class NbvCamera:
    name = "nbv"
    body_map = "unseen"  # the coverage methods' body map (bl_eto_plus.py)

    def __init__(self, config: CameraConfig) -> None:
        self.steps = config.images_per_sweep
        self.weight = config.nbv_weight
        self.poses = pose_grid(
            config.view_pose_step_deg, config.baseline_pitch_deg, YAW_MAX_DEG - 1.0
        )

    async def sweep(self, mission: SweepContext) -> None:
        T = self.steps
        sweep_id = mission.sweep_id
        reply = await mission.sweep_map(sweep_id, "unseen", with_view=True)
        plan = None
        if reply is not None and reply.view is not None and reply.camera is not None:
            t0 = time.perf_counter()
            view = reply.view
            poses, shows = view_shows(view, intrinsics(reply.camera), self.poses)
            if len(poses):
                weight = view.area_m2 if self.weight == "area" else view.area_m2 * view.phi_c
                plan = next_best_views(shows, weight, view.seen > 0.5, poses, T)
                await mission.charge_camera_plan((time.perf_counter() - t0) * 1e3)
        if plan is None:
            mission.fallback("sweep %s: no ground in view, imaging the fan", sweep_id)
            plan = mission.fan_targets(T)
        for yaw, pitch in plan:
            if mission.over():
                return
            await mission.image_at(float(yaw), float(pitch))


METHOD = NbvCamera
