"""Where the rover's own body occludes the mast camera: ``python -m deploy.occlusion``.

The paper's camera space is the sphere "with the occlusion from the rover body removed" (Sec.
IV-C), which for its rover left yaw in (-135, 135) deg. Our rover's body, wheels and mast also
block the view below the mast head. A camera orientation is occluded when its line of sight (the
optical axis, the image's centre) meets the rover before anything else. This renders, from the
simulator's own camera with the rover parked on a development world, the centre pixels and the
rover's share of the image over yaw and pitch, and prints per yaw the highest pitch whose line
of sight meets the rover, and the pitch floor of the largest box yaw (-135, 135) x pitch
(floor, 90] deg that holds no occluded orientation (the box is the shape the paper's yaw bound
and our pitch bounds give the camera's space): ``deploy/paper.toml``'s -64 deg
(docs/design.md, "The body's occlusion in pitch").

It is a measurement of the geometry (sim_bridge/rover_urdf.py, rendered), not of any result,
and reads the simulator's render internals (a tool, not part of a mission).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import TypedDict

import numpy as np
import pybullet as pb

from common.mast import YAW_MAX_DEG
from sim_bridge.simulation import SimConfig, Simulation, view_matrix
from sim_bridge.world import World, WorldConfig

#: pybullet's segmentation value packs the body id in the low 24 bits.
_BODY_BITS = (1 << 24) - 1


def rover_pixels(sim: Simulation, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """(H, W) bool: pixels of the image at mast (yaw, pitch) [deg] that show the rover itself."""
    sim.set_camera(math.radians(yaw_deg), math.radians(pitch_deg))
    cam, R = sim.camera_pose()
    W, H = sim.config.camera_width, sim.config.camera_height
    _, _, _, _, seg = pb.getCameraImage(
        W,
        H,
        viewMatrix=view_matrix(R, cam),
        projectionMatrix=sim._proj,
        renderer=pb.ER_TINY_RENDERER,
        physicsClientId=sim._cid,
    )
    seg = np.asarray(seg, dtype=np.int64).reshape(H, W)
    body = np.where(seg >= 0, seg & _BODY_BITS, -1)
    return (body == sim._rover) | (body == sim._head)


def line_of_sight_blocked(pixels: np.ndarray) -> bool:
    """The optical axis meets the rover: all four centre pixels show it."""
    h, w = pixels.shape
    return bool(pixels[h // 2 - 1 : h // 2 + 1, w // 2 - 1 : w // 2 + 1].all())


class OcclusionTable(TypedDict):
    """`occlusion_table`'s result (printed, or dumped as JSON)."""

    seed: int
    highest_blocked_pitch_deg: dict[float, int | None]  # per yaw [deg]
    rover_share: dict[float, dict[int, float]]  # per yaw [deg], per pitch [deg]
    floor_deg: int | None


def occlusion_table(
    seed: int, yaw_step_deg: float = 5.0, pitches_deg: range = range(-90, -39)
) -> OcclusionTable:
    """Per yaw [deg]: the highest pitch [deg] whose line of sight meets the rover (None if none)
    and the rover's share of the image at each pitch; the floor of the non-occluded box."""
    world = World.generate(WorldConfig(seed=seed))
    yaws = np.arange(-YAW_MAX_DEG, YAW_MAX_DEG + 1e-9, yaw_step_deg)
    blocked: dict[float, int | None] = {}
    share: dict[float, dict[int, float]] = {}
    with Simulation(world, SimConfig()) as sim:
        for yaw in yaws:
            hits, share[float(yaw)] = [], {}
            for pitch in pitches_deg:
                px = rover_pixels(sim, float(yaw), float(pitch))
                share[float(yaw)][pitch] = float(px.mean())
                if line_of_sight_blocked(px):
                    hits.append(pitch)
            blocked[float(yaw)] = max(hits) if hits else None
    worst = max((p for p in blocked.values() if p is not None), default=None)
    return {
        "seed": seed,
        "highest_blocked_pitch_deg": blocked,
        "rover_share": share,
        "floor_deg": None if worst is None else worst + 1,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.occlusion", description=__doc__)
    parser.add_argument("--seed", type=int, default=50, help="a development world [-]")
    parser.add_argument("--yaw-step", type=float, default=5.0, help="[deg]")
    parser.add_argument("--json", action="store_true", help="the whole table as JSON")
    args = parser.parse_args(argv)
    table = occlusion_table(args.seed, args.yaw_step)
    if args.json:
        print(json.dumps(table, indent=1))
        return 0
    print("yaw [deg]  highest pitch with the line of sight on the rover [deg]  rover in image")
    for yaw, pitch in table["highest_blocked_pitch_deg"].items():
        at = table["rover_share"][yaw].get(pitch) if pitch is not None else None
        where = f"{100 * at:.0f} % at that pitch" if at is not None else ""
        print(f"{yaw:8.0f}  {pitch if pitch is not None else '-':>8}  {where}")
    print(
        f"largest non-occluded box: yaw (-135, 135) x pitch [{table['floor_deg']}, 90] deg "
        "(1 deg steps)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
