"""Fine (mast camera) ergodic planner: pure planning logic, no bus."""

from services.fine_planner.planner import FinePlan, FinePlanner, FinePlannerConfig

__all__ = ["FinePlan", "FinePlanner", "FinePlannerConfig"]
