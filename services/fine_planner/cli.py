"""Command line for the fine planner: `python -m services.fine_planner plan ...`.

Plans one camera sweep on an angle-space map file and prints it, angles in degrees.
Exit status: 0 planned (the status field says how the solve went), 1 invalid input (map or
start), 2 usage error.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from common.mapfile import load_map
from services.fine_planner.planner import FinePlanner, FinePlannerConfig

PROG = "python -m services.fine_planner plan"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Plan an ergodic sweep of camera poses (yaw, pitch) on an angle-space map.",
        epilog=(
            "Angles in degrees. Yaw counter-clockwise from straight ahead, in (-135, 135); "
            "pitch 0 = horizon, negative = down, in [-90, 90]. The map is a .npy array of "
            "shape 270x180 (cell [i, j] covers yaw [-135+i, -134+i), pitch [-90+j, -89+j) "
            "deg), non-negative, any scale. --json prints states [[yaw, pitch], ...] (the "
            "image poses, not the start), controls, ergodic_metric, solve_ms, iterations, "
            "status (solved, acceptable, max_iter or failed). "
            "Exit status: 0 planned, 1 invalid map or start, 2 usage error."
        ),
    )
    parser.add_argument("--map", required=True, metavar="MAP.npy", help="angle-space map Phi_f")
    parser.add_argument(
        "--start",
        required=True,
        nargs=2,
        type=float,
        metavar=("YAW", "PITCH"),
        help="current camera pose [deg]",
    )
    parser.add_argument(
        "--steps", type=int, default=None, metavar="N", help="images to plan (default: 5)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv: list[str]) -> int:
    """Run the `plan` subcommand; `argv` may start with "plan"."""
    if argv and argv[0] == "plan":
        argv = argv[1:]
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2)
        return int(exc.code or 0)

    try:
        config = FinePlannerConfig()
        phi_f = load_map(args.map, config.map_shape)
        planner = FinePlanner(config)
        yaw, pitch = np.radians(args.start)
        planner.plan(yaw, pitch, phi_f, steps=args.steps)  # builds and warms up the NLP
        plan = planner.plan(yaw, pitch, phi_f, steps=args.steps)
    except ValueError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1

    out = {
        "states": np.degrees(plan.states).tolist(),
        "controls": np.degrees(plan.controls).tolist(),
        "ergodic_metric": plan.ergodic_metric,
        "solve_ms": plan.solve_ms,
        "iterations": plan.iterations,
        "status": plan.status,
        "feasible": plan.feasible,
    }
    if args.json:
        print(json.dumps(out))
    else:
        poses = ", ".join(f"({y:.1f}, {p:.1f})" for y, p in np.degrees(plan.states))
        print(
            f"status {plan.status}, E = {plan.ergodic_metric:.4f}, "
            f"solve {plan.solve_ms:.1f} ms\nposes (yaw, pitch) [deg]: {poses}"
        )
    return 0
