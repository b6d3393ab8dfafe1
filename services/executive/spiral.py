"""``body = "spiral"``: a square spiral out from the start, the coverage baseline for the body.

Not the paper (docs/design.md, "The body's headroom"). On the paper's task the rocks are
uniform, so the rocks a mission finds follow the ground its images show, and a camera planner
has little left to gain on the ergodic body's path (`deploy.headroom`: the union of the ground
in view from its stops is a few per cent above what greedy next-best-view images there); the
path comes back over its own ground. The strongest simple body for coverage on a uniform
world is a lawnmower whose lanes are one swath apart; a square spiral is one that starts where
the rover stands (no drive to a corner) and turns one way only:

    legs of length s, s, 2s, 2s, 3s, 3s, ... turning left, first along the start heading,

so parallel lanes lie ``spacing_m`` = s apart, and the route is cut into waypoints
``step_m`` apart (a stop, and a camera sweep, at every one). A leg that would leave the
workspace (less ``margin_m``; the executive gives half a spacing, a lane's half-swath) ends
at its edge, and so does the spiral; past the outermost ring the route comes back
along itself. It knows nothing of Phi_c or of detections: the body's baseline, not a method.

Pure: numpy only. The executive (`services.executive.schedule.Mission`, ``MissionConfig.body``)
keeps the index of the next route waypoint in its checkpoint.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def spiral_corners(
    start: tuple[float, float], heading: float, spacing_m: float, size_m: float, margin_m: float
) -> FloatArray:
    """(K, 2) corners of the square spiral out from ``start`` [m] along ``heading`` [rad],
    turning left, lanes ``spacing_m`` apart, in the workspace [margin, size - margin]^2: the
    first leg that would leave it ends at its edge, and the spiral with it (from the centre,
    the outermost lanes lie within one spacing of the edges)."""
    if spacing_m <= 0.0:
        raise ValueError(f"spacing_m must be > 0, got {spacing_m}")
    lo, hi = margin_m, size_m - margin_m
    p = np.asarray(start, dtype=float)
    corners = [np.clip(p, lo, hi)]
    d = np.array([math.cos(heading), math.sin(heading)])
    leg = 0
    while True:
        leg += 1
        p = p + d * spacing_m * ((leg + 1) // 2)
        corners.append(np.clip(p, lo, hi))
        d = np.array([-d[1], d[0]])  # turn left
        if np.any((p < lo) | (p > hi)):  # the next lane would lie outside: the leg ends
            break  # at the workspace's edge, and so does the spiral
    return np.array(corners)


def resample(corners: FloatArray, step_m: float) -> FloatArray:
    """(N, 2) points along the polyline ``corners`` every ``step_m`` of arc length, its
    corners kept (a waypoint at every turn, so no step cuts a corner); repeats dropped."""
    if step_m <= 0.0:
        raise ValueError(f"step_m must be > 0, got {step_m}")
    points = [corners[0]]
    for a, b in itertools.pairwise(corners):
        length = float(np.linalg.norm(b - a))
        if length < 1e-9:
            continue
        n = max(1, math.ceil(length / step_m - 1e-9))
        for k in range(1, n + 1):
            points.append(a + (b - a) * k / n)
    return np.array(points)


def spiral_route(
    start: tuple[float, float], heading: float, spacing_m: float, step_m: float,
    size_m: float, margin_m: float,
) -> FloatArray:
    """(N, 2) waypoints of the spiral, then back along it (so the route never ends in a
    mission of any length)."""
    out = resample(spiral_corners(start, heading, spacing_m, size_m, margin_m), step_m)
    return np.concatenate([out, out[-2::-1]])


def route_plan(
    route: FloatArray, position: tuple[float, float], heading: float, next_index: int,
    horizon: int, window: int = 8,
) -> tuple[FloatArray, int]:
    """A (H+1, 3) body plan (x, y, heading) from ``position`` along ``route``, and the
    route index of its first waypoint: the route waypoint nearest to ``position`` among the
    ``window`` from ``next_index`` on is where the rover is, the plan goes on from the one
    after it (the route wraps around)."""
    n = len(route)
    ahead = [(next_index + k) % n for k in range(min(window, n))]
    here = min(ahead, key=lambda j: float(np.linalg.norm(route[j] - np.asarray(position))))
    # the nearest waypoint is where we are when we are on it; otherwise head for it
    on_it = float(np.linalg.norm(route[here] - np.asarray(position))) < 0.5
    first = (here + 1) % n if on_it else here
    idx = [(first + k) % n for k in range(horizon)]
    xy = np.vstack([np.asarray(position, dtype=float), route[idx]])
    step = np.diff(xy, axis=0)
    headings = np.arctan2(step[:, 1], step[:, 0])
    states = np.column_stack([xy, np.concatenate([[heading], headings])])
    return states, first
