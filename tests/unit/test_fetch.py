"""The retrying fetch (common.fetch): waits, bounds, what passes through, what the log says.

The request is `tests.support.flaky.FlakyRequest` and time a `FakeClock` whose sleeps only move
it, so no test waits.
"""

from __future__ import annotations

import logging

import pytest

from common.fetch import FetchGaveUp, fetch_retrying, retry_delay
from tests.support.flaky import FakeClock, FlakyRequest

LOG = logging.getLogger("test_fetch")


class Refused(ValueError):
    """A failure that can never go away (a ValueError, like the retried ones)."""


async def _fetch(request: FlakyRequest, clock: FakeClock, **kwargs):
    options = dict(
        what="the DEM",
        log=LOG,
        retry_on=(ConnectionError, ValueError),
        first_delay_s=1.0,
        backoff=2.0,
        max_delay_s=5.0,
        clock=clock,
        sleep=clock.sleep,
    )
    options.update(kwargs)
    return await fetch_retrying(request, **options)


def test_the_delay_grows_by_the_backoff_up_to_its_cap():
    assert [retry_delay(n, 1.0, 2.0, 5.0) for n in range(1, 6)] == [1.0, 2.0, 4.0, 5.0, 5.0]
    assert [retry_delay(n, 0.5, 1.0, 0.5) for n in range(1, 4)] == [0.5, 0.5, 0.5]  # constant


async def test_an_answer_at_once_takes_one_attempt_and_no_wait():
    clock = FakeClock()
    got = await _fetch(FlakyRequest([], value=42, clock=clock), clock)
    assert (got.value, got.attempts, got.elapsed_s) == (42, 1, 0.0)
    assert clock.sleeps == []


async def test_failures_are_retried_with_growing_waits_until_the_answer():
    clock = FakeClock()
    failures = [ConnectionError("no responder")] * 3 + [ValueError("bad heights")] * 2
    request = FlakyRequest(failures, value="dem", clock=clock, attempt_s=0.25)
    got = await _fetch(request, clock)
    assert got.value == "dem" and got.attempts == 6 == request.calls
    assert clock.sleeps == [1.0, 2.0, 4.0, 5.0, 5.0]
    assert got.elapsed_s == pytest.approx(sum(clock.sleeps) + 6 * 0.25)


async def test_it_gives_up_after_max_attempts_from_the_last_failure():
    clock = FakeClock()
    last = ConnectionError("still nobody")
    request = FlakyRequest([ConnectionError("nobody")] * 3 + [last], clock=clock)
    with pytest.raises(FetchGaveUp) as info:
        await _fetch(request, clock, max_attempts=4)
    assert info.value.attempts == 4 == request.calls
    assert info.value.__cause__ is last
    assert len(clock.sleeps) == 3  # no wait after the last attempt


async def test_it_gives_up_rather_than_wait_past_its_deadline():
    clock = FakeClock()
    request = FlakyRequest([ConnectionError("nobody")] * 100, clock=clock, attempt_s=0.5)
    with pytest.raises(FetchGaveUp) as info:
        await _fetch(request, clock, deadline_s=10.0)
    assert info.value.elapsed_s <= 10.0
    assert clock.now - 100.0 <= 10.0  # never slept past the deadline
    assert info.value.attempts == request.calls >= 3


async def test_fatal_and_unlisted_failures_propagate_at_once():
    clock = FakeClock()
    refused = Refused("a DEM of another workspace")
    with pytest.raises(Refused):
        await _fetch(FlakyRequest([refused], clock=clock), clock, fatal=(Refused,))
    with pytest.raises(KeyError):
        await _fetch(FlakyRequest([KeyError("bug")], clock=clock), clock)
    assert clock.sleeps == []


async def test_the_log_names_the_first_failure_every_tenth_and_the_answer(caplog):
    clock = FakeClock()
    failures = [ConnectionError(f"no responder {k}") for k in range(1, 13)]
    with caplog.at_level(logging.INFO, logger="test_fetch"):
        await _fetch(FlakyRequest(failures, clock=clock), clock, log_every=10)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3
    assert lines[0].startswith("waiting for the DEM (attempt 1,") and "no responder 1" in lines[0]
    assert "attempt 10," in lines[1] and "next in 5.0 s" in lines[1]
    assert lines[2].startswith("the DEM came after 13 attempts")


async def test_bad_settings_are_refused():
    clock = FakeClock()
    for bad in ({"first_delay_s": 0.0}, {"backoff": 0.5}, {"max_delay_s": 0.5}):
        with pytest.raises(ValueError, match="first_delay_s"):
            await _fetch(FlakyRequest([], clock=clock), clock, **bad)
