"""The evaluator's check of MissionDone against what it observed (the forged-summary attack)."""

from __future__ import annotations

from common.messages import MissionDone
from services.evaluator.consistency import Observed, disagreements, may_still_land


def _done(**kw: object) -> MissionDone:
    base = dict(
        time_s=5400.5,
        method="bl-eto",
        reason="end of mission",
        images=790,
        detections=30,
        coarse_replans=10,
        fine_replans=5,
        coarse_steps=158,
        planning_s=1000.0,
    )
    return MissionDone(**{**base, **kw})  # type: ignore[arg-type]


SEEN = Observed(images=790, detections=30, clock_s=5400.2, method="bl-eto", minutes=90.0)


def test_an_honest_summary_agrees_exactly() -> None:
    assert disagreements(_done(), SEEN) == []


def test_no_tolerance_a_forger_could_fill() -> None:
    """One image or one detection off is a contradiction (there was a tolerance of 2, which
    2 forged detections filled); fewer heard than reported may still be in flight."""
    assert disagreements(_done(detections=31), SEEN) == [
        "31 detections reported, 30 published with evidence"
    ]
    assert disagreements(_done(images=789), SEEN) == ["789 images reported, 790 captured"]
    assert may_still_land(_done(detections=31), SEEN)
    assert not may_still_land(_done(detections=29), SEEN)
    assert not may_still_land(_done(), SEEN)


def test_the_forged_summary_of_the_attack_is_caught() -> None:
    """A forged MissionDone 'complete, 5/5' early in a mission: every count contradicts."""
    early = Observed(images=0, detections=0, clock_s=12.0, method="bl-eto", minutes=90.0)
    problems = disagreements(_done(images=5, detections=5), early)
    assert len(problems) == 3
    assert any("5 images reported, 0 captured" in p for p in problems)
    assert any("the clock is at 12.0 s" in p for p in problems)


def test_method_and_an_early_end_of_mission_are_caught() -> None:
    assert disagreements(_done(method="fixed"), SEEN)[0].startswith("method 'fixed'")
    early_end = Observed(images=790, detections=30, clock_s=600.0, method="bl-eto", minutes=90.0)
    assert "before the end" in disagreements(_done(time_s=600.0), early_end)[0]
    # a mission that stopped early says why: not an "end of mission"
    assert disagreements(_done(time_s=600.0, reason="service perception gone"), early_end) == []


def test_the_outcome_tells_a_mission_that_ran_its_length_from_an_aborted_one() -> None:
    from services.evaluator.report import outcome

    ran = MissionDone(
        time_s=5400.0, method="bl-eto", reason="end of mission", images=1, detections=0,
        coarse_replans=0, fine_replans=0, coarse_steps=1, planning_s=0.0,
    )
    assert outcome(ran) == "ran its length"
    gone = ran.model_copy(update={"reason": "service sim_bridge gone: not alive for 30 s"})
    assert outcome(gone) == "aborted: service sim_bridge gone: not alive for 30 s"
    assert outcome(None) == "no summary"
