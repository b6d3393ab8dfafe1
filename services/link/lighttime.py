"""The Earth-Mars link as pure logic: a queue that releases messages one light time later.

Radio takes 5-20 min one way between Earth and Mars (one-way light time, OWLT); the default
here is 12 min. Time is MISSION time [s] throughout (the simulator's clock), so a 12-minute
delay costs no wall time when the simulation runs faster than real time.

Blackouts (e.g. solar conjunction, no relay orbiter in view) are windows ``[start_s, end_s)``
of mission time during which nothing can be transmitted. They apply at the sender: a message
sent inside a window is either

- ``"hold"`` (default): kept by the sender and transmitted when the window ends (store and
  forward, as the Deep Space Network and the relay orbiters do), arriving one light time after
  the window's end; or
- ``"drop"``: lost.

Delivery is never before mission start: a message sent before t = 0 (e.g. the science prior
uplinked one light time ahead of the mission) arrives at ``max(0, t_sent + light_time)``.
Messages are released in order of arrival time; equal arrival times keep their push order.

No bus, no asyncio: `services.link.service.LinkService` (run by ``python -m
services.link``) is the service shell around this.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from common.workspace import WORKSPACE

BlackoutPolicy = Literal["hold", "drop"]


class LinkError(ValueError):
    """Invalid link parameters (negative light time, inverted blackout window)."""


def merge_windows(windows: Iterable[Sequence[float]]) -> list[tuple[float, float]]:
    """Sort blackout windows and merge overlapping or touching ones.

    :param windows: ``(start_s, end_s)`` pairs of mission time [s], ``start_s < end_s``
    :return: disjoint, sorted ``(start_s, end_s)`` windows [s]
    """
    clean: list[tuple[float, float]] = []
    for w in windows:
        if len(w) != 2:
            raise LinkError(f"blackout window {w!r} is not [start_s, end_s]")
        a, b = float(w[0]), float(w[1])
        if not a < b:
            raise LinkError(f"blackout window [{a}, {b}] must have start_s < end_s")
        clean.append((a, b))
    clean.sort()
    merged: list[tuple[float, float]] = []
    for a, b in clean:
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


@dataclass(order=True)
class Delivery:
    """One message in flight. Ordered by arrival time, then by push order."""

    deliver_s: float
    seq: int
    sent_s: float = field(compare=False)
    key: str = field(compare=False)
    payload: Any = field(compare=False)


class LightTimeQueue:
    """Messages in flight on one link, released as mission time passes their arrival.

    :param light_time_s: one-way light time [s] (>= 0)
    :param blackouts: windows ``(start_s, end_s)`` of mission time [s] with no transmission
    :param policy: what happens to a message sent in a blackout: ``"hold"`` or ``"drop"``
    :param max_in_flight: bound on queued messages; pushing beyond it raises `LinkError`
    """

    def __init__(
        self,
        light_time_s: float = WORKSPACE.light_time_s,
        blackouts: Iterable[Sequence[float]] = (),
        policy: BlackoutPolicy = "hold",
        max_in_flight: int = 100_000,
    ) -> None:
        if light_time_s < 0.0:
            raise LinkError(f"light_time_s = {light_time_s} must be >= 0")
        if policy not in ("hold", "drop"):
            raise LinkError(f"unknown blackout policy {policy!r}")
        self.light_time_s = float(light_time_s)
        self.blackouts = merge_windows(blackouts)
        self.policy: BlackoutPolicy = policy
        self.max_in_flight = max_in_flight
        self._heap: list[Delivery] = []
        self._seq = itertools.count()
        self.pushed = 0
        self.delivered = 0
        self.dropped = 0

    def blackout_at(self, t_s: float) -> tuple[float, float] | None:
        """The blackout window containing mission time ``t_s`` [s], if any."""
        for a, b in self.blackouts:
            if a <= t_s < b:
                return a, b
            if a > t_s:
                break
        return None

    def delivery_time(self, t_sent: float) -> float | None:
        """Arrival time [s] of a message sent at ``t_sent`` [s]; None if a blackout drops it."""
        window = self.blackout_at(t_sent)
        t_tx = t_sent
        if window is not None:
            if self.policy == "drop":
                return None
            t_tx = window[1]  # windows are merged: the end is outside every window
        return max(0.0, t_tx + self.light_time_s)

    def push(self, t_sent: float, key: str, payload: Any) -> float | None:
        """Queue a message sent at mission time ``t_sent`` [s] for ``key``.

        :return: its arrival time [s], or None when a blackout dropped it
        """
        deliver = self.delivery_time(t_sent)
        self.pushed += 1
        if deliver is None:
            self.dropped += 1
            return None
        if len(self._heap) >= self.max_in_flight:
            self.dropped += 1
            raise LinkError(f"more than {self.max_in_flight} messages in flight")
        heapq.heappush(self._heap, Delivery(deliver, next(self._seq), t_sent, key, payload))
        return deliver

    def due(self, now_s: float) -> list[Delivery]:
        """Pop every message that has arrived by mission time ``now_s`` [s], in arrival order."""
        out: list[Delivery] = []
        while self._heap and self._heap[0].deliver_s <= now_s:
            out.append(heapq.heappop(self._heap))
        self.delivered += len(out)
        return out

    def next_due(self) -> float | None:
        """Arrival time [s] of the next message in flight, or None if the link is idle."""
        return self._heap[0].deliver_s if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)
