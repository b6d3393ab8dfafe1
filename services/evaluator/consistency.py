"""Does the executive's `MissionDone` agree with what the evaluator observed itself?

Defence in depth behind the access rules (only the executive may publish `MissionDone`, but
zenoh does not tell a subscriber which session sent a sample, so a process holding the
executive's key can publish one too): the evaluator counts images (the simulator's
`ImageTruth`, one per capture), the detections with provenance (`services.evaluator.evidence`
rules 1-3: a detection of an image the simulator captured, with its hash, that perception
classified; forged ones without it do not count; those the view rule keeps from scoring do),
follows the mission clock, and knows the configured method and length. The counts must agree
exactly once the messages in flight have landed (`may_still_land` says when waiting can still
help); there is no tolerance a forger could fill. A summary that disagrees is rejected
(report.json ``rejected``).
"""

from __future__ import annotations

from dataclasses import dataclass

from common.messages import END_OF_MISSION, MissionDone

#: Mission time the summary may lead the evaluator's clock by (the last tick in flight) [s].
CLOCK_SLACK_S = 30.0


@dataclass(frozen=True)
class Observed:
    """What the evaluator heard itself by the time `MissionDone` arrived."""

    images: int
    detections: int  # with provenance (`services.evaluator.evidence.Verdict.admitted`)
    clock_s: float
    method: str
    minutes: float


def disagreements(done: MissionDone, seen: Observed) -> list[str]:
    """Each way ``done`` contradicts ``seen``; empty when they agree."""
    problems = []
    if done.method != seen.method:
        problems.append(f"method {done.method!r}, but this mission runs {seen.method!r}")
    if done.images != seen.images:
        problems.append(f"{done.images} images reported, {seen.images} captured")
    if done.detections != seen.detections:
        problems.append(
            f"{done.detections} detections reported, {seen.detections} published with evidence"
        )
    if done.time_s > seen.clock_s + CLOCK_SLACK_S:
        problems.append(
            f"ends at {done.time_s:.1f} s mission time, the clock is at {seen.clock_s:.1f} s"
        )
    if done.reason == END_OF_MISSION and done.time_s < seen.minutes * 60.0 - CLOCK_SLACK_S:
        problems.append(
            f"'end of mission' at {done.time_s:.1f} s, before the end ({seen.minutes:g} min)"
        )
    return problems


def may_still_land(done: MissionDone, seen: Observed) -> bool:
    """Whether messages still in flight could make ``seen`` agree with ``done``: the
    evaluator has heard fewer images or detections than reported, or its clock is behind."""
    return (
        seen.images < done.images
        or seen.detections < done.detections
        or seen.clock_s + CLOCK_SLACK_S < done.time_s
    )
