"""Who holds a role, from liveliness: `LivelinessWatch` and `ClaimBook` (issue 28, item 4).

Each service session declares a claim token ``alive/<role>/<zid>``
(`common.security.claim_key`); a caller's `ClaimBook` follows the claims on a role and trusts
one session per role, so `common.bus.Bus.request` takes replies from that session only and
alarms on a second one. The bus makes these (`Bus.claims`, `Bus.watch_alive`); they use its
session, loop and task set.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from typing import TYPE_CHECKING

import zenoh

from common.inbox import Inbox

if TYPE_CHECKING:
    from common.bus import Bus


class LivelinessWatch(AsyncIterator[tuple[str, bool]]):
    def __init__(self, bus: Bus, pattern: str) -> None:
        assert bus.loop is not None and bus.session is not None, "the bus is not open"
        self._inbox = Inbox(bus.loop)
        self._sub = bus.session.liveliness().declare_subscriber(
            pattern,
            lambda s: self._inbox.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        self._gen = self._iterate()
        bus._closables.append(self)

    async def _iterate(self) -> AsyncIterator[tuple[str, bool]]:
        async for batch in self._inbox.batches():
            while batch:
                yield batch.popleft()

    def __aiter__(self) -> LivelinessWatch:
        return self

    async def __anext__(self) -> tuple[str, bool]:
        return await self._gen.__anext__()

    def close(self) -> None:
        if not self._inbox.closed:
            self._inbox.close()
            with contextlib.suppress(Exception):
                self._sub.undeclare()


#: A claim book's first look waits until its subscription's history has been quiet this long
#: [s], at most `CLAIM_HISTORY_MAX_S` [s].
CLAIM_HISTORY_QUIET_S = 0.3
CLAIM_HISTORY_MAX_S = 2.0


class ClaimBook:
    """The sessions that claim roles (`common.security.claim_key`), from liveliness.

    A caller trusts, per role, one session: the one the launcher vouched for (it started it
    and read its zid from its log), else the only claimant when it first looked, or the one
    that claimed while no trusted claim was left; a session that claims while a trusted
    one holds the role is a rival and is never trusted by this bus. Two untrusted claimants
    at once are trusted by nobody (refused, not guessed).
    """

    def __init__(
        self, bus: Bus, pattern: str, own: str = "", vouched: dict[str, str] | None = None
    ) -> None:
        assert bus.loop is not None and bus.session is not None, "the bus is not open"
        self._bus = bus
        self.pattern = pattern
        self.own = own
        self.vouched = dict(vouched or {})
        self.live: dict[str, dict[str, None]] = {}  # alive key -> claiming zids, in order
        self.trusted: dict[str, str] = {}
        self.rivals: dict[str, set[str]] = {}
        self._on_rival: dict[str, Callable[[str, list[str]], None]] = {}
        self._ready = asyncio.Event()
        self._changed = asyncio.Event()
        self._events = 0  # claims heard by the subscription
        self._looking: asyncio.Future[None] | None = None
        self._inbox = Inbox(bus.loop)
        self._sub = bus.session.liveliness().declare_subscriber(
            pattern,
            lambda s: self._inbox.put((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
            history=True,
        )
        self._task = bus._spawn(self._follow())
        bus._closables.append(self)

    async def ready(self) -> None:
        """Until the present claims are known (a liveliness query, then the subscription's
        history); callers at once share one look and resume in the order they came, so
        requests queued behind the first look are sent in the order they were made."""
        if self._ready.is_set():
            return
        if self._looking is None:
            self._looking = self._bus._spawn(self._look())
        await asyncio.shield(self._looking)

    async def _look(self) -> None:
        try:
            present = await self._bus.alive(self.pattern, timeout=2.0)
        except TimeoutError:
            present = []
        if self._ready.is_set():
            return
        for key in present:
            self._add(key, initial=True)
        # right after a session opens, its liveliness query can miss tokens its subscription's
        # history then delivers (measured: 2 of 16 fresh sessions saw 0 or 1 of 2 claims), so
        # wait until that history is quiet before trusting anyone
        deadline = time.monotonic() + CLAIM_HISTORY_MAX_S
        while time.monotonic() < deadline:
            heard = self._events
            await self.changed(CLAIM_HISTORY_QUIET_S)
            if self._events == heard:
                break
        if not self._ready.is_set():
            for alive in self.live:
                self._settle(alive)
            self._ready.set()

    async def _follow(self) -> None:
        async for batch in self._inbox.batches():
            while batch:
                key, up = batch.popleft()
                self._events += 1
                if up:
                    self._add(key, initial=not self._ready.is_set())
                else:
                    alive, _, zid = key.rpartition("/")
                    self.live.get(alive, {}).pop(zid, None)
                    if self.trusted.get(alive) == zid:
                        del self.trusted[alive]
                if self._ready.is_set():
                    self._settle(key.rpartition("/")[0])
                self._changed.set()
                self._changed = asyncio.Event()

    def _add(self, key: str, initial: bool) -> None:
        alive, _, zid = key.rpartition("/")
        claims = self.live.setdefault(alive, {})
        if zid in claims:
            return
        claims[zid] = None
        held = self.trusted.get(alive)
        if not initial and held is not None and held != zid:
            self.rivals.setdefault(alive, set()).add(zid)
        callback = self._on_rival.get(alive)
        others = self.others(alive)
        if callback is not None and others:
            callback(alive, others)

    def _settle(self, alive: str) -> None:
        """When no trusted claimant is left: trust the session the launcher vouched for if it
        claims, else the one claimant that is no rival."""
        if alive in self.trusted:
            return
        live = self.live.get(alive, {})
        vouched = self.vouched.get(alive.rsplit("/", 1)[-1])
        if vouched is not None and vouched in live:
            self.trusted[alive] = vouched
            return
        fair = [z for z in live if z not in self.rivals.get(alive, set())]
        if len(fair) == 1:
            self.trusted[alive] = fair[0]

    def others(self, alive: str) -> list[str]:
        """Claimants of the role other than this bus's own session."""
        return [z for z in self.live.get(alive, {}) if z != self.own]

    def watch_rivals(self, alive: str, callback: Callable[[str, list[str]], None]) -> None:
        """Call ``callback(alive, others)`` whenever another session claims the role."""
        self._on_rival[alive] = callback

    async def changed(self, timeout: float) -> None:
        """Until the claims change, at most ``timeout`` [s]."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._changed.wait(), max(0.0, timeout))

    async def wait_trusted(self, alive: str, timeout: float) -> str | None:
        """The trusted claimant of the role, waiting up to ``timeout`` [s] for one."""
        deadline = time.monotonic() + timeout
        while alive not in self.trusted and time.monotonic() < deadline:
            await self.changed(deadline - time.monotonic())
        return self.trusted.get(alive)

    def close(self) -> None:
        if not self._inbox.closed:
            self._inbox.close()
            with contextlib.suppress(Exception):
                self._sub.undeclare()
