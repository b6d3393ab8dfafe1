"""Mission clock: simulated time owned by the simulator bridge.

The simulator bridge is the only source of mission time; it publishes `ClockTick` on the clock
key whenever time advances. Every other service reads mission time from a `MissionClock` and
never uses wall time for mission logic, so a 90-minute mission runs as fast as the computers
allow and the same seed gives the same mission. Replies that carry a mission time stamp (drive,
capture, advance) also feed the clock through `observe`, so a caller never sees time go back.
"""

from __future__ import annotations

import asyncio
import contextlib

from common.bus import Bus, Subscription
from common.keys import RoverKeys
from common.messages import ClockTick


class MissionClock:
    """Latest known mission time [s]; monotone."""

    def __init__(self) -> None:
        self._now = 0.0
        self._changed = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self.ticks = 0

    @property
    def now(self) -> float:
        return self._now

    def observe(self, mission_time_s: float) -> None:
        if mission_time_s > self._now:
            self._now = mission_time_s
            self.ticks += 1
            self._changed.set()
            self._changed = asyncio.Event()

    async def wait_until(self, mission_time_s: float) -> float:
        """Return once mission time reaches ``mission_time_s``."""
        while self._now < mission_time_s:
            await self._changed.wait()
        return self._now

    def follow(self, ticks: Subscription[ClockTick]) -> None:
        """Track the simulator bridge's clock ticks (a subscription declared now, before any
        liveliness token) in the background."""

        async def _run() -> None:
            async for _key, tick in ticks:
                self.observe(tick.mission_time_s)

        self._task = asyncio.ensure_future(_run())

    async def aclose(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task


class ClockSource:
    """Publishes mission time: the simulator bridge's role, usable alone in tests."""

    def __init__(self, bus: Bus, keys: RoverKeys, start_s: float = 0.0) -> None:
        self._bus = bus
        self._key = keys.clock
        self.now = start_s

    def set(self, mission_time_s: float) -> None:
        self.now = max(self.now, mission_time_s)
        self._bus.publish(self._key, ClockTick(mission_time_s=self.now))

    def advance(self, seconds: float) -> float:
        self.set(self.now + seconds)
        return self.now
