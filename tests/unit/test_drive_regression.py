"""Drive regression: a fixed set of drives ends bit for bit where the committed fixture says.

The fixture (``fixtures/drives.json``) was captured on the drive code as it was before the
controller and the hazard detour moved into `sim_bridge.drive_control` (issue #19), so a
refactor of the drive loop must leave every number of every drive unchanged: final pose and
attitude, mission time, odometer, the `DriveResult` metrics, every odometry callback and the
sha256 of an image captured after the drive. The drives cover several world seeds, point turns,
a long leg, a tour, a goal on a rock, a detour around a rock, an edge clamp, a timeout and a
drive with hazard avoidance off.

Floats are stored by ``json`` (shortest repr, which round-trips exactly) and compared with ``==``.
The drives run in a child process with the numeric paths pinned (`common.numerics`): the bits
are then those of any x86-64 CPU (recorded on an AVX2 EPYC; before the pins the fixture held
an AVX-512 Xeon's bits and 8 of its 16 drives differed in the 14th digit on the EPYC).
Regenerate only for a deliberate change of driving behaviour, and say so in the commit:
``python -m tests.unit.test_drive_regression --write`` (it runs the drives pinned too).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common.time_model import TimeModel
from sim_bridge.simulation import DriveResult, SimConfig, Simulation
from sim_bridge.world import World, WorldConfig
from tests.support import pinned

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "drives.json"
REPO = Path(__file__).resolve().parents[2]
#: The time model the fixture was recorded at (the speed and slew rate SimConfig had before the
#: time model became their one source: 0.5 m/s, 45 deg/s; 1.5 s per capture).
RECORDED_AT = TimeModel(drive_speed_m_s=0.5, slew_rate_deg_s=45.0, capture_classify_s=1.5)

Record = dict[str, Any]


def _drive(sim: Simulation, x: float, y: float, **kwargs: Any) -> Record:
    """One drive with odometry recorded, then a capture; everything as plain numbers."""
    odometry: list[list[float]] = []
    r: DriveResult = sim.drive_to(
        x, y, on_odometry=lambda s: odometry.append([s.time_s, s.x, s.y, s.heading]), **kwargs
    )
    f = r.final
    cap = sim.capture()
    image = hashlib.sha256(cap.rgb.tobytes() + cap.segmentation.tobytes()).hexdigest()
    return {
        "goal": [x, y],
        "final": [f.x, f.y, f.z, f.heading, f.roll, f.pitch, f.time_s, f.odometer_m],
        "R_world_body": np.asarray(f.R_world_body).ravel().tolist(),
        "target": [r.target_x, r.target_y],
        "reached": r.reached,
        "flipped": r.flipped,
        "metrics": [
            r.distance_m,
            r.elapsed_s,
            r.final_error_m,
            r.max_cross_track_m,
            r.mean_cross_track_m,
        ],
        "odometry": odometry,
        "image_sha256": image,
    }


def _ahead(sim: Simulation, forward: float, left: float) -> tuple[float, float]:
    """The point ``forward`` [m] ahead and ``left`` [m] to the left of the rover."""
    s = sim.pose()
    c, n = math.cos(s.heading), math.sin(s.heading)
    return s.x + forward * c - left * n, s.y + forward * n + left * c


def _largest_rock(sim: Simulation):
    return max(sim.world.rocks, key=lambda r: r.size_m)


def _short_curve(sim: Simulation) -> list[Record]:
    sim.set_camera(0.3, -0.35)
    return [_drive(sim, *_ahead(sim, 4.0, 2.0))]


def _point_turns(sim: Simulation) -> list[Record]:
    sim.place_rover(50.0, 50.0, 0.0)
    return [
        _drive(sim, 46.0, 50.2),  # straight behind: point turn, then a short leg
        _drive(sim, 46.5, 53.0),  # 90 deg to the right of the new heading
    ]


def _long_leg(sim: Simulation) -> list[Record]:
    s = sim.pose()
    return [_drive(sim, min(s.x + 22.0, 95.0), min(s.y + 17.0, 95.0))]


def _tour(sim: Simulation) -> list[Record]:
    """Legs turning by 135 and -60 deg in turn (as the sim benchmark's tour), 8 m each."""
    s = sim.pose()
    x, y, heading = s.x, s.y, s.heading
    out = []
    for k in range(5):
        heading += math.radians(135.0 if k % 2 else -60.0)
        x = min(max(x + 8.0 * math.cos(heading), 5.0), sim.world.size_m - 5.0)
        y = min(max(y + 8.0 * math.sin(heading), 5.0), sim.world.size_m - 5.0)
        out.append(_drive(sim, x, y, odometry_period_s=0.7))
    return out


def _onto_and_around_a_rock(sim: Simulation) -> list[Record]:
    """A goal on the largest rock (moved to its keep-out's edge), then one straight behind it."""
    rock = _largest_rock(sim)
    heading = 0.3
    back = np.array([math.cos(heading), math.sin(heading)])
    start = np.array([rock.x, rock.y]) - 5.0 * back
    goal = np.array([rock.x, rock.y]) + 4.0 * back
    sim.place_rover(float(start[0]), float(start[1]), heading)
    onto = _drive(sim, rock.x, rock.y)
    sim.place_rover(float(start[0]), float(start[1]), heading)
    around = _drive(sim, float(goal[0]), float(goal[1]), timeout_s=120.0)
    return [onto, around]


def _edge_and_timeout(sim: Simulation) -> list[Record]:
    sim.place_rover(3.0, 40.0, math.pi)
    edge = _drive(sim, 0.0, 41.0)  # clamped inside the edge margin
    short = _drive(sim, *_ahead(sim, -10.0, 0.0), timeout_s=4.0)  # ends on its timeout
    return [edge, short]


def _no_hazard_avoidance(sim: Simulation) -> list[Record]:
    rock = _largest_rock(sim)
    sim.place_rover(rock.x - 4.0, rock.y + 0.2, 0.0)
    return [_drive(sim, rock.x + 3.0, rock.y + 0.2, timeout_s=40.0)]


SCENARIOS: dict[str, tuple[int, dict[str, Any], Callable[[Simulation], list[Record]]]] = {
    "short_curve_seed1": (1, {}, _short_curve),
    "point_turns_seed0": (0, {}, _point_turns),
    "long_leg_seed2": (2, {}, _long_leg),
    "tour_seed3": (3, {}, _tour),
    "rock_seed1": (1, {}, _onto_and_around_a_rock),
    "rock_seed4": (4, {}, _onto_and_around_a_rock),
    "edge_and_timeout_seed2": (2, {}, _edge_and_timeout),
    "no_hazard_avoidance_seed0": (0, {"hazard_avoidance": False}, _no_hazard_avoidance),
}


def run_scenario(name: str, cache_dir: str) -> list[Record]:
    seed, overrides, steps = SCENARIOS[name]
    world = World.generate(WorldConfig(seed=seed))
    with Simulation(world, SimConfig(cache_dir=cache_dir, **overrides), RECORDED_AT) as sim:
        return steps(sim)


@pytest.fixture(scope="module")
def expected() -> dict[str, list[Record]]:
    return json.loads(FIXTURE.read_text())


def run_pinned() -> dict[str, list[Record]]:
    """Every scenario, run in a child process with the numeric paths pinned."""
    return pinned.run_pinned("tests.unit.test_drive_regression", timeout=600)


def _run_all() -> dict[str, list[Record]]:
    with tempfile.TemporaryDirectory(prefix="bl_eto_drives_") as cache:
        return {name: run_scenario(name, cache) for name in sorted(SCENARIOS)}


@pytest.fixture(scope="module")
def driven() -> dict[str, list[Record]]:
    return run_pinned()


def test_fixture_covers_every_scenario(expected):
    assert sorted(expected) == sorted(SCENARIOS)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_drives_end_bit_for_bit_as_recorded(name, expected, driven):
    got = driven[name]  # through json: the fixture's own types
    want = expected[name]
    assert len(got) == len(want)
    for k, (g, w) in enumerate(zip(got, want, strict=True)):
        for key in w:
            assert g[key] == w[key], (name, k, key)


def test_fixture_exercises_what_it_claims(expected):
    """The scenarios really contain a point turn, a detour, a clamp, a timeout and callbacks."""
    rock_onto, rock_around = expected["rock_seed1"]
    assert rock_onto["target"] != rock_onto["goal"]  # goal moved out of the keep-out
    assert rock_around["reached"] and rock_around["metrics"][0] > 9.0  # around, not through
    edge, short = expected["edge_and_timeout_seed2"]
    assert edge["target"][0] == SimConfig().edge_margin_m
    assert not short["reached"]
    turn = expected["point_turns_seed0"][0]
    assert abs(math.remainder(turn["final"][3] - math.pi, math.tau)) < 0.3  # turned round
    assert all(len(d["odometry"]) > 3 for d in expected["tour_seed3"])


if __name__ == "__main__":
    if sys.argv[1:] == ["--json"]:  # the child of `run_pinned`: one JSON line on stdout
        print(json.dumps(_run_all()))
        sys.exit(0)
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python -m tests.unit.test_drive_regression --write")
    data = run_pinned()
    FIXTURE.parent.mkdir(exist_ok=True)
    FIXTURE.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {FIXTURE}")
