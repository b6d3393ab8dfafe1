"""Keep valid requests cheap without making them invalid (pure).

A valid drive to a waypoint 10 km away would keep the simulator busy for its whole budget;
ten thousand of them would be the run. The tamers shorten such requests while leaving every
bad value as it was (a value is only changed when it is already a valid one):

- ``drive``: budget at most `DRIVE_BUDGET_S` of mission time, and most waypoints moved to
  within `DRIVE_NEAR_M` of the rover (the rest keep their drawn target: far, at the rover,
  at the workspace's bound);
- ``advance``: at most `ADVANCE_MAX_S` of mission time;
- ``classify``: a unique image id per request, so every label and detection perception
  publishes can be traced to the request that caused it;
- a valid ``MissionDone`` is withheld: it ends the evaluator's mission by design.
"""

from __future__ import annotations

import math
import random
import re
from dataclasses import replace
from typing import Any

from deploy.fuzz.payloads import Case

DRIVE_BUDGET_S = 1.0
DRIVE_NEAR_M = 2.0
ADVANCE_MAX_S = 5.0
NAME = re.compile(r"^[A-Za-z0-9_.:+-]{1,64}$")

#: Keys whose valid messages are not sent, and why.
WITHHELD = {"mission_done": "a valid MissionDone ends the evaluator's mission (it scores "
            "and exits): by design, so only invalid ones are sent"}


def _finite(v: Any, lo: float, hi: float) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and (
        lo <= v <= hi
    )


def _body(case: Case, schema: str) -> dict[str, Any] | None:
    wire = case.wire
    if isinstance(wire, dict) and wire.get("schema") == schema and isinstance(
            wire.get("body"), dict):
        return wire["body"]
    return None


def _with_body(case: Case, body: dict[str, Any]) -> Case:
    return case.with_wire({**case.wire, "body": body})


def tame(key_name: str, case: Case, index: int, rover_xy: tuple[float, float]) -> Case:
    """``case`` made cheap for ``key_name`` (the same case if nothing applies)."""
    out = _tame_one(key_name, case, index, rover_xy)
    if out.then is not None:
        out = replace(out, then=_tame_one(key_name, out.then, index + 10**9, rover_xy))
    return out


def _tame_one(key_name: str, case: Case, index: int, rover_xy: tuple[float, float]) -> Case:
    if key_name == "drive":
        body = _body(case, "DriveRequest")
        if body is None:
            return case
        body = dict(body)
        budget = body.get("timeout_s", 120.0)
        if "timeout_s" not in body or (_finite(budget, 0.0, 600.0) and budget > DRIVE_BUDGET_S):
            body["timeout_s"] = DRIVE_BUDGET_S
        rng = random.Random(index)
        if all(_finite(body.get(k), -1.0e4, 1.0e4) for k in ("x", "y")) and rng.random() < 0.8:
            body["x"] = rover_xy[0] + rng.uniform(-DRIVE_NEAR_M, DRIVE_NEAR_M)
            body["y"] = rover_xy[1] + rng.uniform(-DRIVE_NEAR_M, DRIVE_NEAR_M)
        return _with_body(case, body)
    if key_name == "advance":
        body = _body(case, "AdvanceRequest")
        if body is not None and _finite(body.get("seconds"), ADVANCE_MAX_S, 600.0):
            return _with_body(case, {**body, "seconds": ADVANCE_MAX_S})
        return case
    if key_name == "classify":
        body = _body(case, "Image")
        if body is not None and isinstance(body.get("image_id"), str) and NAME.match(
                body["image_id"]):
            return _with_body(case, {**body, "image_id": image_id(index)})
        return case
    return case


def image_id(index: int) -> str:
    """The image id the tamer gives request ``index`` (traced in perception's publications)."""
    return f"fz{index}"
