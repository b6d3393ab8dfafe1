"""IPOPT's outcome as both planners report it (on the wire too: `common.messages.PlannerStatus`).

Kept apart from `common.ergodic`, which is only the metric's math.
"""

from __future__ import annotations

from typing import Any

from common.messages import PlannerStatus

SolveStatus = PlannerStatus
"""Outcome of an IPOPT solve as both planners report it."""

_IPOPT_STATUS: dict[str, SolveStatus] = {
    "Solve_Succeeded": "solved",
    "Solved_To_Acceptable_Level": "acceptable",
    "Maximum_Iterations_Exceeded": "max_iter",
}


def solve_status(stats: dict[str, Any]) -> SolveStatus:
    """IPOPT's ``return_status`` (from ``solver.stats()``) as a `SolveStatus`; else "failed"."""
    return _IPOPT_STATUS.get(stats.get("return_status", ""), "failed")
