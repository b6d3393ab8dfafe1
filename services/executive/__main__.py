"""``python -m services.executive``: run one mission and exit."""

import sys

from common.service import run_service
from services.executive.service import ExecutiveService

sys.exit(run_service(ExecutiveService))
