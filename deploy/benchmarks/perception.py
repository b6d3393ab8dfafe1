"""Perception benchmark: the evaluate JSON of the committed weights on a small fixed test range.

``run()`` evaluates ``services/perception/weights`` on world seeds 1000-1003 (held out: training
and validation use seeds below 1000), rendering the views if they are not cached yet (~1 min on
two busy cores, seconds when cached). Targets from the issue are stated next to the figures:
accuracy >= 0.98 on unseen worlds, batch-1 latency p50 <= 2 ms (paper: 139 ms with Keras).
``python -m deploy.benchmarks.perception`` prints the dict as JSON.
"""

from __future__ import annotations

import json

SEEDS = list(range(1000, 1004))


def run() -> dict:
    """Evaluate on `SEEDS`; see `services.perception.training.evaluate` for the fields."""
    from services.perception.training.evaluate import evaluate

    out = evaluate(SEEDS)
    out["targets"] = {"accuracy": ">= 0.98", "latency_ms_p50": "<= 2.0 (paper: 139)"}
    return out


if __name__ == "__main__":
    print(json.dumps(run()))
