"""Comparing mission reports: what differs between two runs of the same mission by design."""

from __future__ import annotations

from typing import Any


def stable(report: dict[str, Any]) -> dict[str, Any]:
    """``report`` without wall time, the mission id (each run has its own) and the processes'
    health but for what was missing at the end, so two runs of the same seed compare equal
    however their processes fared."""
    out = {k: v for k, v in report.items() if k != "wall_s"}
    run = dict(out.get("run", {}))
    run.pop("mission_id", None)
    config = dict(run.get("config", {}))
    config["common"] = {k: v for k, v in config.get("common", {}).items() if k != "mission_id"}
    run["config"] = config
    out["run"] = run
    if "health" in out:  # restarts, kills and exit codes are how it went, not what it found
        out["health"] = {"missing": out["health"].get("missing", [])}
    return out
