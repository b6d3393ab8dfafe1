"""What a camera method sees of the mission: one sweep (`SweepContext`) and its config.

The camera methods (`services.executive.methods`) import nothing else of the executive: the
schedule (`services.executive.schedule.Mission`) builds a `SweepContext` for every sweep and
hands it to the method, whose images, plans and fallbacks go through it (counted and charged
there). A method cannot reach the mission's counters, body plan or rover, and the methods never
import the schedule (tests/unit/test_executive_imports.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol

if TYPE_CHECKING:
    import numpy as np

    from common.messages import PhiFKind, PhiFReply


class CameraConfig(Protocol):
    """The mission parameters a camera method reads; `MissionConfig` documents each."""

    @property
    def seed(self) -> int: ...
    @property
    def images_per_sweep(self) -> int: ...
    @property
    def fixed_pitch_deg(self) -> float: ...
    @property
    def random_camera(self) -> Literal["uniform", "sphere", "walk"]: ...
    @property
    def random_yaw_limit_deg(self) -> float: ...
    @property
    def random_pitch_min_deg(self) -> float: ...
    @property
    def random_pitch_max_deg(self) -> float: ...
    @property
    def random_walk_step_deg(self) -> float: ...
    @property
    def view_pose_step_deg(self) -> float: ...
    @property
    def plus_max_slew_deg(self) -> float: ...
    @property
    def nbv_weight(self) -> Literal["area", "phi_c"]: ...
    @property
    def baseline_pitch_deg(self) -> tuple[float, float]: ...


@dataclass(frozen=True)
class ImageOutcome:
    """What one camera step gave (`SweepContext.image_at`); all False: no image (skipped)."""

    captured: bool = False  # an image was taken (pointing and capture worked)
    classified: bool = False  # ... and classified
    ground_lowered: bool = False  # ... and its ground lowered Phi_c (imaged-ground update)
    detection: bool = False  # ... and it showed a rock
    phi_c_changed: bool = False  # ... whose update raised Phi_c (not clipped)
    phi_f_changed: bool = False  # ... and raised the sweep's Phi_f (not clipped there)


class SweepContext(Protocol):
    """One camera sweep from the current body pose: the camera's pose, the sweep's name and
    the camera operations (each retried, counted and charged by the mission)."""

    @property
    def step(self) -> int:
        """Coarse steps done before this one (seeds the random camera)."""
        ...

    @property
    def sweep_id(self) -> str:
        """The sweep's name at the map server (its Phi_f; the detections that raise it)."""
        ...

    @property
    def mast(self) -> tuple[float, float] | None:
        """The camera's pose (yaw, pitch) [rad] now; None when unknown (pointing failed)."""
        ...

    def over(self) -> bool:
        """The mission's end time has come: take no more images."""
        ...

    async def image_at(self, yaw: float, pitch: float, sweep_id: str | None = None) -> ImageOutcome:
        """Point, capture, classify, report the imaged ground, apply a detection (raising the
        Phi_f of sweep ``sweep_id`` too; None: none)."""
        ...

    async def sweep_map(
        self, sweep_id: str, kind: PhiFKind = "paper", with_view: bool = False
    ) -> PhiFReply | None:
        """The map server's Phi_f of the sweep (of ``kind``; with the ground in view from this
        stop if ``with_view``); None on failure."""
        ...

    async def fine_plan(
        self,
        phi: np.ndarray,
        steps: int,
        visited: list[tuple[float, float]],
        replan: bool = False,
        footprint_deg: tuple[float, float] | None = None,
        max_slew_deg: float | None = None,
    ) -> np.ndarray | None:
        """The fine planner's (<= steps, 2) camera poses [rad] on ``phi`` from the camera's
        pose, ``visited`` held in c_k; None on failure."""
        ...

    def fan_targets(self, n: int) -> np.ndarray:
        """(n, 2) fallback camera poses [rad]: a fan of yaws at the fixed pitch."""
        ...

    def fallback(self, message: str, *args: object) -> None:
        """A plan replaced by a fallback: counted, ``message % args`` logged."""
        ...

    async def charge_camera_plan(self, solve_ms: float, replan: bool = False) -> None:
        """A camera plan the method made itself (nbv): charged and counted as a fine plan."""
        ...
