"""``bl-eto+``: BL-ETO whose camera plans on what it can still learn from this stop.

Beyond the paper (docs/design.md, "bl-eto+"). The paper's Phi_f projects Phi_c through the
terrain with pitch bands and knows nothing of what earlier images showed, so consecutive
sweeps a few metres apart re-image most of the same ground. Here two things change, and
Algorithm 1 does not:

1. Phi_f is the ``unseen`` kind (`services.map_server.maps.build_unseen_fine_map`): the Phi_c
   mass of the ground in view from this stop (within the identification range, not hidden by
   the terrain, not behind the rover's body) that no image has shown yet, pushed forward into
   the mast's angle space;
2. the fine ETO's metric compares the time average of the images' footprints (the camera's
   field of view), not of their centres, with Phi_f (`services.fine_planner.planner`,
   "Footprints"), so the T = ``images_per_sweep`` images spread their fields of view over
   the ground left to see instead of bunching their centres.

3. the camera may slew up to ``plus_max_slew_deg`` (90 deg) per image instead of the fine
   planner's 40 deg, so five 45 deg images can span the 270 deg the mast allows; the paper
   bounds slews but gives no figure (the 40 deg are ours).

4. the body plans on Phi_c with the seen ground taken out (`PhiCRequest.kind = "unseen"`,
   `services.map_server.maps.unseen_coarse_map`), so it brings the camera to ground left to
   see; the coverage baselines nbv and sweep plan their body on the same map, so the three
   differ only in their camera.

Phi_f is frozen for the sweep but for detections (Algorithm 1). A detection that put a new
rock on Phi_c (not one already known) makes the map server rebuild the sweep's map from the
raised Phi_c and the ground seen so far, and the camera replans its remaining steps on it;
the images taken are not held in c_k then, since their ground is no longer in the map.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from services.executive.methods.bl_eto import BlEtoCamera

if TYPE_CHECKING:
    from common.messages import PhiCKind, PhiFKind
    from services.executive.sweep_context import CameraConfig


class BlEtoPlusCamera(BlEtoCamera):
    name: ClassVar[str] = "bl-eto+"
    phi_f_kind: ClassVar[PhiFKind] = "unseen"
    footprints: ClassVar[bool] = True
    replan_keeps_visited: ClassVar[bool] = False
    body_map: ClassVar[PhiCKind] = "unseen"

    def __init__(self, config: CameraConfig) -> None:
        super().__init__(config)
        self.max_slew_deg = config.plus_max_slew_deg


METHOD = BlEtoPlusCamera
