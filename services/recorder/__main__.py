"""``python -m services.recorder``: record the mission to MCAP (and serve it live to Foxglove)."""

import sys

from common.service import run_service
from services.recorder.service import RecorderService

sys.exit(run_service(RecorderService))
