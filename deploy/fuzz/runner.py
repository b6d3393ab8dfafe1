"""Send the cases to the live services and tally what comes back (`PortStats`).

One task per domain (`deploy.fuzz.targets`): the domains run in parallel, the targets of a
domain one after the other, so the state a probe reads is touched by one target at a time.

Requests: each case is sent as raw bytes with its attachment, as its port's rightful caller,
and its answer is checked against the contract's `verdict`. State: a case the contract may
accept on a mutating port is bracketed by two snapshots (a change is allowed only if it was
answered ``ok``); every other case must change nothing, and is checked in batches of
``batch`` (a batch that changed something is replayed one case at a time to find which).
Published messages: a uplinked prior the contract refuses must not reach Phi_c; the map
server hears a port's messages in order, so a marker (a valid prior that scales a 1 m cell by
1) published after a batch tells when the batch has been handled: the map must then be one
version on, with the marker the only new journal record. Meanwhile the liveliness tokens of
every service are watched: a token that goes is a crash (or a hang longer than the lease).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import time
import zlib
from dataclasses import dataclass
from typing import Any

from common.bus import Bus
from common.codec import DecodeError
from common.keys import RoverKeys
from common.messages import ErrorReply, Message, PriorUpdate, Region, decode, encode
from common.requests import BusError
from deploy.fuzz.deployment import Connection
from deploy.fuzz.payloads import Case, contract_message, request_id, verdict
from deploy.fuzz.probes import Probes, Publications, Snapshot, appended_records, file_digest
from deploy.fuzz.report import CACHED_CODES, REPLY_BROKE, PortStats, Result
from deploy.fuzz.strategies import draw_cases
from deploy.fuzz.tame import WITHHELD, tame
from deploy.fuzz.targets import Target

log = logging.getLogger("fuzz")
_DONE: concurrent.futures.Future[list[Case]] = concurrent.futures.Future()  # taken already


@dataclass
class FuzzConfig:
    per_port: int = 10_000
    seed: int = 0
    timeout_s: float = 30.0
    batch: int = 50


class Fuzzer:
    """Runs every target against a live deployment."""

    def __init__(self, conn: Connection, config: FuzzConfig, targets: list[Target]) -> None:
        self.conn = conn
        self.cfg = config
        self.targets = targets
        self.keys = RoverKeys(conn.rover_id)
        self.stats = {
            t.name: PortStats(t.name, t.kind, t.key, t.role, t.limit, t.services, t.mutating,
                              t.accepts_any)
            for t in targets
        }
        self.buses: dict[str, Bus] = {}
        self.crashes: list[dict[str, Any]] = []
        self.down: set[str] = set()
        self.current: dict[str, str] = {}  # domain -> target running now
        self.publications = Publications()
        self.index = 0  # a running case number (image ids, tamers)
        self.rover_xy = (50.0, 50.0)
        self.markers = 0
        self._ok_images: set[str] = set()  # image ids of classify requests answered ok
        self._own_images: set[str] = set()  # image ids the fuzzer published itself
        self._gen = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="fuzz-gen")
        self._io = concurrent.futures.ThreadPoolExecutor(16, thread_name_prefix="fuzz-io")
        self._ready: dict[str, concurrent.futures.Future[list[Case]]] = {}

    # set-up --------------------------------------------------------------------------------
    def generate(self) -> None:
        """Start drawing the cases of every domain's first target in the background (call it
        early: it overlaps the start-up); each domain asks for its next target's cases when
        it starts one, so at most two targets' cases per domain are held at a time."""
        if self._ready:
            return
        for targets in self._domains().values():
            self._prefetch(targets[0])

    def _domains(self) -> dict[str, list[Target]]:
        out: dict[str, list[Target]] = {}
        for t in self.targets:
            out.setdefault(t.domain, []).append(t)
        return out

    def _prefetch(self, t: Target) -> None:
        if t.name in self._ready:
            return
        n = self.cfg.per_port * (2 if t.key_name in WITHHELD else 1)
        seed = self.cfg.seed * 100_003 + zlib.crc32(t.name.encode())  # per port, stable
        self._ready[t.name] = self._gen.submit(
            draw_cases, t.types, t.limit, n, seed, t.kind == "serve"
        )

    async def run(self) -> None:
        self.generate()
        roles = {t.role for t in self.targets} | {"observer"}
        async with contextlib.AsyncExitStack() as stack:
            for role in sorted(roles):
                self.buses[role] = await stack.enter_async_context(
                    Bus(self.conn.bus_config(role))
                )
            observer = self.buses["observer"]
            self.probes = Probes(observer, self.keys, self.conn.journal)
            background = [
                asyncio.ensure_future(self._watch_alive(observer)),
                asyncio.ensure_future(self.publications.follow(observer, self.keys)),
            ]
            await asyncio.sleep(0.5)  # subscriptions reach the router
            domains = self._domains()
            try:
                await asyncio.gather(*(self._domain(d, ts) for d, ts in domains.items()))
                await asyncio.sleep(1.0)  # late publications and token changes land
                self._check_publications()
            finally:
                for task in background:
                    task.cancel()
                self._gen.shutdown(cancel_futures=True)
        self._io.shutdown()

    async def _cases(self, t: Target) -> list[Case]:
        self._prefetch(t)
        cases = await asyncio.wrap_future(self._ready[t.name])
        self._ready[t.name] = _DONE  # the list is the caller's now (freed after the target)
        return cases

    async def _domain(self, domain: str, targets: list[Target]) -> None:
        for i, t in enumerate(targets):
            cases = await self._cases(t)
            if i + 1 < len(targets):
                self._prefetch(targets[i + 1])
            stats = self.stats[t.name]
            stats.observed = self.probes.observed.get(domain, []) if t.domain == domain else []
            if t.kind == "sub" and t.domain != "map_server":
                stats.observed = []
            self.current[domain] = t.name
            t0 = time.monotonic()
            log.info("%s: %d cases as %s", t.name, len(cases), t.role)
            if t.kind == "serve":
                await self._serve(t, cases, stats)
            else:
                await self._publish(t, cases, stats)
            stats.wall_s = time.monotonic() - t0
            self.current.pop(domain, None)
            log.info("%s: done in %.0f s (%s)", t.name, stats.wall_s, dict(stats.replies))

    # liveliness ----------------------------------------------------------------------------
    async def _watch_alive(self, observer: Bus) -> None:
        async for key, up in observer.watch_alive(self.keys.alive_all):
            service = key.rsplit("/", 1)[-1]
            if up:
                self.down.discard(service)
                continue
            self.down.add(service)
            running = [name for name in self.current.values()
                       if service in self.stats[name].services]
            event = {"service": service, "t_wall": round(time.time(), 3), "during": running}
            log.error("%s lost its liveliness token (during %s)", service, running)
            self.crashes.append(event)
            for name in running:
                self.stats[name].crashes.append(event)

    async def _wait_up(self, services: tuple[str, ...], timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while set(services) & self.down and time.monotonic() < deadline:
            await asyncio.sleep(0.2)

    # requests ------------------------------------------------------------------------------
    async def _query(
        self, role: str, key: str, payload: bytes, attachment: bytes | None
    ) -> tuple[str, str, bytes | None, float]:
        """(code, reason, reply bytes, latency [ms]) of one raw query."""
        session = self.buses[role].session
        assert session is not None, "the bus is not open"
        timeout = self.cfg.timeout_s

        def blocking() -> list[tuple[str, bytes]]:
            out = []
            for reply in session.get(key, payload=payload, attachment=attachment,
                                     timeout=timeout):
                if reply.ok is not None:
                    out.append(("ok", reply.ok.payload.to_bytes()))
                else:
                    assert reply.err is not None, "a reply is ok or an error"
                    out.append(("err", reply.err.payload.to_bytes()))
            return out

        t0 = time.perf_counter()
        replies = await asyncio.get_running_loop().run_in_executor(self._io, blocking)
        ms = (time.perf_counter() - t0) * 1e3
        if not replies:
            return "no_reply", "the query ended without a reply", None, ms
        kind, data = replies[0]
        if kind == "ok":
            return "ok", "", data, ms
        try:
            err = decode(data, ErrorReply)
        except DecodeError:
            text = data.decode(errors="replace")
            return ("timeout" if "timeout" in text.lower() else "unknown"), text[:200], data, ms
        return err.code, err.reason, data, ms

    def _next(self) -> int:
        self.index += 1
        return self.index

    async def _request(
        self, t: Target, case: Case, index: int, rid: str | None = None,
        payload: bytes | None = None, message: Any = None,
    ) -> Result:
        payload = case.payload() if payload is None else payload
        rid = rid or request_id()
        attachment = case.attachment.build(rid, self.cfg.timeout_s)
        if message is None or len(payload) > t.limit:
            v = verdict(payload, attachment, t.types, t.limit)
        else:
            v = verdict(payload, attachment, t.types, t.limit, message=message[0])
        code, reason, reply, ms = await self._query(t.role, t.key, payload, attachment)
        if code == "invalid" and _reply_broke_contract(reason, t):
            reason = REPLY_BROKE + reason  # the handler built a message its contract refuses
        return Result(case, len(payload), v, code, reason, reply, ms, index=index)

    async def _send(
        self, t: Target, case: Case, between: Any = None, payload: bytes | None = None,
        message: Any = None,
    ) -> Result:
        """A case (and its replay); ``between`` runs after the first request of a replay.
        ``message``: ``(decoded payload or None,)`` when the caller already read it."""
        index = self._next()
        rid = request_id()
        first = await self._request(t, case, index, rid, payload, message)
        if first.code in ("timeout", "no_reply"):
            await self._wait_up(t.services)
        if case.then is not None:
            if between is not None:
                await between(first)
            first.second = await self._request(t, case.then, index, rid)
        return first

    @staticmethod
    def _maybe_valid(t: Target, case: Case, payload: bytes, message: Message | None) -> bool:
        """Whether the contract may accept the case (or its replay): then it may change state."""
        if message is not None and len(payload) <= t.limit and case.attachment.kind in (
                "normal", "none"):
            return True
        then = case.then
        return then is not None and then.attachment.kind in ("normal", "none") and verdict(
            then.payload(), None, t.types, t.limit).contract_valid

    async def _serve(self, t: Target, cases: list[Case], stats: PortStats) -> None:
        snapshot = self._snapshotter(t.domain)
        baseline = await snapshot()
        pending: list[Result] = []
        sent = 0
        for raw_case in cases:
            if sent >= self.cfg.per_port:
                break
            index = self.index + 1
            case = tame(t.key_name, raw_case, index, self.rover_xy)
            sent += 1
            payload = case.payload()
            read = (None,) if len(payload) > t.limit else (contract_message(payload, t.types),)
            risky = bool(t.mutating) and self._maybe_valid(t, case, payload, read[0])
            if not risky:
                result = await self._send(t, case, payload=payload, message=read)
                stats.record(result)
                pending.append(result)
                if len(pending) >= self.cfg.batch:
                    baseline = await self._checkpoint(t, stats, pending, baseline, snapshot)
                    pending = []
                continue
            if pending:
                baseline = await self._checkpoint(t, stats, pending, baseline, snapshot)
                pending = []
            middle: list[Snapshot | None] = []

            async def between(first: Result, keep: list = middle) -> None:
                keep.append(await snapshot())

            result = await self._send(t, case, between, payload, read)
            del payload
            stats.record(result)
            after = await snapshot()
            baseline = self._judge(stats, result, baseline, middle[0] if middle else None, after)
            if t.key_name == "classify":
                self._ok_images.update(_image_ids(result))
        if pending:
            await self._checkpoint(t, stats, pending, baseline, snapshot)

    def _judge(
        self, stats: PortStats, result: Result, before: Snapshot | None,
        middle: Snapshot | None, after: Snapshot | None,
    ) -> Snapshot | None:
        """Check the state change of one bracketed case; returns the new baseline."""
        if before is None or after is None:
            return after
        stats.state_checks += 1
        second = result.second
        if second is None:
            changed = before.differs(after)
            if changed and result.code != "ok":
                stats.state_change(result, changed)
            elif changed:
                stats.state_changes_valid += 1
            return after
        assert middle is not None
        first_change, second_change = before.differs(middle), middle.differs(after)
        if first_change and result.code != "ok":
            stats.state_change(result, first_change)
        elif first_change:
            stats.state_changes_valid += 1
        remembered = result.code in CACHED_CODES
        if second_change and (remembered or second.code != "ok"):
            stats.state_change(second, [*second_change, "(the repeated request id)"])
        elif second_change:
            stats.state_changes_valid += 1
        return after

    async def _checkpoint(
        self, t: Target, stats: PortStats, pending: list[Result], baseline: Snapshot | None,
        snapshot: Any,
    ) -> Snapshot | None:
        """After a batch that must have changed nothing: compare, and find the culprit."""
        now = await snapshot()
        if baseline is None or now is None:
            return now
        stats.state_checks += 1
        changed = baseline.differs(now)
        if not changed:
            return now
        log.error("%s: state changed during a batch of %d invalid cases: %s", t.name,
                  len(pending), changed)
        found = False
        for result in pending:  # one at a time: the batch must not change anything anyway
            before = await snapshot()
            again = await self._send(t, result.case)
            after = await snapshot()
            if before is not None and after is not None and before.differs(after):
                stats.state_change(result, before.differs(after))
                found = True
                now = after
            del again
        if not found:
            stats.state_change(pending[-1], [*changed, "(not reproduced case by case)"])
        return now

    def _snapshotter(self, domain: str) -> Any:
        async def snap() -> Snapshot | None:
            try:
                snapshot = await self.probes.snapshot(domain)
            except BusError as exc:
                log.warning("probe of %s failed: %s", domain, exc)
                return None
            if domain == "sim_bridge":
                state = self.probes.last_pose
                if state is not None:
                    self.rover_xy = (state.x, state.y)
            return snapshot

        return snap

    def _check_publications(self) -> None:
        """Every label or detection perception published must come from an ``ok`` request."""
        for t in self.targets:
            if t.key_name != "classify":
                continue
            stats = self.stats[t.name]
            stray = self.publications.ids() - self._ok_images - self._own_images
            stats.state_checks += 1
            stats.state_changes_valid = sum(self.publications.count(i) for i in self._ok_images)
            for image in sorted(stray):
                stats.state_changes_invalid_count += 1
                if len(stats.state_changes_invalid) < 12:
                    stats.state_changes_invalid.append(
                        {"image_id": image, "changed": ["published without an ok reply"]}
                    )

    # publications --------------------------------------------------------------------------
    async def _publish(self, t: Target, cases: list[Case], stats: PortStats) -> None:
        bus = self.buses[t.role]
        watched = t.domain == "map_server"
        snapshot = self._snapshotter("map_server") if watched else None
        baseline = await snapshot() if snapshot else None
        pending: list[Result] = []
        sent = 0
        for case in cases:
            if sent >= self.cfg.per_port:
                break
            payload = case.payload()
            judged: dict[tuple, Any] = {}  # subscribers of the same contract judge alike
            verdicts = {}
            for s in t.subscribers:
                contract = (s.types, s.limit, s.accepts_any)
                if contract not in judged:
                    judged[contract] = verdict(payload, None, s.types, s.limit, s.accepts_any)
                verdicts[s.service] = judged[contract]
            valid = any(v.contract_valid for v in verdicts.values())
            if valid and t.key_name in WITHHELD:
                stats.withheld += 1
                continue
            sent += 1
            index = self._next()
            v = next(iter(verdicts.values()))
            if v.message is not None and isinstance(getattr(v.message, "image_id", None), str):
                self._own_images.add(v.message.image_id)  # heard by the publications probe
            result = Result(case, len(payload), v, "sent", index=index)
            if watched and valid:
                if pending:
                    baseline = await self._barrier(t, stats, pending, baseline, snapshot)
                    pending = []
                bus.publish_raw(t.key, payload)
                stats.record(result)
                baseline = await self._barrier(t, stats, [], baseline, snapshot, allow=True)
                continue
            bus.publish_raw(t.key, payload)
            stats.record(result)
            if watched:
                pending.append(result)
                if len(pending) >= self.cfg.batch:
                    baseline = await self._barrier(t, stats, pending, baseline, snapshot)
                    pending = []
            elif sent % 64 == 0:
                await asyncio.sleep(0.005)  # let subscribers keep up; nothing is lost (BLOCK)
        if watched and pending:
            await self._barrier(t, stats, pending, baseline, snapshot)
        await self._wait_up(t.services)

    async def _barrier(
        self, t: Target, stats: PortStats, pending: list[Result], baseline: Snapshot | None,
        snapshot: Any, allow: bool = False,
    ) -> Snapshot | None:
        """Publish a marker prior after ``pending`` and wait until the map server applied it.

        Without ``allow`` (the batch was all refused by the contract) the map must be exactly
        one version on and the marker the only new journal record."""
        journal = self.conn.journal
        size_before = file_digest(journal)[0] if journal is not None else -1
        version_before = self.probes.map_version
        self.markers += 1
        marker_id = f"fuzz-marker-{self.markers}"
        marker = PriorUpdate(
            prior_id=marker_id, scale=1.0,
            regions=[Region(name="marker", x_min=0.0, x_max=1.0, y_min=0.0, y_max=1.0)],
        )
        self.buses[t.role].publish_raw(t.key, encode(marker))
        deadline = time.monotonic() + 15.0

        def marker_applied() -> bool:
            # the marker itself, not just any +1: after a batch of valid priors the version
            # passes version_before + 1 before the marker (last in order) is applied
            if journal is not None and size_before >= 0:
                records = appended_records(journal, size_before)
                return any(r.get("prior_id") == marker_id for r in records)
            return self.probes.map_version >= version_before + 1

        now = await snapshot()
        while not marker_applied() and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
            now = await snapshot()
        now = await snapshot()  # after the marker's record, its version is on Phi_c too
        if allow:
            if self.probes.map_version > version_before + 1:
                stats.state_changes_valid += 1
            return now
        if baseline is None or now is None:
            return now
        stats.state_checks += 1
        problems = []
        if self.probes.map_version != version_before + 1:
            problems.append(
                f"phi_c version {version_before} -> {self.probes.map_version}, the marker "
                "alone makes +1"
            )
        if journal is not None and size_before >= 0:
            records = appended_records(journal, size_before)
            others = [r for r in records if r.get("prior_id") != marker_id]
            if others:
                problems.append(f"{len(others)} journal records besides the marker")
        if problems:
            log.error("%s: %s", t.name, "; ".join(problems))
            stats.state_change(pending[-1], problems)
        return now


def _image_ids(result: Result) -> set[str]:
    """Image ids of the requests of ``result`` answered ok (as the service decoded them)."""
    ids = set()
    for r in (result, result.second):
        if r is not None and r.code == "ok" and r.verdict.message is not None:
            image = getattr(r.verdict.message, "image_id", None)
            if isinstance(image, str):
                ids.add(image)
    return ids


def _reply_broke_contract(reason: str, t: Target) -> bool:
    """An ``invalid`` answer that is the handler's own reply failing its contract (pydantic
    names the model it could not build) rather than a refusal of the request."""
    request_names = {m.SCHEMA for m in t.types}
    for word in ("validation error for ", "validation errors for "):
        if word in reason:
            name = reason.split(word, 1)[1].split()[0] if reason.split(word, 1)[1] else ""
            return name not in request_names
    return False

