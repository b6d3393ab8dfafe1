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
import logging

from common.bus import Bus, Subscription
from common.keys import RoverKeys
from common.messages import ClockTick

log = logging.getLogger("clock")

#: Largest jump of mission time between two ticks a follower accepts [s]: longer than any
#: single request advances the simulation (a drive budget or an `advance` is at most 600 s).
MAX_JUMP_S = 900.0


class MissionClock:
    """Latest known mission time [s]; monotone.

    Ticks are checked (defence in depth behind the access rules, which already let only the
    simulator bridge publish them): a tick that goes backwards, or jumps ahead by more than
    ``max_jump_s`` since the last accepted one, is refused and logged. A backward tick is
    expected after the simulator bridge restarts: it restores its last checkpoint, which can
    be behind ticks published during the request it died in, and redoes that request (a
    warning); a jump ahead is not (an error). The first tick a follower hears is taken as it
    is (a service that joins mid-mission).
    """

    def __init__(self, max_jump_s: float = MAX_JUMP_S) -> None:
        self._now = 0.0
        self._changed = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self.ticks = 0
        self.max_jump_s = max_jump_s
        self.refused = 0
        self._heard_tick = False

    @property
    def now(self) -> float:
        return self._now

    def observe(self, mission_time_s: float) -> None:
        if mission_time_s > self._now:
            self._now = mission_time_s
            self.ticks += 1
            self._changed.set()
            self._changed = asyncio.Event()

    def tick(self, mission_time_s: float) -> bool:
        """A clock tick from the simulator bridge; False (and a log line) if refused."""
        t = mission_time_s
        if self._heard_tick and (t < self._now - 1e-9 or t - self._now > self.max_jump_s):
            self.refused += 1
            if self.refused <= 5 or self.refused % 100 == 0:  # bounded log volume
                if t < self._now:  # expected once after the simulator restarts (see above)
                    log.warning(
                        "refused clock tick %.3f s: goes backwards from %.3f s (%d refused; a "
                        "simulator restarted from its last checkpoint redoes the request it "
                        "died in, and its clock catches up)",
                        t,
                        self._now,
                        self.refused,
                    )
                else:
                    log.error(
                        "refused clock tick %.3f s: jumps ahead from %.3f s (bound %.0f s; "
                        "%d refused)",
                        t,
                        self._now,
                        self.max_jump_s,
                        self.refused,
                    )
            return False
        self._heard_tick = True
        self.observe(t)
        return True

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
                self.tick(tick.mission_time_s)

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
