"""The chaos harness's bookkeeping: which processes a study hits, what counts as completed."""

from __future__ import annotations

import random

from deploy.chaos import PROCESSES, ran_its_length, services_to_hit


def test_a_study_of_ten_missions_with_three_faults_hits_every_process() -> None:
    rng = random.Random(0)
    hit = {name for k in range(10) for name in services_to_hit(k, 3, rng, study=True)}
    assert hit == set(PROCESSES)
    assert len(services_to_hit(0, 3, rng, study=True)) == 3


def test_a_mission_stopped_early_is_not_completed() -> None:
    full = {"complete": True, "mission_time_s": 2700.1}
    assert ran_its_length(full, 45.0)
    assert not ran_its_length({**full, "mission_time_s": 1900.8}, 45.0)  # executive stopped
    assert not ran_its_length({**full, "complete": False}, 45.0)
    assert not ran_its_length({"complete": False, "report": "missing"}, 45.0)
