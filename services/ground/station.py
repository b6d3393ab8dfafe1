"""Ground station logic: the science prior it uplinks and the log of what it hears back.

The science team knows the two regions of interest from orbit (paper Sec. IV-B: Phi_c is
scaled in two regions "estimated to have above-average concentrations of targets") and uplinks
them as a `PriorUpdate`. Downlinked status and detections reach the ground one light time after
the rover sent them; `GroundLedger` keeps the latest picture and formats one log line per
message, with both the rover's time stamp and the ground's receive time.

No bus, no asyncio: `services.ground.service` is the shell.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

from common.messages import Detection, MissionStatus, OrbitalData, PriorUpdate


def prior_from_orbital(orbital: OrbitalData, scale: float = 50.0) -> PriorUpdate:
    """The science prior: scale Phi_c by ``scale`` inside every region of interest.

    :param orbital: what is known from orbit (regions of interest, no rocks)
    :param scale: multiplicative factor inside the regions (paper: x50)
    """
    if not orbital.regions:
        raise ValueError("orbital data has no region of interest to uplink")
    regions = list(orbital.regions)
    return PriorUpdate(prior_id=prior_id(orbital, scale), regions=regions, scale=scale)


def prior_id(orbital: OrbitalData, scale: float) -> str:
    """The prior's name, a digest of what it says: the same prior sent again (a restarted
    ground station) has the same id, so the map server applies it once."""
    text = json.dumps([[r.model_dump() for r in orbital.regions], scale], sort_keys=True)
    return "prior-" + hashlib.sha256(text.encode()).hexdigest()[:16]


def _minutes(t_s: float) -> str:
    return f"{t_s / 60.0:6.1f} min"


@dataclass
class GroundLedger:
    """What the ground knows about the rover, light time late."""

    statuses: int = 0
    detections: list[Detection] = field(default_factory=list)
    last_status: MissionStatus | None = None
    other: int = 0

    def on_status(self, status: MissionStatus, received_s: float) -> str:
        """Record a downlinked status; return its log line.

        :param received_s: mission time the ground received it [s] (the ground's clock when it
            handled the message; it can lag the link's delivery by one clock tick)
        """
        self.statuses += 1
        self.last_status = status
        return (
            f"status  rover t={_minutes(status.time_s)} (heard at {_minutes(received_s)}, "
            f"{(received_s - status.time_s) / 60.0:.1f} min late)  "
            f"at ({status.x:5.1f}, {status.y:5.1f}) m  {status.phase}  "
            f"images {status.images}  detections {status.detections}  "
            f"driven {status.odometer_m:.1f} m"
        )

    def on_detection(self, det: Detection, received_s: float) -> str:
        """Record a downlinked detection; return its log line.

        :param received_s: mission time the ground received it [s]
        """
        self.detections.append(det)
        where = (
            f"({det.position[0]:5.1f}, {det.position[1]:5.1f}) m"
            if det.position is not None
            else "(not localised)"
        )
        return (
            f"rock    rover t={_minutes(det.time_s)} (heard at {_minutes(received_s)})  "
            f"{det.label} p={det.confidence:.2f} at {where}  image {det.image_id}  "
            f"[{len(self.detections)} heard so far]"
        )
