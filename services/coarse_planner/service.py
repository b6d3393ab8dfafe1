"""Coarse planner service: body ETO (paper Eq. 4) on request, warm-started across requests.

The NLP is built once at start (`CoarsePlanner`); each `CoarsePlanRequest` is re-solved with
the new Phi_c and start, warm-started from the previous plan shifted by the steps the rover
executed since. Solves run in a worker thread so the service stays responsive.

The warm start is the planner's only state, and it changes the plans: it is checkpointed
after every solve, before the reply (``planner.checkpoint``, mission id), so a restarted
planner plans as the one that died would have (issue #14).
"""

from __future__ import annotations

import asyncio

import numpy as np
from pydantic import Field, model_validator

from common.durable import Checkpoint
from common.messages import CoarsePlanReply, CoarsePlanRequest
from common.service import Service, ServiceConfig
from common.wiring import CoarsePlannerPorts
from common.workspace import settle
from services.coarse_planner.planner import CoarsePlanner, CoarsePlannerConfig


class CoarsePlannerServiceConfig(ServiceConfig):
    planner: CoarsePlannerConfig = Field(
        default_factory=CoarsePlannerConfig,
        description="the body ETO problem; workspace_m and map_shape are [common.workspace]'s "
        "size_m and cells",
    )

    @model_validator(mode="after")
    def _plan_in_the_workspace(self) -> CoarsePlannerServiceConfig:
        """The planner's square and map grid are the workspace's ([common.workspace])."""
        ws = self.workspace
        self.planner = settle(
            self.planner,
            {"workspace_m": (ws.size_m, ws.size_m), "map_shape": (ws.cells, ws.cells)},
            "[coarse_planner.planner]",
        )
        return self


class CoarsePlannerService(Service):
    name = "coarse_planner"
    config_type = CoarsePlannerServiceConfig

    config: CoarsePlannerServiceConfig

    async def start(self) -> None:
        self.planner = await asyncio.to_thread(CoarsePlanner, self.config.planner)
        self.checkpoint = Checkpoint(self.state_path("planner.checkpoint"), self.config.mission_id)
        saved = self.checkpoint.load()
        if saved is not None:
            self.planner.restore_warm_start(saved["warm_start"])
            self.log.warning("restored the warm start of the last plan from the checkpoint")
        self.serve(CoarsePlannerPorts.coarse_plan, self._on_plan)

    async def _on_plan(self, req: CoarsePlanRequest) -> CoarsePlanReply:
        # not thread-safe, and needs no lock: the bus answers this key one query at a time
        plan = await asyncio.to_thread(
            self.planner.replan,
            req.phi,
            np.asarray(req.start, dtype=float),
            req.steps_executed,
            req.visited,
        )
        level = self.log.info if plan.status in ("solved", "acceptable") else self.log.warning
        level(
            "plan from (%.1f, %.1f): E=%.4f %s, %d iterations, %.0f ms%s",
            req.start[0],
            req.start[1],
            plan.ergodic_metric,
            plan.status,
            plan.iterations,
            plan.solve_ms,
            " (warm)" if plan.warm_started else "",
        )
        await asyncio.to_thread(self.checkpoint.save, {"warm_start": self.planner.warm_start()})
        return CoarsePlanReply(
            states=plan.states,
            controls=plan.controls,
            ergodic_metric=plan.ergodic_metric,
            status=plan.status,
            iterations=plan.iterations,
            solve_ms=plan.solve_ms,
        )
