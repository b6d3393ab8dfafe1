"""Launcher logic behind ``python deploy/up.py``: a deployment description and its supervisor.

The deployment file (``deploy/deployment.toml``) is the whole wiring, in the spirit of a ROS 2
launch description or a dora dataflow: a router, then one entry per service with its module,
arguments, environment, restart policy and readiness timeout. Argument strings may use the
substitutions ``{config}``, ``{connect}``, ``{rover_id}``, ``{out}``, ``{seed}``, ``{method}``
and ``{minutes}``.

The supervisor starts every process with `subprocess` (fork + exec, never a bare fork, which
hangs zenoh sessions), prefixes and streams their logs (and keeps each in ``<out>/logs``), waits
for every liveliness token, restarts a process that dies according to its policy with a bounded
count, and stops everything with SIGTERM (then SIGKILL after a grace period).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import os
import signal
import sys
import time
import tomllib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field

log = logging.getLogger("up")

REPO = Path(__file__).resolve().parent.parent


class ServiceSpec(BaseModel):
    """One process of the deployment."""

    name: str = Field(description="service name; also its liveliness token's last chunk")
    module: str = Field(description="run as python -m <module>")
    args: list[str] = Field(default_factory=list, description="arguments (substitutions allowed)")
    env: dict[str, str] = Field(default_factory=dict, description="extra environment")
    restart: Literal["never", "on-failure", "always"] = "on-failure"
    max_restarts: int = Field(3, ge=0, description="restarts before the service counts as failed")
    restart_delay_s: float = Field(1.0, ge=0.0, description="wait before a restart [s]")
    ready_timeout_s: float = Field(60.0, gt=0.0, description="time to raise its token [s]")
    liveliness: bool = Field(True, description="whether it declares rover/<id>/alive/<name>")
    mission_end: bool = Field(
        False, description="the mission is over when this process exits with code 0"
    )
    start_after: list[str] = Field(
        default_factory=list,
        description="services whose liveliness tokens must be up before this one starts (a "
        "launch order, e.g. the executive after every observer of the mission)",
    )


class RouterSpec(BaseModel):
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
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
    restarts: int = 0
    failed: bool = False
    finished: bool = False
    tail: collections.deque[str] = field(default_factory=lambda: collections.deque(maxlen=20))


class Supervisor:
    """Starts, watches, restarts and stops the processes of a deployment."""

    def __init__(self, out: Path, echo: bool = True) -> None:
        self.out = out
        self.echo = echo
        self.children: dict[str, Child] = {}
        self._watchers: list[asyncio.Task[None]] = []
        self.stopping = False
        self.mission_over = asyncio.Event()
        self.failure = asyncio.Event()
        (out / "logs").mkdir(parents=True, exist_ok=True)

    def add(self, spec: ServiceSpec, argv: list[str], env: dict[str, str] | None = None) -> Child:
        child = Child(
            spec,
            argv,
            {**os.environ, **(env or {}), **spec.env},
            self.out / "logs" / f"{spec.name}.log",
        )
        self.children[spec.name] = child
        return child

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
        child.proc = await asyncio.create_subprocess_exec(
            *child.argv,
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
            env=child.env,
            cwd=str(REPO),
            start_new_session=True,  # own process group: Ctrl-C reaches us, we stop them
        )
        log.info("started %s (pid %d)", child.spec.name, child.proc.pid)

    async def _pump(self, child: Child) -> None:
        assert child.proc is not None and child.proc.stdout is not None
        with open(child.log_path, "a", encoding="utf-8") as fh:
            async for raw in child.proc.stdout:
                line = raw.decode(errors="replace").rstrip()
                if not line:
                    continue
                child.tail.append(line)
                fh.write(line + "\n")
                fh.flush()
                if self.echo:
                    print(f"[{child.spec.name:>14}] {line}", flush=True)

    async def _watch(self, child: Child) -> None:
        while True:
            pump = asyncio.ensure_future(self._pump(child))
            code = await child.proc.wait()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(pump, 2.0)
            if self.stopping:
                child.finished = True
                return
            if code == 0 and child.spec.mission_end:
                log.info("%s finished: mission over", child.spec.name)
                child.finished = True
                self.mission_over.set()
                return
            policy = child.spec.restart
            wants = policy == "always" or (policy == "on-failure" and code != 0)
            if not wants:
                child.finished = True
                if code != 0:
                    log.error(
                        "%s exited with code %d (restart policy: never)", child.spec.name, code
                    )
                    child.failed = True
                    self.failure.set()
                else:
                    log.info("%s exited cleanly", child.spec.name)
                return
            if child.restarts >= child.spec.max_restarts:
                log.error(
                    "%s exited with code %d after %d restarts: giving up",
                    child.spec.name,
                    code,
                    child.restarts,
                )
                self._print_tail(child)
                child.failed = True
                child.finished = True
                self.failure.set()
                return
            child.restarts += 1
            log.warning(
                "%s exited with code %d: restart %d/%d in %.1f s",
                child.spec.name,
                code,
                child.restarts,
                child.spec.max_restarts,
                child.spec.restart_delay_s,
            )
            await asyncio.sleep(child.spec.restart_delay_s)
            if self.stopping:
                return
            await self._spawn(child)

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

    async def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGTERM every process group (reverse start order), SIGKILL what is left."""
        self.stopping = True
        children = [
            c
            for c in reversed(list(self.children.values()))
            if c.proc is not None and c.proc.returncode is None
        ]
        for child in children:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for child in children:
            try:
                await asyncio.wait_for(child.proc.wait(), max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                log.warning("%s ignored SIGTERM: killing it", child.spec.name)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.proc.pid, signal.SIGKILL)
                await child.proc.wait()
        for task in self._watchers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 2.0)


def python_argv(module: str, args: list[str]) -> list[str]:
    return [sys.executable, "-u", "-m", module, *args]
