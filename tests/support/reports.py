"""Comparing mission reports: what differs between two runs of the same mission by design."""

from __future__ import annotations

from typing import Any


def stable(report: dict[str, Any]) -> dict[str, Any]:
    """``report`` without wall time and the mission id (each run has its own), so two runs of
    the same seed compare equal."""
    out = {k: v for k, v in report.items() if k != "wall_s"}
    run = dict(out.get("run", {}))
    run.pop("mission_id", None)
    config = dict(run.get("config", {}))
    config["common"] = {k: v for k, v in config.get("common", {}).items() if k != "mission_id"}
    run["config"] = config
    out["run"] = run
    health = dict(out.get("health", {}))
    health.pop("events", None)  # wall-clock times of restarts
    if health:
        out["health"] = health
    return out
