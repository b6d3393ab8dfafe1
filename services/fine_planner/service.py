"""Fine planner service: camera ETO over the sweep's frozen Phi_f (paper Sec. III-C, IV-C).

Stateless per request: the executive sends Phi_f, the camera pose, the number of images left
in the sweep and the poses already imaged (kept fixed in c_k). Solvers are cached per number
of remaining steps inside `FinePlanner`.
"""

from __future__ import annotations

import asyncio

from pydantic import Field

from common.messages import FinePlanReply, FinePlanRequest
from common.service import Service, ServiceConfig
from common.wiring import FinePlannerPorts
from services.fine_planner.planner import FinePlanner, FinePlannerConfig


class FinePlannerServiceConfig(ServiceConfig):
    planner: FinePlannerConfig = Field(
        default_factory=FinePlannerConfig, description="the camera ETO problem"
    )


class FinePlannerService(Service):
    name = "fine_planner"
    config_type = FinePlannerServiceConfig

    config: FinePlannerServiceConfig

    async def start(self) -> None:
        self.planner = await asyncio.to_thread(FinePlanner, self.config.planner)
        self.serve(FinePlannerPorts.fine_plan, self._on_plan)

    async def _on_plan(self, req: FinePlanRequest) -> FinePlanReply:
        yaw, pitch = req.start
        # not thread-safe, and needs no lock: the bus answers this key one query at a time
        plan = await asyncio.to_thread(
            self.planner.plan,
            yaw,
            pitch,
            req.phi,
            req.steps,
            req.visited,
            req.footprint_deg,
            req.max_slew_deg,
        )
        self.log.debug(
            "fine plan %d steps: E=%.4f %s %.1f ms",
            req.steps,
            plan.ergodic_metric,
            plan.status,
            plan.solve_ms,
        )
        return FinePlanReply(
            states=plan.states,
            ergodic_metric=plan.ergodic_metric,
            status=plan.status,
            solve_ms=plan.solve_ms,
        )
