"""Call traces of the executive's schedule against `FakeRover`, to hold its behaviour fixed.

Each scenario runs one short mission of a method with detections, clipped updates and
scripted failures of every operation; its trace is every call the schedule made (operation,
mission time, arguments rounded to ``DIGITS``), every plan event and status, and the
`MissionDone`. tests/unit/test_schedule.py compares the traces with the fixture
``tests/unit/data/schedule_traces.json``, written from the schedule before its refactor by

    python -m tests.support.schedule_trace tests/unit/data/schedule_traces.json

Rewrite it only for an intended change of behaviour, and say so in the commit.
"""

from __future__ import annotations

import asyncio
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from common.time_model import TimeModel
from services.executive.schedule import Mission, MissionConfig
from tests.support.fake_rover import FakeRover

DIGITS = 6

#: The MissionConfig defaults the traces were recorded with, before the code's defaults became
#: deploy/mission.toml's (issue 31): a trace pins the schedule's logic, not the defaults.
RECORDED_WITH: dict[str, Any] = {
    "fixed_pitch_deg": -25.0,
    "random_pitch_min_deg": -90.0,
    "random_pitch_max_deg": 90.0,
}

#: name -> (MissionConfig fields, FakeRover arguments).
SCENARIOS: dict[str, tuple[dict[str, Any], dict[str, Any]]] = {
    "bl-eto": (
        {"method": "bl-eto", "minutes": 6.0},
        {
            "rocks": {2, 6, 9, 14, 23, 31, 37, 44, 52, 60},
            "update_replies": {2: (False, False), 4: (False, True), 6: (True, False)},
            "fail_calls": {
                "capture": {7},
                "fine_plan": {4, 5},
                "phi_f": {6, 7, 12},
                "coarse_plan": {3, 4, 9},
                "drive": {5, 6},
                "classify": {11, 12},
                "point": {13, 14, 30},
                "imaged": {3, 4},
                "update": {1, 2},
                "advance": {2, 3},
                "pose": {2, 3},
                "phi_c": {4, 5},
            },
            "short_fine": {2, 9},
            "bad_fine": {8},
        },
    ),
    "fixed": (
        {"method": "fixed", "minutes": 6.0},
        {
            "rocks": {1, 4, 5, 9, 15},
            "update_replies": {1: (False, False)},
            "fail_calls": {
                "point": {0},
                "capture": {3, 4},
                "drive": {2, 3},
                "coarse_plan": {1, 2},
                "imaged": {6, 7},
            },
        },
    ),
    "fixed-level": (
        {"method": "fixed", "minutes": 3.0, "fixed_pitch_deg": 0.0},
        {"rocks": {3}},
    ),
    "random": (
        {"method": "random", "minutes": 6.0, "seed": 7},
        {
            "rocks": {3, 8, 12, 20, 33},
            "update_replies": {2: (False, False)},
            "fail_calls": {"point": {5, 6}, "capture": {9}, "classify": {4, 5}, "drive": {3, 4}},
        },
    ),
    "random-mission-toml": (
        {
            "method": "random",
            "minutes": 4.0,
            "seed": 3,
            "random_pitch_min_deg": -80.0,
            "random_pitch_max_deg": 20.0,
        },
        {"rocks": {4, 11}},
    ),
    "bl-eto-start-delay": (
        {"method": "bl-eto", "minutes": 3.0, "start_delay_s": 30.0, "fallback_fan_deg": 60.0},
        {"rocks": {0, 1}, "fail_calls": {"fine_plan": {0, 1}, "pose": {0, 1}}},
    ),
    "bl-eto-edge": (  # no first plan: a straight step, turned back from the edge
        {"method": "bl-eto", "minutes": 2.0},
        {
            "start": (99.0, 50.0),
            "rocks": {1, 7},
            "fail_calls": {"coarse_plan": {0, 1}, "phi_f": {1, 2}},
        },
    ),
}


def rounded(value: Any) -> Any:
    """JSON-able ``value`` with every float rounded to DIGITS decimals."""
    if isinstance(value, np.ndarray):
        return rounded(value.tolist())
    if isinstance(value, (list, tuple)):
        return [rounded(v) for v in value]
    if isinstance(value, dict):
        return {k: rounded(v) for k, v in value.items()}
    if isinstance(value, (float, np.floating)):
        return round(float(value), DIGITS)
    if isinstance(value, np.integer):
        return int(value)
    return value


async def _run(config: dict[str, Any], fake: dict[str, Any]) -> dict[str, Any]:
    rover = FakeRover(**fake)
    done = await Mission(rover, MissionConfig(**{**RECORDED_WITH, **config}), TimeModel()).run()
    timed = zip(rover.calls, rover.call_times, strict=True)
    return rounded(
        {
            "calls": [[c[0], t, *c[1:]] for c, t in timed],
            "plans": [[p.time_s, p.reason, p.ergodic_metric, p.states] for p in rover.plans],
            "statuses": [s.model_dump() for s in rover.statuses],
            "done": done.model_dump(),
        }
    )


def trace(name: str) -> dict[str, Any]:
    """The trace of scenario ``name`` (see the module docstring)."""
    config, fake = SCENARIOS[name]
    return asyncio.run(_run(config, fake))


def main(path: str) -> None:
    traces = {name: trace(name) for name in SCENARIOS}
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w") as fh:  # one call per line: diffs stay readable
        fh.write("{\n")
        for i, (name, t) in enumerate(traces.items()):
            fh.write(f'"{name}": {{\n')
            for key in ("calls", "plans", "statuses"):
                fh.write(f'"{key}": [\n')
                fh.write(",\n".join(json.dumps(row) for row in t[key]))
                fh.write("\n],\n")
            fh.write(f'"done": {json.dumps(t["done"])}\n')
            fh.write("}" + (",\n" if i < len(traces) - 1 else "\n"))
        fh.write("}\n")


if __name__ == "__main__":
    main(sys.argv[1])
