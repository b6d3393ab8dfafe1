"""The clock guard (common/clock_guard.py): genuine fast missions pass, the +899 s walk does not,
and a run of refused ticks raises an alarm that names the real cause."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from common.clock import MissionClock
from common.clock_guard import ClockGuard, ClockLimits
from common.time_model import TimeModel


def _feed(guard: ClockGuard, ticks: list[tuple[float, float]]) -> list[bool]:
    """(wall [s], mission time [s]) pairs through the guard as a follower would; accepted?"""
    now, out = 0.0, []
    for i, (wall, t) in enumerate(ticks):
        verdict = guard.check(t, now, wall, first=i == 0)
        if verdict.accepted:
            now = max(now, t)
        out.append(verdict.accepted)
    return out


def _fast_mission(speedup: float, seed: int, minutes: float = 90.0) -> list[tuple[float, float]]:
    """A genuine mission's ticks on a machine ``speedup`` times faster than this one: a start
    delay of 3 x 600 s advances back to back, then coarse steps of a drive (a tick every 0.5
    mission s, physics at 64 mission s per CPU s here, `python -m deploy.bench sim`), a coarse
    plan charge, five slews and images and a fine plan charge, each charge one tick 1 ms of
    wall after the last (a request's round trip)."""
    tm, rng = TimeModel(), np.random.default_rng(seed)
    physics = 64.0 * speedup  # [mission s / wall s]
    wall, t, ticks = 0.0, 0.0, [(0.0, 0.0)]
    for _ in range(3):
        wall, t = wall + 1e-3, t + 600.0
        ticks.append((wall, t))
    while t < minutes * 60.0 + 1800.0:
        for _ in range(int(rng.uniform(20, 80))):  # a 10-40 s drive
            wall, t = wall + 0.5 / physics, t + 0.5
            ticks.append((wall, t))
        charges = [tm.coarse_plan_s] + [0.4, tm.capture_classify_s] * 5 + [tm.fine_plan_s]
        for c in charges:
            wall, t = wall + 1e-3, t + c
            ticks.append((wall, t))
    return ticks


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("speedup", [1.0, 4.0, 10.0])
def test_a_genuine_fast_mission_is_never_refused(speedup: float, seed: int) -> None:
    guard = ClockGuard()
    assert all(_feed(guard, _fast_mission(speedup, seed)))
    assert guard.refused == 0 and guard.alarm is None


def test_the_walk_of_899_s_ticks_is_stopped() -> None:
    """Issue 28: 40 ticks of +899 s, 20 ms apart, each under the 900 s step bound. The rate bound
    lets the burst through and refuses the rest: the clock gains at most ``burst_s`` plus the
    rate over the walk's 0.8 s, not 36,000 s."""
    limits = ClockLimits()
    guard = ClockGuard(limits)
    start = 13_086.0
    ticks = [(0.0, start)] + [(0.02 * i, start + 899.0 * i) for i in range(1, 41)]
    accepted = _feed(guard, ticks)
    gained = max(t for (_, t), ok in zip(ticks, accepted, strict=True) if ok) - start
    assert gained <= limits.burst_s + 0.8 * limits.max_rate
    assert gained < 0.1 * 40 * 899.0
    assert sum(not ok for ok in accepted) >= 35
    assert guard.alarm is not None and "faster than the simulator can" in guard.alarm


def test_the_step_bound_still_holds_for_one_tick() -> None:
    guard = ClockGuard()
    assert guard.check(10.0, 0.0, 0.0, first=True).accepted
    verdict = guard.check(1e9, 10.0, 100.0)
    assert not verdict.accepted and verdict.cause == "jump"


def test_the_bucket_refills_with_wall_time() -> None:
    """The rate is sustained: after a drained burst, one wall second allows max_rate again."""
    limits = ClockLimits(max_rate=100.0, burst_s=200.0, max_jump_s=900.0)
    guard = ClockGuard(limits)
    assert guard.check(0.0, 0.0, 0.0, first=True).accepted
    assert guard.check(200.0, 0.0, 0.0).accepted  # the whole burst
    assert guard.check(250.0, 200.0, 0.1).cause == "rate"  # 10 s of tokens, 50 asked
    assert guard.check(250.0, 200.0, 0.6).accepted  # 60 s of tokens by then


@pytest.mark.parametrize(
    ("behind", "says", "not_says"),
    [
        (30.0, "as after a simulator restart", "pushed ahead"),
        (5000.0, "pushed ahead", "as after a simulator restart"),
    ],
)
def test_a_backward_tick_names_a_restart_only_when_it_can_be_one(
    behind: float, says: str, not_says: str
) -> None:
    guard = ClockGuard(ClockLimits(alarm_after=3))
    guard.check(10_000.0, 0.0, 0.0, first=True)
    for i in range(3):
        verdict = guard.check(10_000.0 - behind + i, 10_000.0, 1.0 + i)
        assert verdict.cause == "backwards"
    assert guard.alarm is not None
    assert "3 ticks in a row refused (backwards 3)" in guard.alarm
    assert "went backwards" in guard.alarm
    assert says in guard.alarm and not_says not in guard.alarm


def _alarm_after(accepted: list[float], refused: list[float]) -> str:
    """The alarm of a follower that accepted ``accepted`` ticks (a wall second apart) and then
    refused ``refused`` (backward) ones."""
    guard = ClockGuard(ClockLimits(alarm_after=len(refused)))
    now = accepted[0]
    for i, t in enumerate(accepted):
        assert guard.check(t, now, float(i), first=i == 0).accepted
        now = max(now, t)
    for i, t in enumerate(refused):
        assert guard.check(t, now, len(accepted) + float(i)).cause == "backwards"
    assert guard.alarm is not None
    return guard.alarm


@pytest.mark.parametrize(
    ("accepted", "refused", "restart"),
    [
        # the CI run of the walk: one forged +899 s tick, then the simulator's own, still moving
        ([120.0, 135.4, 1034.4], [151.0, 151.5, 152.0], False),
        # the same with the rover idle: the simulator repeats the time the forged tick left
        ([120.0, 135.4, 1034.4], [135.4, 135.4, 135.4], False),
        # a +300 s tick (a request can make it), then ticks inside what it gained
        ([100.0, 400.0], [250.0, 251.0, 252.0], False),
        # a restart in a drive: back to where the drive began, then the drive again, whose
        # ticks pass the last accepted one's start (the run keeps its first tick's cause)
        ([90.0, 100.0, 101.0, 102.0], [100.0, 100.5, 101.5], True),
        # a restart after a +300 s advance: back to where it began
        ([100.0, 400.0], [100.0, 100.0, 100.0], True),
    ],
)
def test_a_genuine_tick_after_a_push_ahead_is_not_called_a_restart(
    accepted: list[float], refused: list[float], restart: bool
) -> None:
    """Issue 28, item 5, as CI saw it: a follower took one forged tick, then refused the
    simulator's genuine ticks; a restart lands no later than where the last accepted tick began
    to gain, so a tick inside that gain (or undoing a gain no request makes) names the push."""
    alarm = _alarm_after(accepted, refused)
    assert ("as after a simulator restart" in alarm) == restart, alarm
    assert ("pushed this follower ahead" in alarm) == (not restart), alarm


def test_the_alarm_is_an_error_in_the_log_with_the_cause(caplog: pytest.LogCaptureFixture) -> None:
    wall = iter(np.arange(0.0, 10.0, 0.02))
    clock = MissionClock(ClockLimits(alarm_after=3), wall=lambda: float(next(wall)))
    with caplog.at_level(logging.WARNING, logger="clock"):
        for i in range(10):
            clock.tick(13_086.0 + 899.0 * i)
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    assert any(r.getMessage().startswith("clock alarm: 3 ticks in a row refused (") for r in errors)
    assert all("restart" not in r.getMessage() for r in errors)
    assert clock.alarm is not None and "rate bound" in clock.alarm
    assert clock.now <= 13_086.0 + ClockLimits().burst_s + 0.2 * ClockLimits().max_rate


def test_a_heartbeat_s_alarm_reaches_health_json_once(tmp_path) -> None:
    """The health channel: the alarm rides on the service's heartbeat (`Heartbeat.alarm`); the
    launcher logs a new one as an error and keeps it for health.json."""
    from deploy.launcher import ServiceSpec, Supervisor

    sup = Supervisor(tmp_path, echo=False)
    sup.add(ServiceSpec(name="executive", module="services.executive"), ["true"])
    text = "clock alarm: 3 ticks in a row refused (rate 3); ..."
    for alarm in ("", text, text):
        sup.heard("executive", alarm)
    health = sup.health()
    assert health["services"]["executive"]["alarm"] == text
    assert [e["alarm"] for e in health["events"] if e["event"] == "alarm"] == [text]
