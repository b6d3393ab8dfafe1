"""``bl-eto``: the fine ergodic camera plan of Algorithm 1 (paper Sec. III-C, IV-C).

Phi_f for the sweep comes from the map server (built once per sweep, "frozen" but for
detections), the fine planner plans T = ``images_per_sweep`` camera poses on it, and each is
imaged (point, capture, classify, map update). After a rock seen at camera step s (0-based)
changed the sweep's Phi_f, Phi_f is fetched again and the camera replanned for the T - s - 1
steps left, the poses imaged so far held in c_k, so a sweep always spends T image slots.
A sighting the map server clipped (Phi_f unchanged) needs no replan: the rest of the plan is
already the optimum of the remaining steps on that map.

Fallbacks: no Phi_f or no fine plan: a fan of poses (`SweepContext.fan_targets`); a plan shorter
than asked: the fan for the steps it lacks; a failed replan: the rest of the current plan.

`BlEtoCamera` is also the frame of ``bl-eto+`` (methods/bl_eto_plus.py), which changes
which Phi_f it asks for (``phi_f_kind``), whether the plan weighs the images' footprints, its
slew bound, and whether a replan keeps the sweep's images in c_k (``replan_keeps_visited``:
not when the map server rebuilds the map without the ground they showed).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:
    from common.messages import PhiFKind, PhiFReply
    from services.executive.sweep_context import CameraConfig, SweepContext

log = logging.getLogger("executive.schedule")


class BlEtoCamera:
    name: ClassVar[str] = "bl-eto"
    #: Which Phi_f the sweep plans on (`common.messages.PhiFKind`).
    phi_f_kind: ClassVar[PhiFKind] = "paper"
    #: Whether the plan's metric weighs the images' footprints (the camera's field of view).
    footprints: ClassVar[bool] = False
    #: Whether a replan holds the sweep's images so far in c_k (Algorithm 1 on a frozen map).
    replan_keeps_visited: ClassVar[bool] = True

    def __init__(self, config: CameraConfig) -> None:
        self.steps = config.images_per_sweep
        self.fan_pitch_deg = config.fixed_pitch_deg
        self.max_slew_deg: float | None = None  # None: the fine planner's own bound

    def footprint_deg(self, reply: PhiFReply | None) -> tuple[float, float] | None:
        """The images' extent (hfov, vfov) [deg] if this method plans footprints and the map
        server says which camera it built Phi_f for; else None (poses as points)."""
        if not self.footprints or reply is None or reply.camera is None:
            return None
        c = reply.camera
        return (
            math.degrees(2.0 * math.atan(c.width / (2.0 * c.fx))),
            math.degrees(2.0 * math.atan(c.height / (2.0 * c.fy))),
        )

    async def sweep(self, mission: SweepContext) -> None:
        T = self.steps
        sweep_id = mission.sweep_id
        visited: list[tuple[float, float]] = []  # poses imaged so far in this sweep [rad]
        reply = await mission.sweep_map(sweep_id, self.phi_f_kind)
        footprint = self.footprint_deg(reply)
        phi = None if reply is None else reply.phi
        slew = self.max_slew_deg
        plan = (
            None
            if phi is None
            else await mission.fine_plan(phi, T, visited, False, footprint, slew)
        )
        if plan is None:
            mission.fallback(
                "sweep %s: no fine plan, imaging a fan at %.0f deg pitch",
                sweep_id,
                self.fan_pitch_deg,
            )
            plan = mission.fan_targets(T)
        todo = deque(plan)
        for s in range(T):
            if mission.over():
                return
            if not todo:  # a short plan: finish the sweep with the fan
                todo.extend(mission.fan_targets(T - s))
            yaw, pitch = todo.popleft()
            outcome = await mission.image_at(float(yaw), float(pitch), sweep_id)
            if outcome.captured and mission.mast is not None:
                visited.append(mission.mast)
            left = T - s - 1
            if not (outcome.phi_f_changed and left > 0):
                continue
            log.info(
                "sweep %s: rock seen at camera step %d, fine replan for %d steps", sweep_id, s, left
            )
            reply = await mission.sweep_map(sweep_id, self.phi_f_kind)
            phi = None if reply is None else reply.phi
            held = visited if self.replan_keeps_visited else []
            replanned = (
                None
                if phi is None
                else await mission.fine_plan(phi, left, held, True, footprint, slew)
            )
            if replanned is None:
                mission.fallback(
                    "sweep %s: fine replan failed, keeping the current camera plan", sweep_id
                )
                continue
            todo = deque(replanned)


METHOD = BlEtoCamera
