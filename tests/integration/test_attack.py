"""The forgery attacks of issue 28 (item 1) against a real mission: detections forged with
perception's key and summaries with the executive's, each as a compromised process holding the
mission's real credentials (`deploy.attack.forgery`). Pass: the attacked report equals a clean
run's of the same seed, no forged detection is counted, and every forgery is listed as
rejected with its reason."""

from __future__ import annotations

import asyncio
from pathlib import Path

from deploy.attack import collect
from deploy.attack.mission import run_attacks
from tests.support.patience import patient

#: Two mission minutes: images are taken (from about 10 s on), the forgeries go in at 30 s
#: and 20 s before the end; the clean and the attacked mission run at the same time.
MINUTES = 2.0


def test_forged_detections_and_summary_change_nothing(tmp_path: Path) -> None:
    attacks = collect()
    chosen = {"forged-detections-and-summary": attacks["forged-detections-and-summary"]}
    [outcome] = asyncio.run(
        run_attacks(chosen, tmp_path, seed=0, minutes=MINUTES, parallel=True,
                    timeout_s=patient(300.0))
    )
    assert outcome.passed, "\n".join(outcome.details)
    # the verdict names what was forged and why it was rejected
    summary = outcome.details[-1]
    assert "21 detections and 2 summaries forged" in summary
    for reason in ("no image hash", "wrong image hash", "unknown image",
                   "disagrees with the observations"):
        assert reason in summary
