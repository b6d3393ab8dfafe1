"""World preview: ``python -m sim_bridge preview --seed S --out DIR``.

Writes
- ``DIR/world.json``: :meth:`World.to_json` (terrain size and resolution, rocks, regions).
- ``DIR/overview.png``: top-down map, north up: shaded relief, rocks marked by class and size,
  regions of interest outlined, rover start pose, legend and scale bar.
- ``DIR/camera.png``: the mast camera image from the start pose, pointed at the nearest rock the
  mast can turn to (|yaw| <= 135 deg), and ``DIR/camera_x4.png``, the same enlarged 4x.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from sim_bridge.labels import label_from_segmentation
from sim_bridge.simulation import YAW_LIMIT, SimConfig, Simulation
from sim_bridge.world import World, WorldConfig

_IGNEOUS_BGR = (30, 30, 30)
_SEDIMENTARY_BGR = (60, 200, 255)
_REGION_BGR = (255, 255, 0)
_START_BGR = (60, 220, 60)


def _to_px(x: float, y: float, size_m: float, px: int) -> tuple[int, int]:
    """World (x, y) [m] -> image (col, row), north up."""
    return round(x / size_m * (px - 1)), round((1.0 - y / size_m) * (px - 1))


def shaded_relief(heights: NDArray[np.float64], size_m: float, px: int) -> NDArray[np.uint8]:
    """Hill-shaded, height-tinted BGR map of the DEM, ``px`` x ``px``, north up."""
    n = heights.shape[0]
    cell = size_m / (n - 1)
    gx, gy = np.gradient(heights, cell)
    # Light from the north-west, 45 deg up (cartographic convention).
    light = np.array([-1.0, 1.0, math.sqrt(2.0)]) / 2.0
    normal = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    shade = np.clip(normal @ light, 0.0, 1.0)
    span = max(float(np.ptp(heights)), 1e-9)
    t = (heights - heights.min()) / span
    low, high = np.array([70.0, 95.0, 150.0]), np.array([150.0, 190.0, 230.0])  # BGR
    colour = low * (1 - t[..., None]) + high * t[..., None]
    img = colour * (0.45 + 0.75 * shade[..., None])
    # heights[i, j] is at x_i, y_j: image rows run north -> south, columns west -> east.
    img = np.transpose(img, (1, 0, 2))[::-1]
    img = cv2.resize(img.astype(np.float32), (px, px), interpolation=cv2.INTER_CUBIC)
    return np.clip(img, 0, 255).astype(np.uint8)


def render_overview(world: World, px: int = 800) -> NDArray[np.uint8]:
    """Top-down overview of ``world`` as a BGR image (see the module docstring)."""
    s = world.size_m
    img = shaded_relief(world.heights, s, px)
    scale = (px - 1) / s
    font = cv2.FONT_HERSHEY_SIMPLEX
    for reg in world.regions:
        p0 = _to_px(reg.x_min, reg.y_max, s, px)
        p1 = _to_px(reg.x_max, reg.y_min, s, px)
        cv2.rectangle(img, p0, p1, _REGION_BGR, 2, cv2.LINE_AA)
        cv2.putText(img, reg.name, (p0[0] + 4, p0[1] + 16), font, 0.5, _REGION_BGR, 1, cv2.LINE_AA)
    for r in world.rocks:
        c = _to_px(r.x, r.y, s, px)
        rad = max(4, round(r.size_m / 2 * scale * 2.5))  # exaggerated 2.5x to be visible
        if r.kind == "igneous":
            cv2.circle(img, c, rad, _IGNEOUS_BGR, -1, cv2.LINE_AA)
            cv2.circle(img, c, rad, (255, 255, 255), 1, cv2.LINE_AA)
        else:
            cv2.rectangle(
                img, (c[0] - rad, c[1] - rad), (c[0] + rad, c[1] + rad), _SEDIMENTARY_BGR, -1
            )
            cv2.rectangle(img, (c[0] - rad, c[1] - rad), (c[0] + rad, c[1] + rad), (0, 0, 0), 1)
        cv2.putText(img, str(r.id), (c[0] + rad + 2, c[1] + 4), font, 0.35, (255, 255, 255), 1)
    sp = world.start_pose
    c = _to_px(sp.x, sp.y, s, px)
    tip = _to_px(sp.x + 4 * math.cos(sp.heading), sp.y + 4 * math.sin(sp.heading), s, px)
    cv2.circle(img, c, 6, _START_BGR, 2, cv2.LINE_AA)
    cv2.arrowedLine(img, c, tip, _START_BGR, 2, cv2.LINE_AA, tipLength=0.35)

    # Legend and scale bar.
    cv2.rectangle(img, (8, 8), (250, 128), (40, 40, 40), -1)
    n_ig = sum(r.kind == "igneous" for r in world.rocks)
    n_sed = len(world.rocks) - n_ig
    cv2.putText(img, f"seed {world.config.seed}", (16, 28), font, 0.5, (255, 255, 255), 1)
    cv2.circle(img, (24, 46), 6, _IGNEOUS_BGR, -1)
    cv2.circle(img, (24, 46), 6, (255, 255, 255), 1)
    cv2.putText(img, f"igneous ({n_ig})", (40, 51), font, 0.45, (255, 255, 255), 1)
    cv2.rectangle(img, (18, 60), (30, 72), _SEDIMENTARY_BGR, -1)
    cv2.putText(img, f"sedimentary ({n_sed})", (40, 71), font, 0.45, (255, 255, 255), 1)
    cv2.rectangle(img, (18, 82), (30, 94), _REGION_BGR, 2)
    cv2.putText(img, "region of interest", (40, 93), font, 0.45, (255, 255, 255), 1)
    cv2.arrowedLine(img, (160, 46), (180, 46), _START_BGR, 2, tipLength=0.4)
    cv2.putText(img, "start", (186, 51), font, 0.45, (255, 255, 255), 1)
    relief = f"relief {np.ptp(world.heights):.1f} m"
    cv2.putText(img, relief, (16, 117), font, 0.45, (255, 255, 255), 1)
    x0, y0 = px - 20 - int(10 * scale), px - 20
    cv2.line(img, (x0, y0), (px - 20, y0), (255, 255, 255), 3)
    cv2.putText(img, "10 m", (x0, y0 - 8), font, 0.45, (255, 255, 255), 1)
    return img


def camera_preview(sim: Simulation) -> tuple[NDArray[np.uint8], str]:
    """Capture from the current pose at the nearest rock within the mast's yaw range.

    Returns:
        (RGB image, one-line description).
    """
    state = sim.pose()
    best = None
    for r in sim.truth():
        yaw, pitch = sim.look_at_angles(r.x, r.y, r.z)
        if abs(yaw) <= YAW_LIMIT:
            d = math.hypot(r.x - state.x, r.y - state.y)
            if best is None or d < best[0]:
                best = (d, r, yaw, pitch)
    if best is None:
        sim.set_camera(0.0, math.radians(-15.0))
        note = "no rock within the mast yaw range; camera at (0, -15) deg"
    else:
        d, r, yaw, pitch = best
        sim.set_camera(yaw, max(-math.pi / 2, min(math.pi / 2, pitch)))
        note = f"rock {r.id} ({r.kind}, {r.size_m:.2f} m) at {d:.1f} m"
    cap = sim.capture()
    label, rid, n = label_from_segmentation(cap.segmentation, sim.world.rock_kinds())
    note += f"; label {label!r}" + (f" (rock {rid}, {n} px)" if rid is not None else "")
    return cap.rgb, note


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="python -m sim_bridge preview", description=__doc__)
    parser.add_argument("--seed", type=int, default=0, help="world seed")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--px", type=int, default=800, help="overview size [px]")
    args = parser.parse_args(argv)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    world = World.generate(WorldConfig(seed=args.seed))
    (out / "world.json").write_text(world.to_json())
    cv2.imwrite(str(out / "overview.png"), render_overview(world, args.px))
    with Simulation(world, SimConfig()) as sim:
        rgb, note = camera_preview(sim)
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    cv2.imwrite(str(out / "camera.png"), bgr)
    big = cv2.resize(bgr, (bgr.shape[1] * 4, bgr.shape[0] * 4), interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(out / "camera_x4.png"), big)
    print(f"wrote {out / 'world.json'}, {out / 'overview.png'}, {out / 'camera.png'}")
    print(f"camera: {note}")
    return 0
