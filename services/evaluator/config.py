"""The evaluator's configuration (``[evaluator]`` in deploy/mission.toml): what it scores by,
what it draws and how long it waits for what."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from common.messages import Method
from common.service import ServiceConfig
from common.workspace import WORKSPACE, adopt


class EvaluatorConfig(ServiceConfig):
    out: str = Field("runs/eval", description="output directory (report.json, figures)")
    method: Method = Field("bl-eto", description="method run")
    seed: int = Field(0, description="world seed of the mission (recorded in the report)")
    minutes: float = Field(
        WORKSPACE.minutes, gt=0.0, description="mission length [min] ([common.workspace] minutes)"
    )
    found_radius_m: float = Field(
        5.0, gt=0.0, description="a rock is found within this [m] (the paper's rule)"
    )
    strict_radius_m: float = Field(
        1.0,
        gt=0.0,
        description="strict score: a rock is found when a detection of its class lies within "
        "this, one detection per rock (about 4x the p90 localisation error, 0.23 m) [m]",
    )
    figure_minutes: list[float] = Field(
        default_factory=lambda: [30.0, 60.0, 90.0],
        description="mission minutes to draw a figure at (those inside the mission) [min]",
    )
    figure_px: int = Field(640, ge=200, le=4000, description="side of a figure's plot [px]")
    series_period_s: float = Field(
        60.0, gt=0.0, description="mission-time period of the metric series (plus the end) [s]"
    )
    identification_range_m: float = Field(
        WORKSPACE.identification_range_m,
        gt=0.0,
        description="ground counts as imaged within this of the camera [m] ([common.workspace] "
        "identification_range_m)",
    )
    evidence_range_m: float = Field(
        15.0,
        gt=0.0,
        description="a detection may find only a rock its image's true camera saw within this: "
        "twice the farthest true detection measured (7.5 m, seed 0, 15 min; beyond the 5 m "
        "identification range) [m]",
    )
    evidence_min_pixels: int = Field(
        20,
        ge=1,
        description="... with at least this much of it visible in that view (the fewest of a "
        "true detection measured: 107 px) [px]",
    )
    evidence_view: Literal["admit", "match"] = Field(
        "admit",
        description="the paper's 5 m score: 'admit' counts a detection if a rock within the "
        "found radius was in its view, then finds every rock within it (the paper's rule, "
        "clean missions unchanged); 'match' lets it find only rocks in its view. The strict "
        "score always matches only rocks in the view",
    )
    footprint_cell_m: float = Field(
        0.25, gt=0.0, description="cell of the imaged-ground grid (must divide the world) [m]"
    )
    ergodic_modes: int = Field(
        10,
        ge=1,
        description="Fourier modes per axis of the realised ergodic metric (as the "
        "coarse planner's n_modes) [-]",
    )
    ergodic_dt_s: float = Field(
        1.0, gt=0.0, description="the path is resampled at this mission-time period for c_k [s]"
    )
    path_step_m: float = Field(
        0.5, gt=0.0, description="the report's path keeps odometry samples this far apart [m]"
    )
    truth_timeout_s: float = Field(
        120.0, gt=0.0, description="wall time to keep asking for ground truth and the DEM [s]"
    )
    request_timeout_s: float = Field(10.0, gt=0.0, description="per truth/phi_c/dem query [s]")
    pose_wait_s: float = Field(
        30.0, ge=0.0, description="wall time to wait for the rover's initial pose at start [s]"
    )
    settle_s: float = Field(
        0.5, ge=0.0, description="wall time to let in-flight messages land after MissionDone [s]"
    )
    in_flight_wait_s: float = Field(
        10.0,
        ge=0.0,
        description="after settle_s, wall time to keep waiting for messages in flight while a "
        "summary reports more than was heard [s]",
    )
    summary_wait_s: float = Field(
        30.0,
        ge=0.0,
        description="after a rejected MissionDone, wall time the mission clock may stand "
        "still with no summary that agrees before the mission is reported as not scored [s]",
    )
    footprint_wait_s: float = Field(
        60.0, gt=0.0, description="wall time to wait for the last image footprints at the end [s]"
    )
    history_wait_s: float = Field(
        60.0,
        ge=0.0,
        description="after a restart: wall time to wait for each publisher's history [s]",
    )

    @model_validator(mode="after")
    def _scored_in_the_workspace(self) -> EvaluatorConfig:
        """The mission length and the identification range are the workspace's."""
        ws = self.workspace
        adopt(
            self,
            {"minutes": ws.minutes, "identification_range_m": ws.identification_range_m},
            "[evaluator]",
        )
        return self
