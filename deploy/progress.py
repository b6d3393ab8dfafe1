"""The mission's progress in the terminal, for ``deploy/up.py``.

On a terminal: one live status view (rich) instead of the services' interleaved logs: mission
time and the length asked for, the executive's phase and coarse step, images, detections,
distance driven, replans, an ETA in wall time, each service's health (its liveliness token,
with a legend, and its restarts and watchdog kills), the recording's size and the live
view's address; at the end the outcome (complete, or aborted and why) and the rocks found
(the paper's 5 m rule and the strict one) from report.json. A service whose token goes after
the mission's end is finished, not down: the evaluator leaves once report.json is written
(issue 30: a red ○ after a normal finish read as a failure). Elsewhere (a pipe, a file, a CI
log): one plain line per mission minute (up.py adds the report's at the end). The services'
logs are in ``<out>/logs/`` either way (``up.py --logs`` streams them as well).

`Progress` is the pure state (fed by clock ticks, status messages and liveliness changes);
`follow` is the async shell that feeds it from the bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from common.bus import Bus
from common.keys import RoverKeys, service_from_alive_key
from common.messages import END_OF_MISSION, ClockTick, MissionDone, MissionStatus

#: The services column's symbols: (symbol, style, meaning), in the legend's order.
STATES = {
    "up": ("●", "green", "up"),
    "finished": ("✓", "green", "finished"),
    "down": ("○", "red", "down"),
    "waiting": ("◌", "yellow", "not up yet"),
}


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
    seen: set[str] = field(default_factory=set)  # services whose token was ever up
    lost: set[str] = field(default_factory=set)  # ... gone while the mission ran, not back
    done: MissionDone | None = None  # the executive's last word
    report: dict[str, Any] | None = None  # report.json, once the evaluator wrote it
    health: dict[str, Any] | None = None  # the launcher's record (restarts, watchdog kills)
    recording_bytes: int | None = None  # size of the recording so far [bytes]
    live_url: str | None = None  # the Foxglove live view's address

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
        if up:
            self.seen.add(service)
            self.lost.discard(service)
        elif not self._over():
            self.lost.add(service)

    def _over(self) -> bool:
        return self.done is not None or self.report is not None

    def on_done(self, done: MissionDone) -> None:
        self.done = done

    def state(self, service: str) -> str:
        """``up``, ``finished`` (gone after the mission's end), ``down`` (gone during it) or
        ``waiting`` (never up yet)."""
        if service in self.alive:
            return "up"
        if service not in self.seen:
            return "waiting"
        return "down" if service in self.lost or not self._over() else "finished"

    def outcome(self) -> tuple[str, str] | None:
        """``(text, style)`` of how the mission ended (report.json's word when there is one),
        None while it runs."""
        text = None
        if self.report is not None and self.report.get("outcome"):
            text = str(self.report["outcome"])
        elif self.done is not None:
            text = "ran its length" if self.done.reason == END_OF_MISSION else (
                f"aborted: {self.done.reason}")
        if text is None:
            return None
        if text.startswith(("aborted", "not scored")):
            return text, "bold red"
        return f"complete ({text})", "bold green"

    def rocks(self) -> str | None:
        """The rocks found, by the paper's 5 m rule and the strict one, from the report."""
        r = self.report
        if r is None or r.get("rocks_total") is None:
            return None
        text = f"{r.get('rocks_found')}/{r['rocks_total']} within {r.get('found_radius_m', 5):g} m"
        if r.get("rocks_found_strict") is not None:
            text += (f", {r['rocks_found_strict']} strict (of its class within "
                     f"{r.get('strict_radius_m', 1):g} m, one-to-one)")
        return text

    def final_line(self) -> str | None:
        """One line of the end: outcome and rocks (None while the mission runs)."""
        outcome = self.outcome()
        if outcome is None:
            return None
        rocks = self.rocks()
        return f"[mission] {outcome[0]}" + (f"; rocks found {rocks}" if rocks else "")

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
        outcome = self.outcome()
        table.add_row("outcome", Text("running") if outcome is None else Text(*outcome))
        rocks = self.rocks()
        if rocks is not None:
            table.add_row("rocks found", rocks)
        elif outcome is not None:
            table.add_row("rocks found", Text("scored by the evaluator: report.json", "dim"))
        health = Text()
        services = (self.health or {}).get("services", {})
        for name in self.services:
            symbol, style, _meaning = STATES[self.state(name)]
            health.append(f"{symbol} {name}", style=style)
            record = services.get(name, {})
            marks = [f"{n} {word}" for n, word in ((record.get("restarts", 0), "restarts"),
                     (record.get("watchdog_kills", 0), "watchdog kills")) if n]
            if record.get("failed_for_good"):
                marks.append("failed for good")
            if record.get("alarm"):
                marks.append("alarm: see the log")
            health.append(f" ({', '.join(marks)})" if marks else "", style="yellow")
            health.append("  ")
        table.add_row("services", health)
        legend = Text()
        for symbol, style, meaning in STATES.values():
            legend.append(f"{symbol} {meaning}   ", style=style)
        table.add_row("", legend)
        if self.recording_bytes is not None:
            table.add_row("recording", f"{self.recording_bytes / 1e6:.1f} MB")
        if self.live_url is not None:
            table.add_row("live view", self.live_url)
        return Group(Text(f"BL-ETO {s.method if s else ''} mission", style="bold"), table)

    def poll(self, report: Path | None, recording: Path | None,
             health: Callable[[], dict[str, Any]] | None) -> None:
        """Read what the files and the launcher say now (cheap: a stat, a small JSON)."""
        if recording is not None and recording.exists():
            self.recording_bytes = recording.stat().st_size
        if report is not None and self.report is None and report.exists():
            with contextlib.suppress(OSError, ValueError):
                self.report = json.loads(report.read_text())
        if health is not None:
            self.health = health()


async def follow(
    bus: Bus,
    keys: RoverKeys,
    minutes: float,
    services: Iterable[str],
    console: Console | None = None,
    clock: Callable[[], float] = time.monotonic,
    out: Path | None = None,
    recording: Path | None = None,
    live_url: str | None = None,
    health: Callable[[], dict[str, Any]] | None = None,
) -> None:
    """Show the mission's progress until cancelled: the live view on a terminal (``console``
    given), else one plain line per mission minute on stdout. ``out`` is the run directory
    (its report.json is read when it comes), ``recording`` the MCAP file, ``live_url`` the
    live view's address and ``health`` the launcher's record of its processes."""
    progress = Progress(minutes, tuple(services), live_url=live_url)
    report = None if out is None else out / "report.json"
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

    async def tokens() -> None:
        async for key, up in bus.watch_alive(keys.alive_all):
            progress.liveliness(service_from_alive_key(key), up)
            changed.set()

    async def done() -> None:
        async for _key, last in bus.subscribe(keys.mission_done, MissionDone):
            progress.on_done(last)
            changed.set()

    tasks = [asyncio.ensure_future(statuses()), asyncio.ensure_future(done())]
    if console is not None:
        tasks += [asyncio.ensure_future(ticks()), asyncio.ensure_future(tokens())]
    try:
        if console is None:  # up.py prints the report's summary line at the end
            await asyncio.gather(*tasks)
            return
        with Live(progress.render(clock()), console=console, refresh_per_second=4) as live:
            try:
                while True:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(changed.wait(), 1.0)
                    changed.clear()
                    progress.poll(report, recording, health)
                    live.update(progress.render(clock()))
            except asyncio.CancelledError:  # the mission is over: the view as it ended
                progress.poll(report, recording, health)
                live.update(progress.render(clock()), refresh=True)
                raise
    finally:
        for task in tasks:
            task.cancel()


def terminal() -> Console | None:
    """A console for the live view when stdout is a terminal, else None."""
    return Console() if sys.stdout.isatty() else None
