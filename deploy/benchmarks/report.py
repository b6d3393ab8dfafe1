"""The one output shape of every benchmark: figures, their raw floors, and the ratios (issue 18).

Machines here differ 3-5x in speed from one day to the next, so an absolute figure cannot
judge the stack. Every part measures, in the same run, the same work done by the bare library
(raw zenoh-python, a raw PyBullet render, a plain `casadi.Opti`, onnxruntime) and reports

    {"part": ..., "figures": {...}, "raw": {...}, "ratios": {name: {"value", "goal", "met"}},
     "details": {...}}

with every ratio taken as project / raw (so a time ratio below 1 means faster than the floor,
a throughput ratio below 1 slower) and its goal written as ``"<= x"`` or ``">= x"``.
"""

from __future__ import annotations

import math
import re
import sys
from typing import Any, TextIO

_GOAL = re.compile(r"^\s*(<=|>=)\s*([-+0-9.eE]+)\s*$")


def goal_met(value: float, goal: str) -> bool:
    """Whether ``value`` meets ``goal`` (``"<= 1.3"`` or ``">= 0.6"``); NaN never does."""
    match = _GOAL.match(goal)
    if match is None:
        raise ValueError(f"a goal is '<= x' or '>= x', got {goal!r}")
    bound = float(match.group(2))
    if not math.isfinite(value):
        return False
    return value <= bound if match.group(1) == "<=" else value >= bound


def ratio(project: float, raw: float, goal: str) -> dict[str, Any]:
    """The ratio project / raw [-] with its goal and whether it is met."""
    value = project / raw if raw else float("nan")
    return {"value": value, "goal": goal, "met": goal_met(value, goal)}


def report(
    part: str,
    figures: dict[str, Any],
    raw: dict[str, Any],
    ratios: dict[str, dict[str, Any]],
    details: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """One benchmark's result in the common shape (module docstring)."""
    for name, r in ratios.items():
        if set(r) < {"value", "goal", "met"}:
            raise ValueError(f"ratio {name!r} lacks value/goal/met: {r}")
    return {"part": part, "figures": figures, "raw": raw, "ratios": ratios,
            "details": details or {}}


def print_ratios(result: dict[str, Any], file: TextIO = sys.stderr) -> None:
    """A short human-readable table of a report's ratios."""
    print(f"{result['part']}:", file=file)
    for name, r in result["ratios"].items():
        mark = "met" if r["met"] else "NOT met"
        print(f"  {name:<40} {r['value']:9.3f}   goal {r['goal']:<8} {mark}", file=file)
