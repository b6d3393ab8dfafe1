"""The mission time model, in one place (``[common.time_model]`` in deploy/mission.toml).

Mission time is owned by the simulator bridge and advances only through physics and explicit
charges, so what the rover spends its 90 minutes on is visible and explainable:

- driving: physics time while the wheels turn (speed ``drive_speed_m_s``);
- camera slews: ``|delta angle| / slew_rate_deg_s`` per pan/tilt move, for every method, or
  none at all (``charge_slews = false``: the mast turns in no mission time, as in the paper's
  accounting, which names only images and planning);
- imaging: ``capture_classify_s`` per image, for every method (paper: ~1.5 s to capture and
  classify);
- planning: each coarse or fine solve is charged ``coarse_plan_s`` / ``fine_plan_s``
  (``charge = "configured"``, the default, so the same seed gives the same mission), or the
  measured solve time times ``compute_scale`` (``charge = "measured"``, e.g. to model a slower
  flight computer). Only bl-eto plans the camera, so ``fine_plan_s`` is its camera-planning
  charge.

The paper's path-length gap (BL-ETO 755.7 m vs ~1580 m for the baselines in 90 min) comes from
this budget: every BL-ETO step spends time on five images, a fine plan (and slews, if charged)
where the fixed camera spends one image. docs/design.md derives deploy/paper.toml's figures
from the paper's (about 22 s per BL-ETO step, 7.5 s for five images).
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, Field


class TimeModel(BaseModel):
    drive_speed_m_s: float = Field(0.3, gt=0.0, description="cruise speed [m/s]")
    slew_rate_deg_s: float = Field(30.0, gt=0.0, description="mast pan/tilt rate [deg/s]")
    charge_slews: bool = Field(
        True, description="charge mast slews at slew_rate_deg_s (false: slews take no time)"
    )
    capture_classify_s: float = Field(
        1.5, ge=0.0, description="mission time per image, capture + classification [s]"
    )
    coarse_plan_s: float = Field(6.0, ge=0.0, description="charge per coarse plan [s]")
    fine_plan_s: float = Field(3.0, ge=0.0, description="charge per fine plan [s]")
    charge: Literal["configured", "measured"] = Field(
        "configured", description="charge planning as configured figures or measured compute"
    )
    compute_scale: float = Field(
        1.0, gt=0.0, description="factor on measured compute time when charge = measured"
    )

    def charged_slew_rate_deg_s(self) -> float:
        """The rate at which the simulator charges mast slews [deg/s] (infinite: free)."""
        return self.slew_rate_deg_s if self.charge_slews else math.inf

    def planning_charge(self, kind: Literal["coarse", "fine"], measured_s: float) -> float:
        """Mission seconds to charge for one plan [s]."""
        if self.charge == "measured":
            return measured_s * self.compute_scale
        return self.coarse_plan_s if kind == "coarse" else self.fine_plan_s
