"""Comparing mission reports: what differs between two runs of the same mission by design."""

from __future__ import annotations

from typing import Any

from common.runinfo import outcome


def stable(report: dict[str, Any]) -> dict[str, Any]:
    """``report`` as two runs of the same seed must agree on it (`common.runinfo.outcome`)."""
    return outcome(report)
