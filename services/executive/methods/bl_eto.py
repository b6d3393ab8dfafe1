"""``bl-eto``: the fine ergodic camera plan of Algorithm 1 (paper Sec. III-C, IV-C).

Phi_f for the sweep comes from the map server (built once per sweep, "frozen" but for
detections), the fine planner plans T = ``images_per_sweep`` camera poses on it, and each is
imaged (point, capture, classify, map update). After a rock seen at camera step s (0-based)
changed the sweep's Phi_f, Phi_f is fetched again and the camera replanned for the T - s - 1
steps left, the poses imaged so far held in c_k, so a sweep always spends T image slots.
A sighting the map server clipped (Phi_f unchanged) needs no replan: the rest of the plan is
already the optimum of the remaining steps on that map.

Fallbacks: no Phi_f or no fine plan: a fan of poses (`Mission.fan_targets`); a plan shorter
than asked: the fan for the steps it lacks; a failed replan: the rest of the current plan.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from services.executive.schedule import Mission, MissionConfig

log = logging.getLogger("executive.schedule")


class BlEtoCamera:
    name = "bl-eto"

    def __init__(self, config: MissionConfig) -> None:
        self.steps = config.images_per_sweep
        self.fan_pitch_deg = config.fixed_pitch_deg

    async def sweep(self, mission: Mission) -> None:
        T = self.steps
        sweep_id = f"s{mission.count.coarse_steps:05d}-t{mission.rover.now():.1f}"
        visited: list[tuple[float, float]] = []  # poses imaged so far in this sweep [rad]
        phi = await mission.phi_f(sweep_id)
        plan = None if phi is None else await mission.fine_plan(phi, T, visited)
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
            phi = await mission.phi_f(sweep_id)
            replanned = (
                None if phi is None else await mission.fine_plan(phi, left, visited, replan=True)
            )
            if replanned is None:
                mission.fallback(
                    "sweep %s: fine replan failed, keeping the current camera plan", sweep_id
                )
                continue
            todo = deque(replanned)


METHOD = BlEtoCamera
