"""The simulator's parameters (`SimConfig`, ``[sim_bridge.sim]`` in the deployment's TOML).

What driving, slewing and capturing cost in mission time is not here: that is
`common.time_model.TimeModel`'s, the one source of the speed, slew rate and capture cost.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim_bridge.rover_urdf import RoverSpec


class SimConfig(BaseModel):
    """Simulator parameters. Every field has a default; units in the descriptions."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    physics_hz: int = Field(
        default=120,
        ge=60,
        le=2000,
        description=(
            "Physics rate [Hz]. 120 Hz moves a wheel 2.5 mm per step at 0.3 m/s; against "
            "240 Hz it halves a mission's driving wall time (36 vs 68 s on seed 0)."
        ),
    )
    control_hz: int = Field(
        default=30,
        ge=1,
        description="Drive controller rate [Hz]; physics_hz must be a multiple of it.",
    )
    solver_iterations: int = Field(
        default=10,
        ge=1,
        le=200,
        description=(
            "Constraint solver iterations per physics step [-]. 10 keeps wheels and motors "
            "stiff enough; the pybullet default of 50 halves the realtime factor."
        ),
    )
    camera_width: int = Field(default=128, ge=8, le=1024, description="Image width [px].")
    camera_height: int = Field(default=128, ge=8, le=1024, description="Image height [px].")
    vfov_deg: float = Field(
        default=45.0,
        gt=5.0,
        lt=120.0,
        description=(
            "Vertical field of view [deg]. 45 deg keeps a 0.6 m rock above the 150 px label "
            "threshold out to ~4 m and a 0.9 m rock to ~6 m, the paper's ~5 m detection range."
        ),
    )
    mast_height_m: float = Field(
        default=RoverSpec.mast_height,
        ge=0.2,
        le=2.0,
        description=(
            "Mast tube from the body top to the pan joint [m]; sets the camera height (0.64 m "
            "puts the optical centre 1.05 m above flat ground). A sensitivity setting: the "
            "classifier was trained at 0.64 m."
        ),
    )
    near_m: float = Field(default=0.05, gt=0.0, description="Near clipping distance [m].")
    far_m: float = Field(default=150.0, gt=1.0, description="Far clipping distance [m].")
    turn_rate_deg_s: float = Field(
        default=45.0, gt=0.0, description="Maximum yaw rate, e.g. of a point turn [deg/s]."
    )
    heading_gain: float = Field(
        default=2.0, gt=0.0, description="Point-turn yaw rate per heading error [1/s]."
    )
    point_turn_enter_deg: float = Field(
        default=50.0,
        gt=0.0,
        lt=180.0,
        description="Heading error above which the rover turns on the spot [deg].",
    )
    point_turn_exit_deg: float = Field(
        default=8.0, gt=0.0, description="Heading error below which a point turn ends [deg]."
    )
    min_turn_radius_m: float = Field(
        default=0.8, gt=0.0, description="Smallest turn radius while driving forward [m]."
    )
    slowdown_distance_m: float = Field(
        default=1.0, gt=0.0, description="Distance to the goal where the rover slows down [m]."
    )
    arrival_tolerance_m: float = Field(
        default=0.3, gt=0.0, description="Distance to the goal that counts as arrived [m]."
    )
    hazard_avoidance: bool = Field(
        default=True,
        description=(
            "Onboard hazard avoidance (as a rover's AutoNav, paper Sec. I): a drive detours "
            "around rocks in its way and stops short of a goal inside a rock's keep-out."
        ),
    )
    hazard_clearance_m: float = Field(
        default=0.7,
        ge=0.0,
        description="Keep-out around a rock: its radius plus this [m] (half the track + margin).",
    )
    via_tolerance_m: float = Field(
        default=0.6, gt=0.0, description="Distance at which a detour point counts as passed [m]."
    )
    edge_margin_m: float = Field(
        default=0.75,
        ge=0.0,
        description="Drive goals are clamped this far inside the square's edges [m].",
    )
    timeout_factor: float = Field(
        default=3.0, gt=1.0, description="Default drive timeout: factor x straight-line time [-]."
    )
    timeout_margin_s: float = Field(
        default=20.0, ge=0.0, description="Default drive timeout: added margin [s]."
    )
    steer_rate_deg_s: float = Field(
        default=150.0, gt=0.0, description="Steering servo slew rate [deg/s]."
    )
    steer_align_deg: float = Field(
        default=20.0,
        gt=0.0,
        description="Wheels wait while any steering angle is further than this off [deg].",
    )
    wheel_torque_nm: float = Field(default=4.0, gt=0.0, description="Wheel motor torque [N m].")
    steer_torque_nm: float = Field(default=5.0, gt=0.0, description="Steering servo torque [N m].")
    wheel_friction: float = Field(
        default=1.0, gt=0.0, description="Wheel-terrain friction coefficient [-]."
    )
    settle_max_s: float = Field(
        default=1.5, ge=0.0, description="Longest settling time after a drive or placement [s]."
    )
    flip_limit_deg: float = Field(
        default=60.0,
        gt=0.0,
        lt=180.0,
        description="Body tilt at which a drive is aborted as flipped [deg].",
    )
    sun_azimuth_deg: float = Field(
        default=120.0, description="Sun azimuth, counter-clockwise from +x [deg]."
    )
    sun_elevation_deg: float = Field(
        default=50.0, gt=0.0, le=90.0, description="Sun elevation [deg]."
    )
    terrain_texture_tile_m: float = Field(
        default=8.0, gt=0.0, description="Ground covered by one repeat of the regolith texture [m]."
    )
    cache_dir: str | None = Field(
        default=None,
        description="Directory for generated meshes, textures and URDFs (default: $TMPDIR).",
    )

    @model_validator(mode="after")
    def _check(self) -> SimConfig:
        if self.physics_hz % self.control_hz != 0:
            raise ValueError(
                f"physics_hz ({self.physics_hz}) must be a multiple of control_hz "
                f"({self.control_hz})"
            )
        if self.far_m <= self.near_m:
            raise ValueError("far_m must exceed near_m")
        if self.point_turn_exit_deg >= self.point_turn_enter_deg:
            raise ValueError("point_turn_exit_deg must be below point_turn_enter_deg")
        return self
