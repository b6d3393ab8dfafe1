"""Plausibility of the simulator's clock ticks, bounded by rate and not only by step.

A follower refused a tick that went back or jumped more than one request can advance the
simulation, but 40 ticks of +899 s, 20 ms apart, each passed that step check and walked every
follower's clock 36,000 s ahead in under a second (issue 28, item 5). The guard here also caps
how fast mission time may be gained against the follower's own wall clock: a token bucket of
mission seconds that refills at ``max_rate`` per wall second up to ``burst_s``. Pure logic (no
bus, no asyncio), driven by `common.clock.MissionClock`.

Why these defaults (docs/security.md, "Clock sanity"):

- the real simulator gains mission time by physics while driving (``python -m deploy.bench
  sim``, docs/results/bench: 13-50 mission s per wall s on this 2-core machine, 61-64 per CPU
  second) and in charges of a few seconds per request (a coarse plan 6 s, an image 1.5 s, an
  ``advance`` at most 600 s). Two 90-minute missions of the protocol-2 study took 199 and 242 s
  wall (22-27x real time), no tick more than 11 s ahead of the one before;
- ``max_rate`` = 2000 mission s per wall s is 30x that physics per CPU second, so a machine
  ten times faster still passes (tests/unit/test_clock_guard.py replays such missions), and
  ``burst_s`` = 1800 s passes three 600 s advances back to back and every test's fake clock
  (its ClockSource jumps total at most 1200 s; its fake-rover missions last at most 3 minutes);
- the walk gains 45,000 s per wall s: after the burst it is refused (1798 of its 35,960 s get
  through, then every tick is refused and the alarm is raised).

The fake rover of tests/support, with no bus in between, gains up to 3,800 mission s per wall
s over a second (bl-eto and random, 90 minutes): a stack that fast over a long mission would
need a higher ``max_rate`` ([common.clock_limits]).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, Field

#: The longest mission time one request to the simulator may take [s]: a drive's budget, an
#: `advance` (common.messages bounds both by it).
LONGEST_REQUEST_S = 600.0
#: Largest jump of mission time between two ticks a follower accepts [s]: longer than any
#: single request advances the simulation, with margin for a tick lost on the way.
MAX_JUMP_S = 900.0

Cause = Literal["backwards", "jump", "rate"]


class ClockLimits(BaseModel):
    """How far and how fast a follower lets mission time advance (module docstring)."""

    max_jump_s: float = Field(
        MAX_JUMP_S,
        gt=0.0,
        description="largest gain of mission time in one tick [s]; a bigger one is refused",
    )
    max_rate: float = Field(
        2000.0,
        gt=0.0,
        description="mission seconds a follower gains per wall second, sustained [s/s]",
    )
    burst_s: float = Field(
        1800.0,
        gt=0.0,
        description="mission time that may be gained at once beyond max_rate [s]: the bucket "
        "of the rate bound (three of the longest requests, 600 s each)",
    )
    alarm_after: int = Field(
        3,
        ge=1,
        description="refused ticks in a row that raise the alarm (an error and the "
        "heartbeat's alarm) [count]",
    )


@dataclass(frozen=True)
class Verdict:
    """What the guard made of one tick: accepted, or refused with its cause and why."""

    accepted: bool
    cause: Cause | None = None
    detail: str = ""


class ClockGuard:
    """Checks ticks against ``limits``; keeps the bucket and the run of refused ticks.

    ``check(t, now, wall_s)``: ``t`` the tick [mission s], ``now`` the follower's mission time
    [s], ``wall_s`` the follower's monotonic wall time [s]. The first tick is taken as it is (a
    service that joins mid-mission) and costs nothing from the bucket.
    """

    def __init__(self, limits: ClockLimits | None = None) -> None:
        self.limits = limits or ClockLimits()
        self.tokens = self.limits.burst_s
        self._wall: float | None = None
        self.run = 0  # refused ticks in a row
        self.refused = 0
        self.alarm: str | None = None  # the last alarm's text, kept for the heartbeat
        self._run_first: Verdict | None = None
        self._run_causes: Counter[str] = Counter()
        self._run_why: str | None = None  # why the run's first backward tick went back
        self._from: float | None = None  # where the last accepted gain began [mission s]
        self._gain = 0.0  # and how much it gained [s]

    def _refill(self, wall_s: float) -> None:
        if self._wall is not None:
            gained = max(0.0, wall_s - self._wall) * self.limits.max_rate
            self.tokens = min(self.limits.burst_s, self.tokens + gained)
        self._wall = wall_s

    def check(self, t: float, now: float, wall_s: float, first: bool = False) -> Verdict:
        self._refill(wall_s)
        gain = t - now
        lim = self.limits
        if first:
            verdict = Verdict(True)
        elif gain < -1e-9:
            behind = -gain
            if behind > lim.max_jump_s:
                why = (f"more than a simulator restart explains (at most {lim.max_jump_s:.0f} "
                       "s): this follower's clock was pushed ahead earlier")
            else:
                if self._run_why is None:
                    self._run_why = self._why_back(t)
                why = self._run_why
            verdict = Verdict(False, "backwards", f"{behind:.3f} s behind {now:.3f} s, {why}")
        elif gain > lim.max_jump_s:
            verdict = Verdict(
                False, "jump", f"{gain:.3f} s ahead of {now:.3f} s in one tick (bound "
                f"{lim.max_jump_s:.0f} s)"
            )
        elif gain > self.tokens:
            verdict = Verdict(
                False, "rate", f"{gain:.3f} s ahead of {now:.3f} s exceeds the rate bound "
                f"({lim.max_rate:.0f} mission s per wall s, burst {lim.burst_s:.0f} s; "
                f"{self.tokens:.1f} s allowed now)"
            )
        else:
            self.tokens -= max(0.0, gain)
            verdict = Verdict(True)
            if gain > 1e-9:
                self._from, self._gain = now, gain
        self._count(verdict)
        return verdict

    def _why_back(self, t: float) -> str:
        """Why a tick went back to ``t`` by at most ``max_jump_s``, the first of its run (the
        ticks after it in the run continue from it, so they share its cause).

        A restarted simulator redoes its last request from where that request began, which is
        no later than where the last tick this follower accepted began to gain; it goes back by
        at most ``max_jump_s``. A tick inside the last accepted gain, or one that undoes a gain
        no request can make, is the genuine clock after a tick that pushed this follower ahead
        (issue 28, item 5: the walk's forged tick, then the simulator's own)."""
        if self._from is not None and t > self._from + 1e-9:
            return (f"inside the {self._gain:.3f} s the last accepted tick gained from "
                    f"{self._from:.3f} s, where no restart lands (it resumes where its request "
                    "began): that tick pushed this follower ahead")
        if self._gain > LONGEST_REQUEST_S:
            return (f"undoing a tick that gained {self._gain:.3f} s, more than one request can "
                    f"({LONGEST_REQUEST_S:.0f} s): that tick pushed this follower ahead")
        return ("as after a simulator restart (it redoes its last request, at most "
                f"{self.limits.max_jump_s:.0f} s back)")

    def _count(self, verdict: Verdict) -> None:
        if verdict.accepted:
            self.run, self._run_first, self._run_why = 0, None, None
            self._run_causes.clear()
            return
        self.refused += 1
        self.run += 1
        self._run_causes[verdict.cause or "rate"] += 1
        if self._run_first is None:
            self._run_first = verdict
        if self.run == self.limits.alarm_after:
            self.alarm = alarm_text(self.run, self._run_causes, self._run_first, verdict)


_WHAT = {
    "backwards": "went backwards",
    "jump": "jumped ahead by more than one request can",
    "rate": "gained mission time faster than the simulator can",
}


def alarm_text(run: int, causes: Counter[str], first: Verdict, last: Verdict) -> str:
    """The alarm: how many ticks in a row were refused, for which causes, and why the first and
    the last were (the first is what started the run: once a too-fast tick is refused, the
    ticks that follow it are also too far ahead of this follower's clock)."""
    counts = ", ".join(f"{c} {n}" for c, n in sorted(causes.items()))
    text = (
        f"clock alarm: {run} ticks in a row refused ({counts}); the first "
        f"{_WHAT[first.cause or 'rate']}: {first.detail}"
    )
    if last is not first:
        text += f"; the last {_WHAT[last.cause or 'rate']}: {last.detail}"
    return text
