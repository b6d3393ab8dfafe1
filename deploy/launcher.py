"""Launcher logic behind ``python deploy/up.py``: a deployment description and its supervisor.

The deployment file (``deploy/deployment.toml``) is the whole wiring, in the spirit of a ROS 2
launch description or a dora dataflow: a router, then one entry per service with its module,
arguments, environment, restart policy, readiness timeout and launch order. Argument strings
may use the substitutions ``{config}``, ``{connect}``, ``{rover_id}``, ``{out}``, ``{seed}``,
``{method}`` and ``{minutes}``.

The supervisor starts every process with `subprocess` (fork + exec, never a bare fork, which
hangs zenoh sessions) in its own process group, and then keeps it alive:

- **logs**: every process's output is kept in ``<out>/logs/<name>.log`` (and echoed with a name
  prefix when asked); the reader never blocks a child: it reads in chunks, cuts over-long lines
  with a marker and escapes control characters before they reach a terminal;
- **health**: each service publishes a heartbeat from its event loop (`common.service`); one
  that falls silent for ``watchdog_s`` while its process still exists (frozen with SIGSTOP,
  or a blocked loop) is killed with SIGKILL and restarted; one whose log said it is stopping
  has ``EXIT_GRACE_S`` to exit first (its beats stop on purpose);
- **restarts** follow the policy with an exponential back-off (``restart_delay_s`` doubling up
  to ``restart_max_delay_s``); ``max_restarts`` counts the restarts since the process last ran
  for ``stable_s``, so a service that crashes once an hour is never given up;
- **critical or not**: a critical service that fails for good stops the mission; a
  non-critical one (the ground station, the link, the evaluator) is recorded as missing and
  the mission goes on (`Supervisor.health` says what was missing);

and stops everything with SIGTERM (then SIGKILL after a grace period).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import os
import re
import signal
import sys
import time
import tomllib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from common import numerics
from common.codec import safe_text
from deploy.guard import guarded

log = logging.getLogger("up")
#: up.py's exit code for a mission that was scored but did not run its length (the executive
#: stopped it), or that was not scored (its summary contradicts what the evaluator observed);
#: report.json ``outcome`` says why. A study counts it as a failed attempt.
EXIT_ABORTED = 3
#: Stopped last, in this order, after every other process: the recorder (it records the others'
#: shutdown lines from their log files; stopped with them it lost some, issue 29) and the router.
STOP_LAST = ("recorder", "router")

REPO = Path(__file__).resolve().parent.parent

#: The line a service's bus logs when its session opens (`common.bus.Bus.open`): its zenoh id
#: and identity. The launcher vouches for that session to the services it starts later.
SESSION_LINE = re.compile(r" bus: session (?P<zid>[0-9a-f]{1,32}) as (?P<who>\S+)$")

#: The lifecycle line a service logs on its way out (`common.service.Service.serve_forever`):
#: its heartbeats stop on purpose from then on, while it closes its session and exits.
STOPPING_LINE = re.compile(r" (?P<name>\w+): stopping$")
#: How long a service that said it is stopping may take to exit before the watchdog calls it
#: hung [s] (under heavy load closing a zenoh session took longer than a watchdog period, and
#: the watchdog killed services that had already written their results).
EXIT_GRACE_S = 30.0

#: Longest log line kept [bytes]; the rest of a longer line is replaced by a marker.
MAX_LINE = 8192
#: No sign of the bus for this long means the bus is out, not every service [s] (longer than
#: the router probe's period, shorter than a service's watchdog_s).
BUS_QUIET_S = 2.0
#: After a bus outage, time every service gets to reconnect before the watchdog resumes [s].
OUTAGE_GRACE_S = 10.0


class ServiceSpec(BaseModel):
    """One process of the deployment."""

    name: str = Field(description="service name; also its liveliness token's last chunk")
    module: str = Field(description="run as python -m <module>")
    args: list[str] = Field(default_factory=list, description="arguments (substitutions allowed)")
    env: dict[str, str] = Field(default_factory=dict, description="extra environment")
    restart: Literal["never", "on-failure", "always"] = "on-failure"
    max_restarts: int = Field(
        3, ge=0, description="restarts in a row (without a stable run between) before giving up"
    )
    restart_delay_s: float = Field(0.5, ge=0.0, description="first wait before a restart [s]")
    restart_max_delay_s: float = Field(
        8.0, ge=0.0, description="the back-off doubles the wait up to this [s]"
    )
    stable_s: float = Field(
        30.0, gt=0.0, description="a run this long resets the restart count and back-off [s]"
    )
    ready_timeout_s: float = Field(60.0, gt=0.0, description="time to raise its token [s]")
    liveliness: bool = Field(True, description="whether it declares rover/<id>/alive/<name>")
    heartbeat: bool = Field(True, description="whether it publishes rover/<id>/health/<name>")
    watchdog_s: float = Field(
        3.0,
        gt=0.0,
        description="heartbeat silence after which a running process counts as hung [s]",
    )
    critical: bool = Field(
        True,
        description="the mission cannot go on without it: failing for good stops the mission "
        "(false: recorded as missing, the mission goes on)",
    )
    mission_end: bool = Field(
        False, description="the mission is over when this process exits with code 0"
    )
    mission_end_fallback: bool = Field(
        False,
        description="the mission is also over when this one exits with code 0 once every "
        "mission_end process has failed for good (the executive, if the evaluator is lost)",
    )
    start_after: list[str] = Field(
        default_factory=list,
        description="services whose liveliness tokens must be up before this one starts (a "
        "launch order, e.g. the executive after every observer of the mission)",
    )
    enabled: bool = Field(
        True,
        description="started with every mission; false: only when up.py is asked for it "
        "(--ros for ros_bridge, or --only NAME)",
    )


class RouterSpec(BaseModel):
    """Whether up.py starts the router. Where it listens is up.py's ``--port`` (tls on
    127.0.0.1, or tcp with ``--insecure``), so a ``listen`` here is refused, not ignored."""

    model_config = ConfigDict(extra="forbid")

    start: bool = Field(True, description="start the in-process router; false: use a running one")


class Deployment(BaseModel):
    router: RouterSpec = Field(default_factory=RouterSpec)
    services: list[ServiceSpec] = Field(default_factory=list, alias="service")

    @classmethod
    def load(cls, path: str | Path) -> Deployment:
        with open(path, "rb") as fh:
            return cls.model_validate(tomllib.load(fh))


@dataclass
class Child:
    spec: ServiceSpec
    argv: list[str]
    env: dict[str, str]
    log_path: Path
    proc: asyncio.subprocess.Process | None = None
    restarts: int = 0  # restarts since the last stable run
    total_restarts: int = 0
    watchdog_kills: int = 0
    started_at: float = 0.0  # monotonic
    last_beat: float | None = None  # monotonic; None until the first heartbeat of this run
    alarm: str = ""  # the last alarm its heartbeat carried (e.g. refused clock ticks)
    zid: str = ""  # its bus session of this run, from its log (`SESSION_LINE`)
    stopping_at: float | None = None  # monotonic; when its log said "stopping" this run
    failed: bool = False
    finished: bool = False
    exits: list[int] = field(default_factory=list)
    tail: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=20))


def restart_delay(spec: ServiceSpec, attempt: int) -> float:
    """Wait before restart number ``attempt`` (1-based) [s]: doubling from the first delay."""
    return min(spec.restart_max_delay_s, spec.restart_delay_s * 2.0 ** max(0, attempt - 1))


class LineSplitter:
    """Bytes of a child's output in, complete log lines out; memory bounded whatever comes.

    Each line is cut to ``limit`` bytes with a marker, decoded with replacement and its
    control characters escaped (a child's output cannot move the operator's cursor or forge
    a line). A line that runs past ``limit`` without a newline is emitted once, cut, as soon
    as it is that long; what follows up to its newline is counted, not kept.
    """

    def __init__(self, limit: int = MAX_LINE) -> None:
        self.limit = limit
        self._rest = b""
        self._skipping = False  # inside a runaway line already emitted

    def feed(self, chunk: bytes) -> list[str]:
        lines: list[str] = []
        data = self._rest + chunk
        while True:
            end = data.find(b"\n")
            if self._skipping:
                if end < 0:
                    data = b""
                    break
                self._skipping = False
                data = data[end + 1 :]
                continue
            if end < 0:
                if len(data) > self.limit:  # a runaway line: emit the head now
                    lines.append(_clean(data[: self.limit], self.limit) + " ...[line cut]")
                    self._skipping, data = True, b""
                break
            lines.append(_clean(data[:end], self.limit))
            data = data[end + 1 :]
        self._rest = data
        return [line for line in lines if line]

    def close(self) -> list[str]:
        """The last line, if the output did not end with a newline."""
        rest, self._rest = self._rest, b""
        return [] if self._skipping or not rest else [_clean(rest, self.limit)]


def _clean(raw: bytes, limit: int) -> str:
    cut = len(raw) - limit
    text = raw[:limit].decode(errors="replace").rstrip("\r")
    text = "".join(c if c == "\t" or c.isprintable() else safe_text(c) for c in text)
    return text + (f" ...[{cut} bytes cut]" if cut > 0 else "")


class Supervisor:
    """Starts, watches, restarts and stops the processes of a deployment."""

    def __init__(self, out: Path, echo: bool = True, vouch: bool = False) -> None:
        self.out = out
        self.echo = echo
        self.vouch = vouch  # tell each service started the sessions of those already up
        self.children: dict[str, Child] = {}
        self._watchers: list[asyncio.Task[None]] = []
        self.stopping = False
        self.mission_over = asyncio.Event()
        self.failure = asyncio.Event()
        self.events: list[dict[str, Any]] = []  # what happened, for <out>/health.json
        self._t0 = time.monotonic()
        self._bus_ok_at = self._t0
        self._grace_until = 0.0
        self._alarmed: dict[str, str] = {}  # the last alarm about each name
        (out / "logs").mkdir(parents=True, exist_ok=True)

    def add(self, spec: ServiceSpec, argv: list[str], env: dict[str, str] | None = None) -> Child:
        child = Child(
            spec,
            argv,
            # the numeric paths pinned (common/numerics.py); a deployment's own env wins
            {**numerics.pinned_env({**os.environ, **(env or {})}), **spec.env},
            self.out / "logs" / f"{spec.name}.log",
        )
        self.children[spec.name] = child
        return child

    def _event(self, child: Child, what: str, **detail: Any) -> None:
        self.events.append(
            {"t_wall_s": round(time.monotonic() - self._t0, 3), "service": child.spec.name,
             "event": what, **detail}
        )

    # start ----------------------------------------------------------------------------
    async def start_all(self) -> None:
        """Start every process that waits for nobody (see `start_deferred`)."""
        for child in self.children.values():
            if not child.spec.start_after:
                await self._start(child)

    async def start_deferred(
        self, ready: Callable[[list[str]], Awaitable[list[str]]], timeout_s: float
    ) -> list[str]:
        """Start the processes with ``start_after`` once ``ready(names)`` (which returns the
        names still missing after waiting) says their predecessors are up; returns the
        services that could not be started for a missing predecessor."""
        blocked = []
        for child in self.children.values():
            if child.spec.start_after and child.proc is None:
                missing = await ready(child.spec.start_after)
                if missing:
                    log.error(
                        "%s not started: %s not up after %.0f s",
                        child.spec.name,
                        ", ".join(missing),
                        timeout_s,
                    )
                    blocked.append(child.spec.name)
                    continue
                await self._start(child)
        return blocked

    async def _start(self, child: Child) -> None:
        await self._spawn(child)
        self._watchers.append(asyncio.ensure_future(self._watch(child)))

    async def _spawn(self, child: Child) -> None:
        """Start ``child`` behind `deploy.guard` (it gets SIGTERM if this process dies)."""
        child.zid, child.stopping_at = "", None
        child.proc = await asyncio.create_subprocess_exec(
            *guarded([*child.argv, *self.vouched_args(child)]),
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
            env=child.env,
            cwd=str(REPO),
            start_new_session=True,  # own process group: Ctrl-C reaches us, we stop them
        )
        child.started_at = time.monotonic()
        child.last_beat = None
        if self.stopping:  # stop_all began while it was being started: it could not see it
            log.warning("%s started while stopping: killing it", child.spec.name)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.proc.pid, signal.SIGKILL)
            return
        log.info("started %s (pid %d)", child.spec.name, child.proc.pid)

    # logs -----------------------------------------------------------------------------
    async def _pump(self, child: Child) -> None:
        """Copy the child's output to its log (and the terminal): never blocks the child."""
        assert child.proc is not None and child.proc.stdout is not None
        splitter = LineSplitter()
        with open(child.log_path, "a", encoding="utf-8") as fh:
            while True:
                chunk = await child.proc.stdout.read(65536)
                lines = splitter.feed(chunk) if chunk else splitter.close()
                for line in lines:
                    if not child.zid:
                        found = SESSION_LINE.search(line)
                        if found:
                            child.zid = found["zid"]
                    if child.stopping_at is None:
                        going = STOPPING_LINE.search(line)
                        if going and going["name"] == child.spec.name:
                            child.stopping_at = time.monotonic()
                    child.tail.append(line)
                    fh.write(line + "\n")
                    if self.echo:
                        print(f"[{child.spec.name:>14}] {line}", flush=True)
                fh.flush()
                if not chunk:
                    return

    def vouched(self) -> dict[str, str]:
        """The bus session of every running child whose log named it: service -> zid."""
        return {
            name: c.zid for name, c in self.children.items()
            if c.zid and c.proc is not None and c.proc.returncode is None
        }

    def vouched_args(self, child: Child) -> list[str]:
        """``--set bus.vouched={...}`` for ``child``: the sessions this launcher started, so a
        service that starts (or restarts) while an impostor claims a role beside the real one
        knows which to trust (`common.claims.ClaimBook`)."""
        known = {n: z for n, z in self.vouched().items() if n != child.spec.name}
        if not self.vouch or not child.spec.liveliness or not known:
            return []
        table = ", ".join(f"{n} = {json.dumps(z)}" for n, z in sorted(known.items()))
        return ["--set", f"bus.vouched={{{table}}}"]

    # health ---------------------------------------------------------------------------
    def bus_ok(self) -> None:
        """Evidence that the bus carries messages (a heartbeat, or the router answering)."""
        now = time.monotonic()
        if now - self._bus_ok_at > BUS_QUIET_S:  # the bus is back after an outage
            self.grace(now)
        self._bus_ok_at = now

    def grace(self, now: float | None = None) -> None:
        """Every service gets ``OUTAGE_GRACE_S`` to reconnect (the router was restarted)."""
        now = time.monotonic() if now is None else now
        self._grace_until = now + OUTAGE_GRACE_S
        for other in self.children.values():
            if other.last_beat is not None:
                other.last_beat = now

    def heard(self, name: str, alarm: str = "") -> None:
        """A heartbeat of ``name`` arrived (from up.py's subscription); a new alarm in it is
        logged as an error and kept for health.json."""
        self.bus_ok()
        child = self.children.get(name)
        if child is not None and child.proc is not None and child.proc.returncode is None:
            child.last_beat = time.monotonic()
        if alarm:
            self.alarm(name, alarm)

    def alarm(self, name: str, text: str) -> None:
        """An alarm about ``name`` (its heartbeat's, or the launcher's own: two sessions in
        its role): an error in the log and, once per text, an event and the service's
        ``alarm`` in health.json (the status view marks it)."""
        if self._alarmed.get(name) == text:
            return
        self._alarmed[name] = text
        child = self.children.get(name)
        if child is not None:
            child.alarm = text
        self.events.append(
            {"t_wall_s": round(time.monotonic() - self._t0, 3), "service": name,
             "event": "alarm", "alarm": text}
        )
        log.error("%s: %s", name, text)

    def silent(self, child: Child, now: float) -> float | None:
        """Seconds since ``child``'s last heartbeat if it counts as hung, else None. A child
        whose log said it is stopping counts only once ``EXIT_GRACE_S`` have passed since."""
        if not child.spec.heartbeat or child.last_beat is None or child.proc is None:
            return None
        if child.proc.returncode is not None:
            return None
        if child.stopping_at is not None:
            going = now - child.stopping_at
            return going if going > EXIT_GRACE_S else None
        quiet = now - child.last_beat
        return quiet if quiet > child.spec.watchdog_s else None

    def kill(self, child: Child, reason: str) -> None:
        """SIGKILL ``child``'s process group (its watcher restarts it per policy)."""
        if child.proc is None or child.proc.returncode is not None:
            return
        log.error("%s: %s: killing it (pid %d)", child.spec.name, reason, child.proc.pid)
        self._event(child, "killed", reason=reason)
        child.last_beat = None
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.proc.pid, signal.SIGKILL)

    async def watchdog(self, period_s: float = 0.25) -> None:
        """Kill every service whose heartbeat has stopped although its process is there.

        Only while the bus itself works (`bus_ok`: heartbeats arrive or the router answers):
        with no such evidence for ``BUS_QUIET_S`` (the router is down or restarting) silence
        says nothing about the services, and once the bus is back every service has
        ``OUTAGE_GRACE_S`` to reconnect before it can count as hung.
        """
        while not self.stopping:
            now = time.monotonic()
            if now - self._bus_ok_at > BUS_QUIET_S or now < self._grace_until:
                await asyncio.sleep(period_s)
                continue
            for child in self.children.values():
                quiet = self.silent(child, now)
                if quiet is not None:
                    child.watchdog_kills += 1
                    self.kill(child, f"no heartbeat for {quiet:.1f} s (frozen or hung)")
            await asyncio.sleep(period_s)

    # restarts -------------------------------------------------------------------------
    async def _watch(self, child: Child) -> None:
        while True:
            pump = asyncio.ensure_future(self._pump(child))
            assert child.proc is not None
            code = await child.proc.wait()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(pump, 2.0)
            child.exits.append(code)
            if self.stopping:
                child.finished = True
                return
            if code == 0 and child.spec.mission_end:
                log.info("%s finished: mission over", child.spec.name)
                child.finished = True
                self.mission_over.set()
                return
            if code == 0 and child.spec.mission_end_fallback and self._mission_end_lost():
                log.info("%s finished and no mission_end process is left: mission over",
                         child.spec.name)
                child.finished = True
                self.mission_over.set()
                return
            ran = time.monotonic() - child.started_at
            if ran >= child.spec.stable_s:
                child.restarts = 0  # it was stable: a new run of bad luck starts from zero
            policy = child.spec.restart
            wants = policy == "always" or (policy == "on-failure" and code != 0)
            if not wants:
                child.finished = True
                if code != 0:
                    log.error(
                        "%s exited with code %d (restart policy: never)", child.spec.name, code
                    )
                    self._fail(child)
                else:
                    log.info("%s exited cleanly", child.spec.name)
                return
            if child.restarts >= child.spec.max_restarts:
                log.error(
                    "%s exited with code %d after %d restarts in a row: giving up",
                    child.spec.name,
                    code,
                    child.restarts,
                )
                self._print_tail(child)
                child.finished = True
                self._fail(child)
                return
            child.restarts += 1
            child.total_restarts += 1
            delay = restart_delay(child.spec, child.restarts)
            log.warning(
                "%s exited with code %d after %.1f s: restart %d/%d in %.1f s",
                child.spec.name,
                code,
                ran,
                child.restarts,
                child.spec.max_restarts,
                delay,
            )
            self._event(child, "exited", code=code, ran_s=round(ran, 3), restart_in_s=delay)
            await asyncio.sleep(delay)
            if self.stopping:
                return
            await self._spawn(child)
            self._event(child, "restarted", pid=child.proc.pid if child.proc else None)

    def _mission_end_lost(self) -> bool:
        ends = [c for c in self.children.values() if c.spec.mission_end]
        return bool(ends) and all(c.failed for c in ends)

    def _fail(self, child: Child) -> None:
        child.failed = True
        self._event(child, "failed", critical=child.spec.critical)
        if child.spec.critical:
            self.failure.set()
        else:
            log.error(
                "%s failed for good; it is not critical: the mission goes on without it",
                child.spec.name,
            )

    def health(self) -> dict[str, Any]:
        """What happened to the processes: for ``<out>/health.json`` and the report."""
        return {
            "services": {
                name: {
                    "restarts": c.total_restarts,
                    "watchdog_kills": c.watchdog_kills,
                    "exit_codes": c.exits,
                    "failed_for_good": c.failed,
                    "critical": c.spec.critical,
                    **({"alarm": c.alarm} if c.alarm else {}),
                }
                for name, c in self.children.items()
            },
            "missing": sorted(n for n, c in self.children.items() if c.failed),
            "events": self.events,
        }

    def _print_tail(self, child: Child) -> None:
        log.error("last lines of %s (full log: %s):", child.spec.name, child.log_path)
        for line in child.tail:
            log.error("  | %s", line)

    def report_missing(self, names: list[str]) -> None:
        for name in names:
            child = self.children.get(name)
            if child is None:
                continue
            state = "running" if child.proc and child.proc.returncode is None else "exited"
            log.error("%s did not come up (%s)", name, state)
            self._print_tail(child)

    # stop -----------------------------------------------------------------------------
    async def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every process group (reverse start order), SIGKILL what is left; in stages
        (`STOP_LAST`): the services first, then the recorder, which reads their last log lines
        from their log files, then the router."""
        self.stopping = True
        running = [
            (c.spec.name, c.proc)
            for c in reversed(list(self.children.values()))
            if c.proc is not None and c.proc.returncode is None
        ]
        stages = [[p for p in running if p[0] not in STOP_LAST]]
        stages += [[p for p in running if p[0] == name] for name in STOP_LAST]
        for stage in stages:
            if stage:
                await self._terminate(stage, grace_s)
        for task in self._watchers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 2.0)

    async def _terminate(
        self, running: list[tuple[str, asyncio.subprocess.Process]], grace_s: float
    ) -> None:
        for _, proc in running:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGCONT)  # a stopped one must hear the TERM
                os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for name, proc in running:
            try:
                await asyncio.wait_for(proc.wait(), max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                log.warning("%s ignored SIGTERM: killing it", name)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                await proc.wait()


def python_argv(module: str, args: list[str]) -> list[str]:
    return [sys.executable, "-u", "-m", module, *args]
