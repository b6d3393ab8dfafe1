"""Thread -> event-loop hand-off for zenoh's callbacks (no zenoh here).

zenoh-python calls back on its own threads, which must not block and must not call zenoh; an
`Inbox` lets them append and wakes the loop once per batch (one hand-off per message capped
at ~22k msg/s on these machines, batching reached ~205k msg/s: common/bus.py).
"""

from __future__ import annotations

import asyncio
import collections
from collections.abc import AsyncIterator
from typing import Any


class Inbox:
    """Thread -> loop hand-off: zenoh threads append, the loop drains in batches."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._items: collections.deque[Any] = collections.deque()
        self._event = asyncio.Event()
        self._armed = False
        self.closed = False

    def put(self, item: Any) -> None:  # zenoh thread
        self._items.append(item)
        if not self._armed:
            self._armed = True
            try:
                self._loop.call_soon_threadsafe(self._event.set)
            except RuntimeError:  # loop already closed during shutdown
                pass

    def close(self) -> None:
        self.closed = True
        self._event.set()

    async def batches(self) -> AsyncIterator[collections.deque[Any]]:
        while not self.closed:
            if self._items:
                yield self._items
                continue
            self._armed = False
            if self._items:
                continue
            await self._event.wait()
            self._event.clear()
