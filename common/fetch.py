"""A request retried until it answers: patient backoff, bounded by attempts or a deadline.

A service that needs something from a peer at start-up (the DEM from the simulator bridge)
cannot know when the peer comes up, so it asks again: the n-th wait is
``min(first_delay_s * backoff**(n - 1), max_delay_s)``, until an answer, ``max_attempts``
failures or ``deadline_s`` of wall time (None: no bound). An operator reading the log sees the
first failure, then every ``log_every``-th with the attempt count, the time spent, the next wait
and the error; the answer with the attempts it took; or, on giving up, why (`FetchGaveUp`).

No bus and no zenoh here: the request is any coroutine function, and the errors worth a retry
are the caller's (`BusError` and a malformed reply for a bus call).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from pydantic import BaseModel, Field

T = TypeVar("T")


class DemRetryConfig(BaseModel):
    """How a service that waits for the simulator's DEM (map server, perception) asks again:
    one set of fields for both, mixed into their configs."""

    dem_retry_s: float = Field(
        1.0, gt=0.0, description="DEM request timeout and first wait before a retry [s]"
    )
    dem_retry_max_s: float = Field(
        1.0,
        gt=0.0,
        description="longest wait between DEM requests (the backoff's cap) [s]; as "
        "dem_retry_s by default: a DEM that comes later than the simulator widens the start "
        "where requests that need it are answered unavailable",
    )

    @property
    def dem_retry_cap_s(self) -> float:
        """The backoff's cap as `fetch_retrying` takes it: never below the first wait [s]."""
        return max(self.dem_retry_max_s, self.dem_retry_s)


class FetchGaveUp(RuntimeError):
    """The request failed ``attempts`` times or for longer than its deadline; ``__cause__``
    is the last failure."""

    def __init__(self, what: str, attempts: int, elapsed_s: float, last: BaseException) -> None:
        super().__init__(f"gave up on {what} after {attempts} attempts, {elapsed_s:.1f} s: {last}")
        self.what, self.attempts, self.elapsed_s = what, attempts, elapsed_s


@dataclass(frozen=True)
class Fetched(Generic[T]):
    """An answer, with the attempts it took (1: the first) and the wall time [s] since the
    first."""

    value: T
    attempts: int
    elapsed_s: float


def retry_delay(attempt: int, first_delay_s: float, backoff: float, max_delay_s: float) -> float:
    """The wait [s] after failed attempt ``attempt`` (1-based): first_delay_s x backoff^(n-1),
    at most ``max_delay_s``."""
    return min(first_delay_s * backoff ** (attempt - 1), max_delay_s)


async def fetch_retrying(
    request: Callable[[], Awaitable[T]],
    *,
    what: str,
    log: logging.Logger,
    retry_on: tuple[type[BaseException], ...],
    fatal: tuple[type[BaseException], ...] = (),
    first_delay_s: float = 1.0,
    backoff: float = 1.5,
    max_delay_s: float = 5.0,
    max_attempts: int | None = None,
    deadline_s: float | None = None,
    log_every: int = 10,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], Awaitable[object]] = asyncio.sleep,
) -> Fetched[T]:
    """``await request()`` until it returns, waiting `retry_delay` after each failure.

    Args:
        request: one attempt (it carries its own timeout).
        what: what is fetched, for the log ("the DEM from the simulator bridge").
        log: the caller's logger.
        retry_on: failures worth another attempt; anything else propagates at once.
        fatal: failures that end the fetch at once even when they are also in ``retry_on``
            (a reply that can never be right, e.g. of another workspace); propagated as is.
        first_delay_s, backoff, max_delay_s: the waits [s], growth factor [-] and cap [s].
        max_attempts, deadline_s: give up after this many failed attempts, or when the next
            wait would end past this much wall time [s] since the first attempt (None: never).
        log_every: log the 1st failure and every ``log_every``-th after it.
        clock, sleep: wall clock [s] and waiting (tests pass fakes).

    Raises:
        FetchGaveUp: the bound was reached (from the last failure).
    """
    if first_delay_s <= 0.0 or backoff < 1.0 or max_delay_s < first_delay_s:
        raise ValueError("need first_delay_s > 0, backoff >= 1 and max_delay_s >= first_delay_s")
    t0 = clock()
    attempts = 0
    while True:
        attempts += 1
        try:
            value = await request()
        except fatal:
            raise
        except retry_on as exc:
            elapsed = clock() - t0
            delay = retry_delay(attempts, first_delay_s, backoff, max_delay_s)
            out_of_attempts = max_attempts is not None and attempts >= max_attempts
            out_of_time = deadline_s is not None and elapsed + delay > deadline_s
            if out_of_attempts or out_of_time:
                gave_up = FetchGaveUp(what, attempts, elapsed, exc)
                log.error("%s", gave_up)
                raise gave_up from exc
            if attempts == 1 or attempts % log_every == 0:
                log.warning(
                    "waiting for %s (attempt %d, %.1f s so far, next in %.1f s): %s",
                    what,
                    attempts,
                    elapsed,
                    delay,
                    exc,
                )
            await sleep(delay)
            continue
        elapsed = clock() - t0
        if attempts > 1:
            log.info("%s came after %d attempts, %.1f s", what, attempts, elapsed)
        return Fetched(value, attempts, elapsed)
