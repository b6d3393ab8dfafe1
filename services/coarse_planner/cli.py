"""Command line for the coarse planner: `python -m services.coarse_planner plan ...`.

Plans once cold on a map file, then advances one step and re-plans warm-started, and prints
the cold plan with both solve times. Exit status: 0 planned (the status field says how the
solve went), 1 invalid input (map or start), 2 usage error.
"""

from __future__ import annotations

import argparse
import json
import sys

from common.mapfile import load_map
from services.coarse_planner.planner import CoarsePlanner, CoarsePlannerConfig

PROG = "python -m services.coarse_planner plan"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "Plan an ergodic rover trajectory (unicycle, T steps) on a coarse information map. "
            "Solves once cold, advances one step and re-solves warm-started; prints the cold "
            "plan."
        ),
        epilog=(
            "Frames: world x east, y north [m], heading counter-clockwise from +x [rad]. "
            "The map is a .npy array of shape 100x100 (cell [ix, iy] covers "
            "x in [ix, ix+1) m, y in [iy, iy+1) m), non-negative, any scale. "
            "--json prints states [[x, y, heading], ...] (T+1 rows, the first is the start), "
            "controls [[step m, turn rad], ...], ergodic_metric, solve_ms_cold, solve_ms_warm, "
            "iterations, status (solved, acceptable, max_iter or failed). "
            "Exit status: 0 planned, 1 invalid map or start, 2 usage error."
        ),
    )
    parser.add_argument("--map", required=True, metavar="MAP.npy", help="coarse map Phi_c")
    parser.add_argument(
        "--start",
        required=True,
        nargs=3,
        type=float,
        metavar=("X", "Y", "HEADING"),
        help="start state: x [m], y [m], heading [rad]",
    )
    parser.add_argument(
        "--n-starts",
        type=int,
        default=None,
        metavar="N",
        help="initial guesses for the cold solve (default: the planner's, 1)",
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

    fields = {} if args.n_starts is None else {"n_starts": args.n_starts}
    try:
        config = CoarsePlannerConfig(**fields)
        phi_c = load_map(args.map, config.map_shape)
        planner = CoarsePlanner(config)
        cold = planner.plan(phi_c, args.start)
    except ValueError as exc:
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 1
    warm = planner.replan(phi_c, cold.states[1], steps_executed=1)

    out = {
        "states": cold.states.tolist(),
        "controls": cold.controls.tolist(),
        "ergodic_metric": cold.ergodic_metric,
        "solve_ms_cold": cold.solve_ms,
        "solve_ms_warm": warm.solve_ms,
        "iterations": cold.iterations,
        "iterations_warm": warm.iterations,
        "status": cold.status,
        "status_warm": warm.status,
        "feasible": cold.feasible,
    }
    if args.json:
        print(json.dumps(out))
    else:
        x, y, heading = cold.states[-1]
        print(
            f"status {cold.status}, E = {cold.ergodic_metric:.4f}, "
            f"{len(cold.controls)} steps, end at ({x:.1f}, {y:.1f}) m heading {heading:.2f} rad\n"
            f"cold solve {cold.solve_ms:.1f} ms ({cold.iterations} iterations), "
            f"warm re-solve {warm.solve_ms:.1f} ms ({warm.iterations} iterations)"
        )
    return 0


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())
