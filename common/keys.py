"""Every key expression of the system, in one place (docs/architecture.md renders this table).

The rover's keys live under ``rover/<rover_id>/``, the ground station's under
``ground/<rover_id>/``, so several rovers and the ground can share one router. Services build
their keys from `RoverKeys`; no key string literal appears anywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RoverKeys:
    """Key expressions for one rover. ``rover_id`` must be a single key chunk."""

    rover_id: str = "r1"

    def __post_init__(self) -> None:
        bad = set("/*$#?@ ") & set(self.rover_id)
        if not self.rover_id or bad:
            raise ValueError(f"rover_id {self.rover_id!r} must be a non-empty single key chunk")

    @property
    def root(self) -> str:
        return f"rover/{self.rover_id}"

    @property
    def all(self) -> str:
        return f"{self.root}/**"

    # liveliness: one token per healthy service
    def alive(self, service: str) -> str:
        return f"{self.root}/alive/{service}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/*"

    # simulator bridge -------------------------------------------------------------------
    @property
    def clock(self) -> str:  # pub ClockTick
        return f"{self.root}/sim/clock"

    @property
    def odometry(self) -> str:  # pub RoverState
        return f"{self.root}/sim/odometry"

    @property
    def drive(self) -> str:  # query DriveRequest -> DriveReply
        return f"{self.root}/sim/drive"

    @property
    def point_camera(self) -> str:  # query PointCameraRequest -> PointCameraReply
        return f"{self.root}/sim/camera/point"

    @property
    def capture(self) -> str:  # query Empty -> Image
        return f"{self.root}/sim/camera/capture"

    @property
    def pose(self) -> str:  # query Empty -> RoverState
        return f"{self.root}/sim/pose"

    @property
    def dem(self) -> str:  # query Empty -> DemReply
        return f"{self.root}/sim/dem"

    @property
    def advance(self) -> str:  # query AdvanceRequest -> AdvanceReply
        return f"{self.root}/sim/advance"

    @property
    def orbital(self) -> str:  # query Empty -> OrbitalData (regions of interest, no rocks)
        return f"{self.root}/sim/orbital"

    # evaluator-only ground truth (never read in the autonomy loop)
    @property
    def truth(self) -> str:  # query Empty -> GroundTruth
        return f"{self.root}/truth/rocks"

    @property
    def image_truth(self) -> str:  # pub ImageTruth
        return f"{self.root}/truth/images"

    # perception --------------------------------------------------------------------------
    @property
    def classify(self) -> str:  # query Image -> Classification
        return f"{self.root}/perception/classify"

    @property
    def detections(self) -> str:  # pub Detection
        return f"{self.root}/perception/detections"

    # map server --------------------------------------------------------------------------
    @property
    def map_update(self) -> str:  # query PriorUpdate | DetectionUpdate -> MapUpdateReply
        return f"{self.root}/map/update"

    @property
    def phi_c(self) -> str:  # query PhiCRequest -> PhiCReply
        return f"{self.root}/map/phi_c"

    @property
    def phi_f(self) -> str:  # query SweepRequest -> PhiFReply
        return f"{self.root}/map/phi_f"

    @property
    def map_events(self) -> str:  # pub MapEvent
        return f"{self.root}/map/events"

    # planners ----------------------------------------------------------------------------
    @property
    def coarse_plan(self) -> str:  # query CoarsePlanRequest -> CoarsePlanReply
        return f"{self.root}/planner/coarse/plan"

    @property
    def fine_plan(self) -> str:  # query FinePlanRequest -> FinePlanReply
        return f"{self.root}/planner/fine/plan"

    # executive ---------------------------------------------------------------------------
    @property
    def mission_status(self) -> str:  # pub MissionStatus
        return f"{self.root}/executive/status"

    @property
    def mission_done(self) -> str:  # pub MissionDone
        return f"{self.root}/executive/done"

    @property
    def plan_events(self) -> str:  # pub PlanEvent
        return f"{self.root}/executive/plans"

    # Earth-Mars link: what arrives on board from the ground, and what goes down -----------
    def uplinked(self, topic: str) -> str:
        return f"{self.root}/uplink/{topic}"

    def downlink(self, topic: str) -> str:
        return f"{self.root}/downlink/{topic}"

    @property
    def downlink_all(self) -> str:
        return f"{self.root}/downlink/**"

    @property
    def uplink_prior(self) -> str:  # sub PriorUpdate (arrives from the ground after light time)
        return self.uplinked("prior")

    @property
    def downlink_status(self) -> str:  # pub MissionStatus (to the ground)
        return self.downlink("status")

    @property
    def downlink_detections(self) -> str:  # pub Detection (to the ground)
        return self.downlink("detections")

    # ground station side -----------------------------------------------------------------
    @property
    def ground_root(self) -> str:
        return f"ground/{self.rover_id}"

    def ground_uplink(self, topic: str) -> str:
        return f"{self.ground_root}/uplink/{topic}"

    @property
    def ground_uplink_all(self) -> str:
        return f"{self.ground_root}/uplink/**"

    def ground_received(self, topic: str) -> str:
        return f"{self.ground_root}/received/{topic}"

    @property
    def ground_received_all(self) -> str:
        return f"{self.ground_root}/received/**"

    @property
    def ground_prior(self) -> str:  # pub PriorUpdate (ground side, before the link)
        return self.ground_uplink("prior")

    # evaluation and link (appended by the evaluator/ground agent) -------------------------
    @property
    def image_labels(self) -> str:  # pub ImageLabel (perception, one per classified image)
        return f"{self.root}/perception/labels"

    @property
    def uplink_all(self) -> str:  # pub <any> (the link's rover-side output)
        return f"{self.root}/uplink/**"


def service_from_alive_key(key: str) -> str:
    """``rover/r1/alive/map_server`` -> ``map_server``."""
    return key.rsplit("/", 1)[-1]
