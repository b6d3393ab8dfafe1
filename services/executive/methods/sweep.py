"""``sweep``: a fixed fan of T yaws at the pitch that images the most ground in range.

The simplest coverage baseline: T = ``images_per_sweep`` images side by side, one field of
view apart and centred on the rover's heading (45 deg fields of view and T = 5: yaw -90, -45,
0, 45, 90 deg, a 225 deg panorama), all at the one pitch of the baselines' range
(`MissionConfig.baseline_pitch_deg`, on a ``view_pose_step_deg`` lattice) whose fan shows the
most ground in view from this stop (`common.messages.GroundInView`, seen or not: the fan knows
nothing of what earlier images showed). No planning charge (it plans nothing), no replan.
When the map server gives no view, the fan goes out at ``fixed_pitch_deg``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from common.coverage import in_frame
from common.geometry import PinholeIntrinsics
from common.mast import YAW_MAX_DEG
from services.executive.methods.nbv import intrinsics

if TYPE_CHECKING:
    from common.messages import GroundInView
    from services.executive.sweep_context import CameraConfig, SweepContext


def fan_yaws(n: int, hfov_deg: float, limit_deg: float = YAW_MAX_DEG - 1.0) -> NDArray:
    """(n,) yaws [deg] one field of view apart, centred on 0, within +-``limit_deg``."""
    return np.clip((np.arange(n) - (n - 1) / 2.0) * hfov_deg, -limit_deg, limit_deg)


def best_fan_pitch(
    view: GroundInView, camera: PinholeIntrinsics, yaws_deg: NDArray, pitches_deg: NDArray
) -> float:
    """The pitch [deg] of ``pitches_deg`` whose fan (images at ``yaws_deg``) shows the most
    ground area in view, seen or not (the first such on ties)."""
    best, best_area = float(pitches_deg[0]), -1.0
    area = np.asarray(view.area_m2, dtype=float)
    for p in pitches_deg:
        shows = in_frame(
            view.yaw, view.pitch, np.radians(yaws_deg), np.full(len(yaws_deg), math.radians(p)),
            camera,
        )
        covered = float(area[shows.any(axis=0)].sum())
        if covered > best_area:
            best, best_area = float(p), covered
    return best


class SweepCamera:
    name = "sweep"
    body_map = "unseen"  # the coverage methods' body map (bl_eto_plus.py)

    def __init__(self, config: CameraConfig) -> None:
        self.steps = config.images_per_sweep
        lo, hi = config.baseline_pitch_deg
        step = config.view_pose_step_deg
        self.pitches = np.unique(np.clip(np.append(np.arange(lo, hi, step), hi), lo, hi))
        self.fallback_pitch = config.fixed_pitch_deg

    async def sweep(self, mission: SweepContext) -> None:
        sweep_id = mission.sweep_id
        reply = await mission.sweep_map(sweep_id, "unseen", with_view=True)
        pitch, yaws = self.fallback_pitch, fan_yaws(self.steps, 45.0)
        if reply is not None and reply.camera is not None:
            camera = intrinsics(reply.camera)
            yaws = fan_yaws(self.steps, math.degrees(camera.hfov))
            if reply.view is not None and len(reply.view.yaw):
                pitch = best_fan_pitch(reply.view, camera, yaws, self.pitches)
        else:
            mission.fallback("sweep %s: no view, the fan at %.0f deg pitch", sweep_id, pitch)
        for yaw in yaws:
            if mission.over():
                return
            await mission.image_at(math.radians(float(yaw)), math.radians(pitch))


METHOD = SweepCamera
