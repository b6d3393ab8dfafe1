"""The planners' contracts: a coarse (body) plan over Phi_c and a fine (camera) plan over
Phi_f, each with the outcome of its IPOPT solve."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from common.messages.base import Message
from common.messages.fields import (
    Angle,
    Count,
    Duration,
    Finite,
    Metres,
    array,
)
from common.messages.maps import PhiC, PhiF

#: Longest coarse horizon a plan may carry [steps] (paper T = 48; the scaling study 192).
MAX_HORIZON = 1000


class CoarsePlanRequest(Message):
    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # Phi_c (<= 2 MB) plus the visited track
    VERSION: ClassVar[int] = 2  # v2: visited

    phi: PhiC = Field(description="(100, 100) Phi_c, any positive array (normalised inside)")
    start: tuple[Metres, Metres, Angle] = Field(description="(x [m], y [m], heading [rad])")
    steps_executed: Count = Field(
        0, le=MAX_HORIZON, description="steps of the previous plan executed since (warm start)"
    )
    visited: Annotated[
        np.ndarray, *array((None, 2), max_size=2 * 100_000, bound=1.0e4)
    ] | None = Field(
        None,
        description="(n, 2) body positions at the past coarse steps, oldest first [m]; the "
        "planner keeps its last memory_steps in c_k",
    )


PlannerStatus = Literal["solved", "acceptable", "max_iter", "failed"]
"""Outcome of a planner's IPOPT solve (`common.ipopt.solve_status`); on "max_iter" and
"failed" the plan is the planner's best feasible one."""


class CoarsePlanReply(Message):
    VERSION: ClassVar[int] = 2  # v2: status is a PlannerStatus

    states: Annotated[
        np.ndarray, *array((None, 3), max_size=3 * (MAX_HORIZON + 1), bound=1.0e4)
    ] = Field(
        description="(T+1, 3) x, y, heading"
    )
    controls: Annotated[
        np.ndarray, *array((None, 2), max_size=2 * MAX_HORIZON, bound=1.0e4)
    ] = Field(
        description="(T, 2) speed [m/step], turn [rad/step]"
    )
    ergodic_metric: Finite = Field(ge=0.0)
    status: PlannerStatus
    iterations: Count
    solve_ms: Duration


class FinePlanRequest(Message):
    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # Phi_f (<= 2 MB) plus the poses imaged

    phi: PhiF = Field(description="(270, 180) Phi_f")
    start: tuple[Angle, Angle] = Field(description="(yaw, pitch) [rad]")
    steps: Count = Field(5, ge=1, le=50, description="camera steps left in the sweep")
    visited: Annotated[np.ndarray, *array((None, 2), max_size=2 * 1000, bound=50.0)] | None = Field(
        None, description="(k, 2) poses imaged so far this sweep [rad]"
    )
    footprint_deg: tuple[Finite, Finite] | None = Field(
        None,
        description="the image's extent in (yaw, pitch) [deg] (its fields of view): the "
        "metric compares the time average of the images' footprints with Phi_f (bl-eto+); "
        "None: of the poses as points (the paper's Eq. 3)",
    )

    max_slew_deg: Finite | None = Field(
        None,
        gt=0.0,
        le=360.0,
        description="largest slew per image and axis for this plan [deg]; None: the "
        "planner's configured bound (40 deg)",
    )

    @model_validator(mode="after")
    def _footprint_positive(self) -> FinePlanRequest:
        if self.footprint_deg is not None and not all(0.0 < w <= 180.0 for w in self.footprint_deg):
            raise ValueError("footprint_deg must lie in (0, 180] deg on both axes")
        return self


class FinePlanReply(Message):
    VERSION: ClassVar[int] = 2  # v2: status is a PlannerStatus

    states: Annotated[np.ndarray, *array((None, 2), max_size=2 * 50, bound=50.0)] = Field(
        description="(steps, 2) yaw, pitch [rad] to image at"
    )
    ergodic_metric: Finite = Field(ge=0.0)
    status: PlannerStatus
    solve_ms: Duration
