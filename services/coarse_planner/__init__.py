"""Coarse (rover body) ergodic planner: pure planning logic, no bus."""

from services.coarse_planner.planner import CoarsePlan, CoarsePlanner, CoarsePlannerConfig

__all__ = ["CoarsePlan", "CoarsePlanner", "CoarsePlannerConfig"]
