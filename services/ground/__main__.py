"""``python -m services.ground``: the ground station (the link is ``services.link``)."""

import sys

from common.service import run_service
from services.ground.service import GroundService

sys.exit(run_service(GroundService))
