"""The mission's progress in the terminal, for ``deploy/up.py``.

On a terminal: one live status view (rich) instead of the services' interleaved logs: mission
time and the length asked for, the executive's phase and coarse step, images, detections,
distance driven, replans, each service's health (its liveliness token) and an ETA in wall
time. Elsewhere (a pipe, a file, a CI log): one plain line per mission minute. The services'
logs are in ``<out>/logs/`` either way (``up.py --logs`` streams them as well).

`Progress` is the pure state (fed by clock ticks, status messages and liveliness changes);
`follow` is the async shell that feeds it from the bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from common.bus import Bus
from common.keys import RoverKeys, service_from_alive_key
from common.messages import ClockTick, MissionStatus


@dataclass
class Progress:
    """What the status view shows. Times: mission [s] and wall (``time.monotonic``) [s]."""

    minutes: float
    services: tuple[str, ...]
    mission_s: float = 0.0
    status: MissionStatus | None = None
    alive: set[str] = field(default_factory=set)
    started_wall: float | None = None  # wall time of the first tick past t = 0 ...
    started_mission_s: float = 0.0  # ... and its mission time: the pace is measured from there

    @property
    def end_s(self) -> float:
        return 60.0 * self.minutes

    def tick(self, mission_s: float, wall: float) -> None:
        """A clock tick: mission time ``mission_s`` heard at wall time ``wall``."""
        if self.started_wall is None and mission_s > 0.0:
            self.started_wall, self.started_mission_s = wall, mission_s
        self.mission_s = max(self.mission_s, mission_s)

    def on_status(self, status: MissionStatus, wall: float) -> None:
        self.status = status
        self.tick(status.time_s, wall)

    def liveliness(self, service: str, up: bool) -> None:
        (self.alive.add if up else self.alive.discard)(service)

    def eta_s(self, wall: float) -> float | None:
        """Wall seconds until the mission's end at the pace so far (mission seconds per wall
        second since the first tick past t = 0); None before there is a pace."""
        if self.started_wall is None or wall <= self.started_wall:
            return None
        rate = (self.mission_s - self.started_mission_s) / (wall - self.started_wall)
        if rate <= 0.0:
            return None
        return max(0.0, self.end_s - self.mission_s) / rate

    def line(self) -> str:
        """The plain progress line (no terminal)."""
        head = f"[mission] {self.mission_s / 60:5.1f}/{self.minutes:.0f} min"
        return f"{head}  {self.status.summary()}" if self.status is not None else head

    def render(self, wall: float) -> Group:
        """The live view."""
        s = self.status
        eta = self.eta_s(wall)
        table = Table.grid(padding=(0, 2))
        table.add_column(style="bold")
        table.add_column()
        done = min(1.0, self.mission_s / self.end_s) if self.end_s > 0 else 1.0
        clock = Table.grid(padding=(0, 1))
        clock.add_row(
            Text(f"{self.mission_s / 60:6.1f} / {self.minutes:.0f} min"),
            ProgressBar(total=1.0, completed=done, width=30),
            Text(f"{100 * done:3.0f} %"),
        )
        table.add_row("mission time", clock)
        table.add_row("ETA", "—" if eta is None else f"{eta:5.0f} s wall")
        if s is not None:
            table.add_row("phase", f"{s.phase}, coarse step {s.coarse_step}")
            table.add_row("images", str(s.images))
            table.add_row("detections", str(s.detections))
            table.add_row("driven", f"{s.odometer_m:.1f} m")
            table.add_row("replans", f"coarse {s.coarse_replans}, fine {s.fine_replans}")
        health = Text()
        for name in self.services:
            up = name in self.alive
            health.append(f"{'●' if up else '○'} {name}  ", style="green" if up else "red")
        table.add_row("services", health)
        return Group(Text(f"BL-ETO {s.method if s else ''} mission", style="bold"), table)


async def follow(
    bus: Bus,
    keys: RoverKeys,
    minutes: float,
    services: Iterable[str],
    console: Console | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> None:
    """Show the mission's progress until cancelled: the live view on a terminal (``console``
    given), else one plain line per mission minute on stdout."""
    progress = Progress(minutes, tuple(services))
    changed = asyncio.Event()

    async def ticks() -> None:
        async for _key, tick in bus.subscribe(keys.clock, ClockTick):
            progress.tick(tick.mission_time_s, clock())
            changed.set()

    async def statuses() -> None:
        last_minute = -1
        async for _key, status in bus.subscribe(keys.mission_status, MissionStatus):
            progress.on_status(status, clock())
            changed.set()
            minute = int(status.time_s // 60)
            if console is None and minute != last_minute:
                last_minute = minute
                print(progress.line(), flush=True)

    async def health() -> None:
        async for key, up in bus.watch_alive(keys.alive_all):
            progress.liveliness(service_from_alive_key(key), up)
            changed.set()

    tasks = [asyncio.ensure_future(statuses())]
    if console is not None:
        tasks += [asyncio.ensure_future(ticks()), asyncio.ensure_future(health())]
    try:
        if console is None:
            await asyncio.gather(*tasks)
            return
        with Live(progress.render(clock()), console=console, refresh_per_second=4) as live:
            while True:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(changed.wait(), 1.0)
                changed.clear()
                live.update(progress.render(clock()))
    finally:
        for task in tasks:
            task.cancel()


def terminal() -> Console | None:
    """A console for the live view when stdout is a terminal, else None."""
    return Console() if sys.stdout.isatty() else None
