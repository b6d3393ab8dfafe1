"""How much more ground could any camera have imaged from the same stops? (camera headroom)

A camera method is judged by the rocks its images find, which on the paper's task (rocks
uniform) is the ground its images show within the identification range (issue 26's area
model). For a recorded mission this tool holds the body's path fixed, the stops where the
camera swept, and asks what the camera could have done there. At each stop the ground in view
is `common.coverage.ground_in_view` (within range, not hidden by the terrain, not behind the
rover's body: what some mast pose shows), on the map server's seen-ground grid; three areas:

- **taken**: the ground in view the mission's own images showed (`in_frame` at their poses);
- **greedy**: what greedy next-best-view (`services.executive.methods.nbv.next_best_views`,
  the same T images per stop, the same candidate lattice) would have imaged along this path;
- **ceiling**: the union of the ground in view from every stop: no camera, with any number of
  images per stop, images more from these stops.

``ceiling / path length`` is the path's swath [m^2 per m driven]: about twice the range less
the near field for a path that never comes back over its own ground, less when it does.

``ceiling / taken`` bounds what any camera planner can gain over the mission's on its path.
The path is held fixed: the coverage methods' body plans on the seen ground, so another camera
would move the path a little (second order; a new camera's missions settle it). Rocks found
scale with the area (fraction found ~ imaged area / workspace area on uniform worlds), so the
points a camera can still gain are about ``(ceiling - taken) / workspace area``.

Reads only the recording (mission.mcap: every image's pose and intrinsics) and run.json (the
seed and configuration, for the DEM the map server had); no ground truth about rocks.

    python -m deploy.headroom RUN_DIR [RUN_DIR ...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.codec import unpack_envelope
from common.coverage import Grid, ground_in_view, in_frame, pose_grid
from common.geometry import DEM, PinholeIntrinsics
from common.mast import YAW_MAX_DEG
from common.workspace import WORKSPACE
from services.executive.methods.nbv import greedy_views

log = logging.getLogger("headroom")


# --------------------------------------------------------------------------------------------
# Pure: areas from the cells each stop can show
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StopView:
    """One stop: the flat grid cells in view (N,), which of them each candidate pose's image
    shows (P, N), and which the mission's own images at this stop showed (N,)."""

    cells: NDArray[np.intp]
    shows: NDArray[np.bool_]
    taken: NDArray[np.bool_]


def taken_cells(stops: Sequence[StopView]) -> set[int]:
    """Cells the mission's own images showed, over every stop."""
    return {int(c) for s in stops for c in s.cells[s.taken]}


def ceiling_cells(stops: Sequence[StopView]) -> set[int]:
    """Cells some image from some stop could show: the union of the ground in view."""
    return {int(c) for s in stops for c in s.cells}


def greedy_cells(stops: Sequence[StopView], images_per_stop: int) -> set[int]:
    """Cells greedy next-best-view images along the stops in order: at each stop the
    ``images_per_stop`` poses `services.executive.methods.nbv.greedy_views` picks (nbv's own
    rule, every cell of equal weight), then the next stop."""
    seen: set[int] = set()
    for s in stops:
        if not len(s.shows):
            continue
        already = np.array([int(c) in seen for c in s.cells], dtype=bool)
        for k in greedy_views(s.shows, np.ones(len(s.cells)), already, images_per_stop):
            seen.update(int(c) for c in s.cells[s.shows[k]])
    return seen


@dataclass(frozen=True)
class Headroom:
    """The three areas of one mission [m^2] and its stops."""

    stops: int
    taken_m2: float
    greedy_m2: float
    ceiling_m2: float

    @property
    def camera_gain(self) -> float:
        """ceiling / taken: the most any camera gains over the mission's on this path [-]."""
        return self.ceiling_m2 / self.taken_m2 if self.taken_m2 > 0 else float("inf")

    def points_left(self, workspace_m2: float) -> float:
        """(ceiling - taken) / workspace area, in points of rocks found on uniform worlds."""
        return 100.0 * (self.ceiling_m2 - self.taken_m2) / workspace_m2


def headroom(stops: Sequence[StopView], images_per_stop: int, cell_area_m2: float) -> Headroom:
    """The three areas of `stops` (module docstring)."""
    return Headroom(
        stops=len(stops),
        taken_m2=len(taken_cells(stops)) * cell_area_m2,
        greedy_m2=len(greedy_cells(stops, images_per_stop)) * cell_area_m2,
        ceiling_m2=len(ceiling_cells(stops)) * cell_area_m2,
    )


# --------------------------------------------------------------------------------------------
# From a run directory
# --------------------------------------------------------------------------------------------
@dataclass
class Stop:
    """Where the camera swept: camera centre, body axes and centre, and its images' poses."""

    camera: NDArray[np.float64]
    R_world_body: NDArray[np.float64]
    body: NDArray[np.float64]
    poses: list[tuple[float, float]]


def recorded_stops(mcap: Path, rover_id: str = "r1") -> tuple[list[Stop], PinholeIntrinsics]:
    """Every image of the recording grouped by stop (consecutive images from one body
    position), and the camera's intrinsics."""
    from common.keys import RoverKeys
    from deploy.replay import raw_messages

    key = RoverKeys(rover_id).images
    stops: list[Stop] = []
    intr: PinholeIntrinsics | None = None
    for topic, _t, payload in raw_messages(mcap):
        if topic != key:
            continue
        _schema, _v, body = unpack_envelope(payload)
        pose = body["pose"]
        if pose.get("body_position") is None:
            raise ValueError(f"{mcap}: images carry no body position (recorded before v2)")
        centre = np.asarray(pose["body_position"], dtype=float)
        if not stops or not np.allclose(stops[-1].body, centre, atol=1e-6):
            stops.append(Stop(np.asarray(pose["position"], dtype=float),
                              np.asarray(pose["R_world_body"], dtype=float), centre, []))
        stops[-1].poses.append((float(pose["yaw"]), float(pose["pitch"])))
        if intr is None:
            c = body["intrinsics"]
            intr = PinholeIntrinsics(c["width"], c["height"], c["fx"], c["fy"], c["cx"], c["cy"])
    if intr is None:
        raise ValueError(f"{mcap}: no camera images on {key}")
    return stops, intr


def mission_dem(run: dict[str, Any]) -> DEM:
    """The mission's terrain, regenerated from its seed and world configuration (the DEM the
    simulator gave the map server)."""
    from sim_bridge.world import World, WorldConfig

    world = dict(run.get("config", {}).get("sim_bridge", {}).get("world", {}))
    world["seed"] = int(run["seed"])
    return World.generate(WorldConfig(**world)).dem()


def stop_views(stops: Sequence[Stop], dem: DEM, intr: PinholeIntrinsics, grid: Grid,
               range_m: float, body_margin_m: float, candidates: NDArray[np.float64],
               progress: bool = False) -> list[StopView]:
    """Each stop's ground in view, which cells each candidate pose shows, and which the
    mission's own images showed."""
    views = []
    for n, s in enumerate(stops, 1):
        v = ground_in_view(dem, s.camera, s.R_world_body, s.body, grid, range_m,
                           body_margin_m=body_margin_m)
        shows = in_frame(v.yaw, v.pitch, candidates[:, 0], candidates[:, 1], intr)
        own = np.asarray(s.poses, dtype=float)
        taken = np.asarray(in_frame(v.yaw, v.pitch, own[:, 0], own[:, 1], intr).any(axis=0))
        views.append(StopView(v.cells, shows[shows.any(axis=1)], taken))
        if progress and (n % 25 == 0 or n == len(stops)):
            log.info("  stop %d/%d", n, len(stops))
    return views


def analyse(run_dir: Path, images_per_stop: int | None, pose_step_deg: float,
            progress: bool = False) -> dict[str, Any]:
    """The headroom of one run directory, as a JSON-ready record."""
    run = json.loads((run_dir / "run.json").read_text())
    config = run.get("config", {})
    maps = config.get("map_server", {}).get("maps", {})
    executive = config.get("executive", {})
    T = images_per_stop or int(executive.get("images_per_sweep", 5))
    pitch = (float(executive.get("random_pitch_min_deg", -80.0)),
             float(executive.get("random_pitch_max_deg", 20.0)))
    grid = Grid(WORKSPACE.size_m, float(maps.get("seen_cell_m", 0.25)))
    range_m = float(maps.get("miss_range_m", WORKSPACE.identification_range_m))
    stops, intr = recorded_stops(run_dir / "mission.mcap", config.get("common", {}).get(
        "rover_id", "r1"))
    log.info("%s: %s seed %s, %d stops", run_dir, run.get("method"), run.get("seed"), len(stops))
    views = stop_views(stops, mission_dem(run), intr, grid, range_m,
                       float(maps.get("view_body_margin_m", 0.05)),
                       pose_grid(pose_step_deg, pitch, YAW_MAX_DEG - 1.0), progress)
    h = headroom(views, T, grid.cell_area_m2)
    images = sum(len(s.poses) for s in stops)
    path_m = float(np.linalg.norm(np.diff([s.body[:2] for s in stops], axis=0), axis=1).sum())
    area = WORKSPACE.size_m ** 2
    return {
        "run": str(run_dir), "method": run.get("method"), "seed": run.get("seed"),
        "stops": h.stops, "images": images, "images_per_stop": T,
        "path_m": round(path_m, 1),
        "taken_m2": round(h.taken_m2, 2), "greedy_m2": round(h.greedy_m2, 2),
        "ceiling_m2": round(h.ceiling_m2, 2),
        "taken_per_image_m2": round(h.taken_m2 / images, 3) if images else None,
        "camera_gain": round(h.camera_gain, 4),
        "greedy_over_taken": round(h.greedy_m2 / h.taken_m2, 4) if h.taken_m2 else None,
        "points_left": round(h.points_left(area), 2),
        "ceiling_per_path_m": round(h.ceiling_m2 / path_m, 3) if path_m else None,
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m deploy.headroom",
        description="How much more ground any camera could have imaged from a recorded "
        "mission's stops: its own images, greedy next-best-view, and the ceiling (the union "
        "of the ground in view). See the module docstring.")
    p.add_argument("runs", nargs="+", type=Path, help="run directories (run.json, mission.mcap)")
    p.add_argument("--images-per-stop", type=int, default=None,
                   help="images per stop for the greedy camera (default: the run's)")
    p.add_argument("--pose-step-deg", type=float, default=5.0,
                   help="candidate mast pose lattice, both axes (default 5, nbv's)")
    p.add_argument("--json", type=Path, default=None, help="write the records as JSON lines")
    p.add_argument("--quiet", action="store_true", help="no per-stop progress")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    rows = []
    for run_dir in args.runs:
        rows.append(analyse(run_dir, args.images_per_stop, args.pose_step_deg, not args.quiet))
        r = rows[-1]
        print(f"{r['method']:>8} seed {r['seed']}: taken {r['taken_m2']:.0f} m², greedy "
              f"{r['greedy_m2']:.0f}, ceiling {r['ceiling_m2']:.0f} (x{r['camera_gain']:.3f}, "
              f"{r['points_left']:.1f} points left) from {r['stops']} stops", flush=True)
        if args.json:
            with args.json.open("a") as fh:
                fh.write(json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
