"""A request that fails a scripted number of times before it answers, and a fake clock whose
sleeps only move it: for retry logic (`common.fetch`) without a bus and without waiting."""

from __future__ import annotations

from collections.abc import Iterable


class FakeClock:
    """Wall time [s] that moves only when something sleeps on it; records every sleep."""

    def __init__(self, start: float = 100.0) -> None:
        self.now = start
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    async def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


class FlakyRequest:
    """An async request: raises the scripted failures in turn (each attempt also takes
    ``attempt_s`` on ``clock``, as a request that times out does), then returns ``value``."""

    def __init__(
        self,
        failures: Iterable[BaseException],
        value: object = "answer",
        clock: FakeClock | None = None,
        attempt_s: float = 0.0,
    ) -> None:
        self.failures = list(failures)
        self.value = value
        self.clock = clock
        self.attempt_s = attempt_s
        self.calls = 0

    async def __call__(self) -> object:
        self.calls += 1
        if self.clock is not None:
            self.clock.now += self.attempt_s
        if self.failures:
            raise self.failures.pop(0)
        return self.value
