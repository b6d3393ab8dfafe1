"""Determinism probe of the whole `Simulation` surface: seed 0 through a fixed sequence of
drives, mast slews, captures, a wait, a geofence stop and a re-rendered segmentation ends bit
for bit as recorded in ``data/sim_probe.json``.

Recorded at commit dabd19f (before drive_to's loop became `sim_bridge.drive_control.DriveStep`
and simulation.py was split into scene, camera and state modules, issue 31), so that refactor,
and any later one, must leave every float unchanged: poses, attitudes, mission times, the
`DriveResult` fields (at_edge included), every odometry callback, the `CameraResult` and the
sha256 of every image. test_drive_regression.py covers more drives; this one covers the rest of
the surface in one short run (~5 s).

Floats go through ``json`` (shortest repr, round-trips exactly) and are compared with ``==``.
The sequence runs in a child process with the numeric paths pinned (`common.numerics`), as the
drive regression does, so the bits are those of any x86-64 CPU. Regenerate only for a
deliberate change of behaviour, and say so in the commit:
``python -m tests.unit.test_sim_probe --write``.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim_bridge.simulation import Capture, DriveResult, RoverState, SimConfig, Simulation
from sim_bridge.world import World, WorldConfig
from tests.support import pinned

GOLDEN = Path(__file__).resolve().parent / "data" / "sim_probe.json"
REPO = Path(__file__).resolve().parents[2]

Record = dict[str, Any]


def _state(s: RoverState) -> list[float]:
    return [
        s.x,
        s.y,
        s.z,
        s.heading,
        s.roll,
        s.pitch,
        s.mast_yaw,
        s.mast_pitch,
        s.time_s,
        s.odometer_m,
        *np.asarray(s.R_world_body).ravel().tolist(),
    ]


def _drive(sim: Simulation, x: float, y: float, **kwargs: Any) -> Record:
    odometry: list[list[float]] = []
    r: DriveResult = sim.drive_to(x, y, on_odometry=lambda s: odometry.append(_state(s)), **kwargs)
    return {
        "call": ["drive_to", x, y],
        "final": _state(r.final),
        "target": [r.target_x, r.target_y],
        "flags": [r.reached, r.flipped, r.at_edge],
        "metrics": [
            r.distance_m,
            r.elapsed_s,
            r.final_error_m,
            r.max_cross_track_m,
            r.mean_cross_track_m,
        ],
        "odometry": odometry,
    }


def _sha(*arrays: np.ndarray) -> str:
    return hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)).hexdigest()


def _capture(sim: Simulation) -> Record:
    c: Capture = sim.capture()
    return {
        "call": ["capture"],
        "image_sha256": _sha(c.rgb, c.segmentation),
        "camera": [*c.camera_position.tolist(), *c.R_world_cam.ravel().tolist()],
        "angles": [c.yaw, c.pitch, c.time_s],
        "rover": _state(c.rover),
        "after_s": sim.time_s,
    }


def _point(sim: Simulation, yaw: float, pitch: float) -> Record:
    r = sim.point_camera(yaw, pitch)
    return {
        "call": ["point_camera", yaw, pitch],
        "result": [r.yaw, r.pitch, r.yaw_error, r.pitch_error, r.elapsed_s],
        "time_s": sim.time_s,
    }


def run_probe(cache_dir: str) -> list[Record]:
    """The fixed sequence on seed 0 (edge margin 0 so a drive can meet the geofence)."""
    world = World.generate(WorldConfig(seed=0))
    out: list[Record] = []
    with Simulation(world, SimConfig(cache_dir=cache_dir, edge_margin_m=0.0)) as sim:
        out.append({"call": ["start"], "state": _state(sim.pose())})
        s = sim.pose()
        c, n = math.cos(s.heading), math.sin(s.heading)
        out.append(_drive(sim, s.x + 5.0 * c - 2.0 * n, s.y + 5.0 * n + 2.0 * c))
        out.append(_point(sim, 0.6, -0.3))
        out.append(_capture(sim))
        sim.advance(2.5)
        out.append({"call": ["advance", 2.5], "time_s": sim.time_s})
        s = sim.pose()
        out.append(_drive(sim, s.x - 3.0 * c, s.y - 3.0 * n, odometry_period_s=0.5))
        out.append(_point(sim, -1.2, 0.2))
        out.append(_capture(sim))
        rock = max(world.rocks, key=lambda r: r.size_m)
        out.append(_drive(sim, rock.x, rock.y, timeout_s=90.0))  # onto a rock: moved out
        yaw, pitch = sim.look_at_angles(rock.x, rock.y, rock.z)
        out.append(_point(sim, max(-2.3, min(2.3, yaw)), pitch))
        cap = sim.capture()
        out.append({"call": ["capture"], "image_sha256": _sha(cap.rgb, cap.segmentation)})
        sim.place_rover(2.0, 50.0, math.pi)
        out.append(_drive(sim, 0.1, 50.0))  # straight at the edge: stopped by the geofence
        out.append(_drive(sim, 6.0, 50.0, timeout_s=3.0))  # ends on its budget
        seg = sim.segment_view(
            cap.rover.R_world_body, cap.yaw, cap.pitch, cap.camera_position, cap.R_world_cam
        )
        out.append(
            {
                "call": ["segment_view"],
                "sha256": _sha(seg),
                "same": bool(np.array_equal(seg, cap.segmentation)),
            }
        )
        out.append({"call": ["end"], "state": _state(sim.pose())})
    return out


def run_pinned() -> list[Record]:
    """`run_probe` in a child process with the numeric paths pinned."""
    return pinned.run_pinned("tests.unit.test_sim_probe", timeout=300)


@pytest.fixture(scope="module")
def golden() -> list[Record]:
    return json.loads(GOLDEN.read_text())


def test_probe_covers_what_it_claims(golden):
    """The recorded sequence holds an arrival, a goal moved off a rock, a geofence stop and a
    budget stop, odometry callbacks and captures that saw something."""
    drives = [r for r in golden if r["call"][0] == "drive_to"]
    assert drives[0]["flags"] == [True, False, False] and len(drives[0]["odometry"]) > 3
    assert drives[2]["target"] != drives[2]["call"][1:]
    assert drives[3]["flags"] == [False, False, True]  # at_edge
    assert drives[4]["flags"] == [False, False, False] and drives[4]["metrics"][1] >= 3.0
    shas = {r["image_sha256"] for r in golden if r["call"][0] == "capture"}
    assert len(shas) == 3


def test_the_simulation_ends_bit_for_bit_as_recorded(golden):
    got = run_pinned()
    assert [r["call"][0] for r in got] == [r["call"][0] for r in golden]
    for k, (g, w) in enumerate(zip(got, golden, strict=True)):
        for key in w:
            assert g[key] == w[key], (k, w["call"], key)


if __name__ == "__main__":
    if sys.argv[1:] == ["--json"]:  # the child of `run_pinned`: one JSON line on stdout
        with tempfile.TemporaryDirectory(prefix="bl_eto_probe_") as cache:
            print(json.dumps(run_probe(cache)))
        sys.exit(0)
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python -m tests.unit.test_sim_probe --write")
    data = run_pinned()
    GOLDEN.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {GOLDEN}")
