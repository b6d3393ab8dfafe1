"""Service base: config, bus session, liveliness, logging and a clean lifecycle.

Each service is a thin async shell around pure logic (ROS 2 node style): it declares its
`Port`s (what it publishes, subscribes to, serves and calls, with message types), builds its
handlers in `start`, and does its work in `run` (by default: serve until stopped). The lifecycle
is logged (``configured -> active -> stopping -> stopped``) so tests and operators can follow it.
A liveliness token ``rover/<id>/alive/<service>`` exists while the service is active.

`run_service` is the whole `__main__`: it parses ``--config FILE`` (TOML: a ``[common]`` table
shared by every service plus one table per service), ``--set key=value`` overrides (dotted keys,
values parsed as TOML literals) and a few shortcuts, then runs until SIGINT/SIGTERM or until
`run` returns. Nothing below `__main__` reads argv or the environment.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import copy
import json
import logging
import os
import signal
import sys
import time
import tomllib
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any, ClassVar, TypeVar, overload

from pydantic import BaseModel, Field

from common.bus import Bus, Subscription
from common.bus_config import BusConfig
from common.clock import ClockLimits, MissionClock
from common.keys import RoverKeys
from common.messages import MAX_REASON, Heartbeat, Message
from common.security import SecurityError
from common.time_model import TimeModel
from common.wiring import (
    CLOCK,
    NODES,
    Call,
    Port,
    Pub,
    Serve,
    Sub,
    chunks_intersect,
    server_of,
)
from common.workspace import Workspace

__all__ = ["Call", "Port", "Pub", "Serve", "Service", "ServiceConfig", "Sub", "run_service"]

log = logging.getLogger("service")

C = TypeVar("C", bound="ServiceConfig")
M = TypeVar("M", bound=Message)
Q = TypeVar("Q", bound=Message)
R = TypeVar("R", bound=Message)

_T_START = time.monotonic()
DEFAULT_CONFIG = Path(__file__).resolve().parent.parent / "deploy" / "mission.toml"


class ServiceConfig(BaseModel):
    """Fields every service has; services subclass it with their own parameters."""

    rover_id: str = Field("r1", description="rover namespace: keys live under rover/<id>/")
    mission_id: str = Field(
        "",
        max_length=128,
        description="the mission this process serves (deploy/up.py sets it): durable state "
        "of another mission is refused",
    )
    bus: BusConfig = Field(default_factory=BusConfig)
    log_level: str = Field("INFO", description="DEBUG, INFO, WARNING or ERROR")
    state_dir: str = Field(
        "runs/state", description="directory for durable state (journals), relative to cwd"
    )
    time_model: TimeModel = Field(
        default_factory=TimeModel, description="mission time model, shared ([common])"
    )
    workspace: Workspace = Field(
        default_factory=Workspace,
        description="workspace size and grid, mission length, identification range, light "
        "time, shared ([common]; common/workspace.py)",
    )
    heartbeat_s: float = Field(
        0.5,
        gt=0.0,
        le=10.0,
        description="period of the heartbeat published from the event loop [s wall]; the "
        "launcher's watchdog kills a service silent for its watchdog_s",
    )
    clock_limits: ClockLimits = Field(
        default_factory=ClockLimits,
        description="how far (one tick) and how fast (per wall second) a clock follower lets "
        "mission time advance; refused ticks are logged, a run of them raises an alarm "
        "(common/clock_guard.py)",
    )


class Service:
    """Base class; subclasses set ``name`` and ``config_type``.

    A service's ``ports`` are its row of the wiring table (`common.wiring.NODES`); a service
    that is not in the table (test support) declares its own. It follows the mission clock
    exactly when it subscribes ``clock``.
    """

    name: ClassVar[str] = "service"
    config_type: ClassVar[type[ServiceConfig]] = ServiceConfig
    ports: ClassVar[tuple[Port, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "ports" not in cls.__dict__ and cls.name in NODES:
            cls.ports = NODES[cls.name]

    @classmethod
    def follows_clock(cls) -> bool:
        return any(p.kind == "sub" and p.key == "clock" for p in cls.ports)

    def __init__(self, config: ServiceConfig, bus: Bus) -> None:
        self.config = config
        self.bus = bus
        self.keys = RoverKeys(config.rover_id)
        self.clock = MissionClock(config.clock_limits)
        self.log = logging.getLogger(self.name)
        self.stopping = asyncio.Event()
        self._bg: set[asyncio.Task[Any]] = set()

    # hooks -----------------------------------------------------------------------------
    async def start(self) -> None:
        """Declare subscriptions and queryables; load state."""

    async def run(self) -> None:
        """The service's work; returning ends the process. Default: serve until stopped."""
        await self.stopping.wait()

    async def shutdown(self) -> None:
        """Release resources (called once, after `run` ends or a signal arrives)."""

    # declared connections ----------------------------------------------------------------
    # A typed port (`common.wiring.Pub` ... `Call`, e.g. ``ExecutivePorts.pose``) gives mypy
    # the message types; it must be one of ``ports`` (same key, kind and types). A `KEYS` name
    # (the older, untyped form) finds the declared port of that kind.
    def _port(self, kind: str, port: Port | str) -> tuple[Port, str]:
        if isinstance(port, Port):
            if port.kind == kind and port in self.ports:
                return port, self.keys.key(port.key)
            raise LookupError(f"{self.name}: {port} is not declared in ports")
        for declared in self.ports:
            if declared.kind == kind and declared.key == port:
                return declared, self.keys.key(port)
        raise LookupError(f"{self.name}: {kind} on {port!r} is not declared in ports")

    @overload
    def serve(self, port: Serve[Q, R], handler: Callable[[Q], Awaitable[R]]) -> None: ...
    @overload
    def serve(self, port: str, handler: Callable[[Any], Awaitable[Message]]) -> None: ...
    def serve(
        self, port: Serve[Any, Any] | str, handler: Callable[[Any], Awaitable[Message]]
    ) -> None:
        declared, key = self._port("serve", port)
        assert declared.msg is not None
        self.bus.serve(key, handler, declared.msg, max_bytes=declared.limit)

    @overload
    def publish(self, port: Pub[M], msg: M, key: str | None = None) -> None: ...
    @overload
    def publish(self, port: str, msg: Message, key: str | None = None) -> None: ...
    def publish(self, port: Pub[Any] | str, msg: Message, key: str | None = None) -> None:
        """Publish on a declared port; ``key`` names one concrete key of a wildcard port."""
        declared, expr = self._port("pub", port)
        if not declared.relay and not isinstance(msg, declared.types):
            raise TypeError(f"{self.name}: {type(msg).__name__} is not declared for {declared.key}")
        if key is not None and not chunks_intersect(key, expr):
            raise ValueError(f"{self.name}: {key} is not under the declared {expr}")
        self.bus.publish(key or expr, msg)

    @overload
    def subscribe(self, port: Sub[M]) -> Subscription[M]: ...
    @overload
    def subscribe(self, port: str) -> Subscription[Message]: ...
    def subscribe(self, port: Sub[Any] | str) -> Subscription[Any]:
        """Messages on a declared port: of its one type, else of any type (a relay's, or a
        port of a few types)."""
        declared, key = self._port("sub", port)
        return self.bus.subscribe(key, declared.decodes, max_bytes=declared.limit)

    @overload
    async def call(
        self, port: Call[Q, R], msg: Q, timeout: float = 10.0, request_id: str | None = None
    ) -> R: ...
    @overload
    async def call(
        self, port: str, msg: Message, timeout: float = 10.0, request_id: str | None = None
    ) -> Message: ...
    async def call(
        self,
        port: Call[Any, Any] | str,
        msg: Message,
        timeout: float = 10.0,
        request_id: str | None = None,
    ) -> Any:
        """Request on a declared port; reuse ``request_id`` to retry without redoing the work."""
        declared, key = self._port("call", port)
        assert declared.reply is not None
        if not isinstance(msg, declared.types):
            raise TypeError(f"{self.name}: {type(msg).__name__} is not declared for {declared.key}")
        return await self.bus.request(
            key, msg, declared.reply, timeout=timeout, request_id=request_id
        )

    def spawn(self, coro: Awaitable[Any], what: str) -> asyncio.Task[Any]:
        """Run a background task whose failure is logged, never silent."""

        async def guarded() -> None:
            try:
                await coro
            except asyncio.CancelledError:
                raise
            except Exception:
                self.log.exception("%s failed", what)

        task = asyncio.ensure_future(guarded())
        self._bg.add(task)
        task.add_done_callback(self._bg.discard)
        return task

    async def _heartbeat(self) -> None:
        """Prove the event loop is alive: a `Heartbeat` every ``heartbeat_s`` from the loop
        itself (a frozen or blocked process falls silent; its liveliness token would not)."""
        loop = asyncio.get_running_loop()
        period = self.config.heartbeat_s
        key, t0 = self.keys.health(self.name), loop.time()
        due, seq = t0, 0
        while True:
            due += period
            await asyncio.sleep(max(0.0, due - loop.time()))
            now = loop.time()
            lag = max(0.0, now - due)
            if lag > period:
                due = now  # a long stall: beat now, do not fire a burst to catch up
            self.bus.publish(
                key,
                Heartbeat(
                    service=self.name,
                    seq=seq,
                    loop_lag_ms=lag * 1e3,
                    uptime_s=now - t0,
                    alarm=self.alarm()[:MAX_REASON],
                ),
            )
            seq += 1

    def alarm(self) -> str:
        """What the heartbeat raises: the clock guard's alarm and the bus's (another session
        in this service's role, replies from a session that holds no claim)."""
        return "; ".join(a for a in (self.clock.alarm, self.bus.alarm_text()) if a)

    def servers(self) -> list[str]:
        """The services of the wiring table this service calls."""
        found = set()
        for port in self.ports:
            if port.kind == "call":
                with contextlib.suppress(LookupError):
                    found.add(server_of(port.key))
        return sorted(found - {self.name})

    def claim_wait_s(self) -> float:
        """How long a starting service waits for an earlier session's claim on its role to
        go [s]: a killed predecessor's session lingers until the router's lease ends."""
        return 2.0 * self.config.bus.lease_ms / 1000.0 + 1.0

    def state_path(self, *parts: str) -> Path:
        """A file of this service's durable state: its directory is the owner's only (0700;
        the simulator's journal holds every true image label)."""
        path = Path(self.config.state_dir, self.config.rover_id, self.name, *parts)
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        own = Path(self.config.state_dir, self.config.rover_id, self.name)
        for d in (own, *[p for p in path.parents if own in p.parents]):
            d.chmod(0o700)
        return path

    # lifecycle -------------------------------------------------------------------------
    async def serve_forever(self) -> int:
        """configure -> active -> stopping -> stopped. Returns the process exit code."""
        code = 0
        try:
            others = await self.bus.claim(self.keys.alive(self.name), self.claim_wait_s())
            if others:
                self.log.error("started although %s still claim(s) the role", ", ".join(others))
            # know who holds the services it calls before any impostor comes
            await asyncio.gather(*(self.bus.claims(self.keys.alive(s)) for s in self.servers()))
            if self.follows_clock():
                self.clock.follow(self.subscribe(CLOCK))
            await self.start()
            for port in self.ports:
                key = self.keys.key(port.key) if port.kind == "pub" else ""
                if key and "*" not in key:
                    self.bus.declare_publisher(key)
            self.bus.declare_token(self.keys.alive(self.name))
            beats = asyncio.ensure_future(self._heartbeat())
            self._bg.add(beats)
            self.log.info("active")
            run = asyncio.ensure_future(self.run())
            stop = asyncio.ensure_future(self.stopping.wait())
            done, _ = await asyncio.wait({run, stop}, return_when=asyncio.FIRST_COMPLETED)
            if run in done:
                exc = run.exception()
                if exc is not None:
                    self.log.error("run failed: %s", exc, exc_info=exc)
                    code = 1
            else:
                run.cancel()
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await run
            stop.cancel()
        finally:
            self.log.info("stopping")
            for task in list(self._bg):
                task.cancel()
            with contextlib.suppress(Exception):
                await self.shutdown()
            await self.clock.aclose()
        return code


# -------------------------------------------------------------------------------------------
# configuration


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    for part in parts[:-1]:
        data = data.setdefault(part, {})
        if not isinstance(data, dict):
            raise ValueError(f"--set {dotted}: {part} is not a table")
    data[parts[-1]] = value


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare string


def _deep_merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def read_config_file(path: str | Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A TOML config; ``extends = "base.toml"`` (relative to the file) merges it over a base.

    Tables merge key by key, anything else (lists included) replaces the base's value, so an
    experiment file holds only what it changes (e.g. ``deploy/paper.toml``). A ``.json`` file
    is read the same way (``deploy/up.py`` writes the resolved configuration of a run as JSON).
    """
    path = Path(path).resolve()
    if path in _seen:
        raise ValueError(f"config {path} extends itself (through {_seen[-1].name})")
    with open(path, "rb") as fh:
        doc = json.load(fh) if path.suffix == ".json" else tomllib.load(fh)
    base = doc.pop("extends", None)
    if base is None:
        return doc
    if not isinstance(base, str):
        raise ValueError(f"config {path}: extends must be a file name, got {base!r}")
    return _deep_merge(read_config_file(path.parent / base, (*_seen, path)), doc)


def apply_overrides(doc: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """``["a.b=1", 'c="x"']`` applied to a copy of ``doc`` (dotted keys, TOML literal values)."""
    out = copy.deepcopy(doc)
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"override {item!r} is not key=value")
        _set_dotted(out, key.strip(), _parse_value(value.strip()))
    return out


def load_config(
    config_type: type[C],
    section: str,
    path: str | Path | None = None,
    overrides: list[str] | None = None,
) -> C:
    """``[common]`` + ``[<section>]`` of a TOML file, then ``key=value`` overrides."""
    data: dict[str, Any] = {}
    if path is not None:
        doc = read_config_file(path)
        data = _deep_merge(doc.get("common", {}), doc.get(section, {}))
    return config_type.model_validate(apply_overrides(data, overrides or []))


class _Formatter(logging.Formatter):
    """``<mission-free wall time> LEVEL service/logger: message`` — one line per event."""

    def __init__(self, service: str) -> None:
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        stamp = time.strftime("%H:%M:%S", time.localtime(record.created))
        msg = record.getMessage()
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        return f"{stamp}.{int(record.msecs):03d} {record.levelname:<7} {record.name}: {msg}"


def setup_logging(service: str, level: str) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(service))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


def build_arg_parser(name: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"python -m {name}",
        description=description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config",
        default=str(DEFAULT_CONFIG),
        help="TOML config: [common] plus one table per service (default: %(default)s)",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set bus.connect='[\"tcp/10.0.0.2:7447\"]'",
    )
    parser.add_argument("--rover-id", help="shortcut for --set rover_id=ID")
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="router endpoint (repeatable)"
    )
    parser.add_argument("--log-level", help="DEBUG, INFO, WARNING, ERROR")
    add_security_arguments(parser, default_pki=None)
    return parser


def add_security_arguments(
    parser: argparse.ArgumentParser, default_pki: str | None = "runs/pki"
) -> None:
    """``--pki DIR`` and ``--insecure``, the same on every service and tool (docs/security.md)."""
    parser.add_argument(
        "--pki",
        metavar="DIR",
        default=default_pki,
        help="the deployment's credentials directory"
        + (f" (default: {default_pki})" if default_pki else " (bus.security.pki_dir)"),
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="no authentication: plain tcp, no access control (an explicit opt-out)",
    )


def config_from_args(cls: type[Service], args: argparse.Namespace) -> ServiceConfig:
    overrides = list(args.overrides)
    if args.rover_id:
        overrides.append(f"rover_id={args.rover_id!r}".replace("'", '"'))
    if args.connect:
        overrides.append("bus.connect=[" + ", ".join(f'"{e}"' for e in args.connect) + "]")
    if args.log_level:
        overrides.append(f'log_level="{args.log_level}"')
    if args.pki:
        overrides.append(f"bus.security.pki_dir={json.dumps(str(args.pki))}")
    if args.insecure:
        overrides.append('bus.security.mode="insecure"')
    path = args.config if args.config and os.path.exists(args.config) else None
    if args.config and path is None and args.config != str(DEFAULT_CONFIG):
        raise SystemExit(f"config file not found: {args.config}")
    return load_config(cls.config_type, cls.name, path, overrides)


async def _amain(cls: type[Service], config: ServiceConfig) -> int:
    loop = asyncio.get_running_loop()
    async with Bus(config.bus, role=cls.name, rover=config.rover_id) as bus:
        service = cls(config, bus)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, service.stopping.set)
        service.log.info("configured (rover %s, router %s)", config.rover_id, config.bus.connect)
        code = await service.serve_forever()
    logging.getLogger(cls.name).info(
        "stopped (%.1f s wall, %.1f s cpu)", time.monotonic() - _T_START, time.process_time()
    )
    return code


def run_service(cls: type[Service], argv: list[str] | None = None) -> int:
    """Parse the command line, run the service, return the exit code."""
    doc = (sys.modules[cls.__module__].__doc__ or cls.__doc__ or "").strip()
    parser = build_arg_parser(cls.__module__.rsplit(".", 1)[0], doc)
    args = parser.parse_args(argv)
    try:
        config = config_from_args(cls, args)
    except (ValueError, OSError, tomllib.TOMLDecodeError) as exc:
        print(f"{cls.name}: bad configuration: {exc}", file=sys.stderr)
        return 2
    setup_logging(cls.name, config.log_level)
    try:
        return asyncio.run(_amain(cls, config))
    except SecurityError as exc:
        logging.getLogger(cls.name).error("cannot join the bus: %s", exc)
        return 2
    except KeyboardInterrupt:
        return 130
