"""``python -m services.evaluator``: score a mission against ground truth, draw its figures."""

import sys

from common.service import run_service
from services.evaluator.service import EvaluatorService

sys.exit(run_service(EvaluatorService))
