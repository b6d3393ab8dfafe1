"""The schedule's parameters (`MissionConfig`): the mission's length, the camera method and its
settings, the body planner, retries and fallbacks (the executive's config adds the bus's).

Pure: pydantic only. The service reads it from ``[executive]`` (deploy/mission.toml) and takes
the mission's length and the workspace's side from ``[common.workspace]``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field, field_validator, model_validator

from common.mast import PITCH_MAX_DEG, PITCH_MIN_DEG, YAW_MAX_DEG
from common.messages import MAX_HORIZON
from common.workspace import WORKSPACE
from services.executive.methods import METHODS


class MissionConfig(BaseModel):
    """Parameters of the schedule (the executive's config adds the bus timeouts)."""

    method: str = Field(
        "bl-eto",
        description="camera method (services/executive/methods): bl-eto (the paper's fine "
        "ergodic camera), bl-eto+ (ergodic over the ground left to see, with footprints), "
        "fixed (camera ahead), random, nbv (greedy next-best-view) or sweep (a fan)",
    )
    minutes: float = Field(
        WORKSPACE.minutes,
        gt=0.0,
        description="mission end time [mission min] (the service: [common.workspace] minutes)",
    )
    seed: int = Field(0, ge=0, description="seed of the random camera path, with the coarse step")
    start_delay_s: float = Field(
        0.0, ge=0.0, description="mission time at which exploration starts [s]"
    )
    images_per_sweep: int = Field(
        5, ge=1, le=50, description="camera steps T per sweep, bl-eto and random [-]"
    )
    fixed_pitch_deg: float = Field(
        0.0, ge=PITCH_MIN_DEG, le=PITCH_MAX_DEG,
        description="pitch of the fixed camera [deg] (paper: the default orientation (0, 0))",
    )
    random_camera: Literal["uniform", "sphere", "walk"] = Field(
        "uniform",
        description="random camera poses (methods/random.py): independent, uniform in yaw and "
        "pitch; independent, uniform over the sphere (equal solid angle); or a random walk",
    )
    random_yaw_limit_deg: float = Field(
        YAW_MAX_DEG,
        gt=0.0,
        le=YAW_MAX_DEG,
        description="random camera yaw in (-limit, limit): the non-occluded range [deg]",
    )
    random_pitch_min_deg: float = Field(
        -80.0,
        ge=PITCH_MIN_DEG,
        le=PITCH_MAX_DEG,
        description="random camera pitch lower bound (default: the fine planner's) [deg]",
    )
    random_pitch_max_deg: float = Field(
        20.0,
        ge=PITCH_MIN_DEG,
        le=PITCH_MAX_DEG,
        description="random camera pitch upper bound (default: the fine planner's) [deg]",
    )
    random_walk_step_deg: float = Field(
        40.0,
        gt=0.0,
        le=180.0,
        description="random walk: largest slew per image and axis (the fine planner's "
        "max_slew_deg) [deg]",
    )
    view_pose_step_deg: float = Field(
        5.0,
        gt=0.0,
        le=45.0,
        description="nbv and sweep: spacing of the candidate mast poses, both axes [deg]",
    )
    plus_max_slew_deg: float = Field(
        90.0,
        gt=0.0,
        le=270.0,
        description="bl-eto+: largest camera slew per image and axis [deg] (bl-eto keeps the "
        "fine planner's 40 deg: five 45 deg images then span at most 205 deg of yaw)",
    )
    nbv_weight: Literal["area", "phi_c"] = Field(
        "area",
        description="nbv: an image's gain is the unseen ground area it adds, or that ground's "
        "Phi_c mass",
    )
    drive_timeout_s: float = Field(
        120.0, gt=0.0, le=600.0, description="mission-time budget of one body step [s]"
    )
    retries: int = Field(1, ge=0, le=5, description="retries of a failed operation [-]")
    workspace_m: float = Field(
        WORKSPACE.size_m,
        gt=0.0,
        description="side of the square workspace [m] (the service: [common.workspace] size_m)",
    )
    workspace_margin_m: float = Field(
        0.5, ge=0.0, description="waypoints are clipped this far inside the workspace [m]"
    )
    fallback_step_m: float = Field(
        2.0, gt=0.0, description="length of the straight step when no body plan exists [m]"
    )
    fallback_fan_deg: float = Field(
        90.0,
        ge=0.0,
        le=YAW_MAX_DEG,
        description="camera fan +-yaw when no fine plan exists (pitch = fixed_pitch_deg) [deg]",
    )
    body: Literal["ergodic", "spiral"] = Field(
        "ergodic",
        description="body planner: ergodic (the coarse ETO, Algorithm 1) or spiral (a square "
        "spiral out from the start, the body's coverage baseline: services/executive/spiral.py)",
    )
    spiral_spacing_m: float = Field(
        9.0, gt=0.0, le=50.0,
        description="spiral body: lanes this far apart [m] (two 5 m ranges less 1 m overlap)",
    )
    spiral_step_m: float = Field(
        4.5, gt=0.0, le=20.0,
        description="spiral body: a stop (and a sweep) every this far along the route [m]",
    )
    spiral_horizon: int = Field(
        48, ge=1, le=MAX_HORIZON, description="spiral body: waypoints per plan (the coarse T)"
    )
    max_stalled_steps: int = Field(
        5, ge=1, description="coarse steps without mission-time progress before giving up [-]"
    )

    @field_validator("method")
    @classmethod
    def _known_method(cls, method: str) -> str:
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
        return method

    @model_validator(mode="after")
    def _pitch_ordered(self) -> MissionConfig:
        if self.random_pitch_min_deg >= self.random_pitch_max_deg:
            raise ValueError("random_pitch_min_deg must be below random_pitch_max_deg")
        return self

    @property
    def end_s(self) -> float:
        """Mission end time [s]."""
        return self.minutes * 60.0

    @property
    def baseline_pitch_deg(self) -> tuple[float, float]:
        """The camera space of the baselines in pitch [deg] (random, nbv, sweep): one space
        for every method that does not plan with the fine planner (paper.toml: the
        non-occluded sphere, -64..90 deg; mission.toml: -80..20 deg, the planner's)."""
        return self.random_pitch_min_deg, self.random_pitch_max_deg

