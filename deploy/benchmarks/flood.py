"""Connection flood (issue 28, item 6): how long a new authenticated session takes to join a
secured router while connections that never send a TLS byte arrive.

``python -m deploy.bench flood [--pattern held|churn|closed] [--idle N] [--seconds S]
[--limits project|zenoh]``. A secured router runs in this process with the project's
`RouterLimits` (or zenoh's defaults); an observer session joins first; then the flood:

- ``held`` (the issue's attack): ``--idle`` plain TCP connections opened at once and kept;
- ``churn``: the same, and each one the router drops is opened again at once;
- ``closed``: ``--idle`` connections opened and closed at once (nothing kept).

For ``--seconds`` after that, a session as ``sim_bridge`` joins again and again; a join counts
from the start of ``Bus.open`` until the observer hears the newcomer's first message, and one
not done in ``TIMEOUT_S`` counts as failed. Reported: the baseline join before the flood, every
join under it (its start [s after the flood] and duration), the longest, and how long the
router keeps one idle connection. The check of the issue: every join within 5 s.

What it shows with zenoh 1.10.2 (docs/security.md): zenoh's TLS listener sleeps 100 ms after
each failed handshake, so N such connections stop every new session for N x 100 ms, when their
handshake times out (held) or at once (closed).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import selectors
import socket
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from common.bus import Bus
from common.bus_config import (
    ZENOH_DEFAULT_LIMITS,
    BusConfig,
    BusSecurity,
    RouterLimits,
    RouterSecurity,
)
from common.keys import RoverKeys
from common.messages import Heartbeat
from common.router import Router
from common.security import ensure_pki

KEYS = RoverKeys("r1")
JOIN_LIMIT_S = 5.0  # the check
TIMEOUT_S = 20.0  # one join given up on [s]


class IdleFlood:
    """``n`` TCP connections to ``(host, port)`` that never send a byte, kept open from a
    thread; with ``churn`` each one the far end closes is opened again at once."""

    def __init__(self, host: str, port: int, n: int, churn: bool = True) -> None:
        self.address, self.n, self.churn = (host, port), n, churn
        self.reopened = 0
        self._sel = selectors.DefaultSelector()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="idle-flood", daemon=True)

    def _open(self) -> None:
        sock = socket.create_connection(self.address, timeout=5.0)
        sock.setblocking(False)
        self._sel.register(sock, selectors.EVENT_READ)

    def __enter__(self) -> IdleFlood:
        for _ in range(self.n):
            self._open()
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            for key, _ in self._sel.select(timeout=0.1):
                sock = key.fileobj
                assert isinstance(sock, socket.socket)
                try:
                    data = sock.recv(4096)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError:
                    data = b""
                if not data:  # dropped by the router
                    self._sel.unregister(sock)
                    sock.close()
                    if self.churn and not self._stop.is_set():
                        self.reopened += 1
                        self._open()

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        for key in list(self._sel.get_map().values()):
            key.fileobj.close()  # type: ignore[union-attr]
        self._sel.close()


def idle_drop_s(host: str, port: int, timeout_s: float = 30.0) -> float:
    """How long the router keeps one connection that sends nothing [s] (``timeout_s`` if it
    keeps it longer)."""
    t0 = time.monotonic()
    with socket.create_connection((host, port), timeout=timeout_s) as sock:
        try:
            sock.recv(1)
        except TimeoutError:
            pass
    return time.monotonic() - t0


def _config(endpoint: str, pki: Path, role: str) -> BusConfig:
    return BusConfig(
        connect=[endpoint],
        connect_timeout_ms=int(TIMEOUT_S * 1000),
        lease_ms=1000,
        security=BusSecurity(pki_dir=str(pki), role=role),
    )


async def join_s(endpoint: str, pki: Path, heard: asyncio.Queue[int]) -> float:
    """Open a session as ``sim_bridge`` and publish its heartbeat until the observer hears it:
    the wall time from the start of ``Bus.open`` [s]; `TIMEOUT_S` if not done by then."""
    t0 = time.monotonic()
    try:
        async with Bus(_config(endpoint, pki, "sim_bridge")) as bus:
            seq = time.monotonic_ns() % 1_000_000_000
            while time.monotonic() - t0 < TIMEOUT_S:
                bus.publish(
                    KEYS.health("sim_bridge"),
                    Heartbeat(service="sim_bridge", seq=seq, loop_lag_ms=0.0, uptime_s=0.0),
                )
                try:
                    while await asyncio.wait_for(heard.get(), 0.05) != seq:
                        pass
                    return time.monotonic() - t0
                except TimeoutError:
                    continue
    except Exception:  # zenoh: "Unable to connect ... Timeout!"
        pass
    return TIMEOUT_S


async def _measure(
    endpoint: str, pki: Path, pattern: str, idle: int, seconds: float
) -> dict[str, Any]:
    host, _, port = endpoint.removeprefix("tls/").rpartition(":")
    heard: asyncio.Queue[int] = asyncio.Queue()
    async with Bus(_config(endpoint, pki, "observer")) as observer:
        sub = observer.subscribe(KEYS.health("sim_bridge"), Heartbeat)

        async def _listen() -> None:
            async for _key, beat in sub:
                heard.put_nowait(beat.seq)

        listener = asyncio.ensure_future(_listen())
        baseline = await join_s(endpoint, pki, heard)
        joins: list[tuple[float, float]] = []
        with contextlib.ExitStack() as stack:
            if pattern == "closed":
                for _ in range(idle):
                    socket.create_connection((host, int(port)), timeout=5.0).close()
            else:
                stack.enter_context(IdleFlood(host, int(port), idle, pattern == "churn"))
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                start = time.monotonic() - t0
                joins.append((round(start, 2), round(await join_s(endpoint, pki, heard), 3)))
        listener.cancel()
        drop = await asyncio.to_thread(idle_drop_s, host, int(port))
    longest = max(j for _, j in joins)
    return {
        "baseline_join_s": round(baseline, 3),
        "joins": joins,
        "join_median_s": round(statistics.median(j for _, j in joins), 3),
        "join_max_s": longest,
        "failed_joins": sum(j >= TIMEOUT_S for _, j in joins),
        "idle_connection_dropped_after_s": round(drop, 2),
        "all_within_limit": longest <= JOIN_LIMIT_S,
    }


def measure(
    pki: Path, limits: RouterLimits, pattern: str, idle: int, seconds: float
) -> dict[str, Any]:
    """One flood against a secured router with ``limits`` on a free port."""
    security = RouterSecurity(pki_dir=str(pki), rover_ids=[KEYS.rover_id])
    with Router(["tls/127.0.0.1:0"], security=security, limits=limits) as router:
        endpoint = next(loc for loc in router.locators if loc.startswith("tls/127.0.0.1:"))
        return asyncio.run(_measure(endpoint, pki, pattern, idle, seconds))


def run(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m deploy.bench flood")
    parser.add_argument("--pattern", choices=["held", "churn", "closed"], default="held")
    parser.add_argument("--idle", type=int, default=400, help="connections (default 400)")
    parser.add_argument(
        "--seconds", type=float, default=60.0,
        help="how long to keep joining after the flood (default 60: past the handshake "
        "timeout and what follows it)",
    )
    parser.add_argument("--limits", choices=["project", "zenoh"], default="project")
    parser.add_argument("--quick", action="store_true", help="--pattern closed --idle 50, 8 s")
    args = parser.parse_args(argv or [])
    if args.quick:
        args.pattern, args.idle, args.seconds = "closed", 50, 8.0
    limits = RouterLimits() if args.limits == "project" else ZENOH_DEFAULT_LIMITS
    result: dict[str, Any] = {
        "pattern": args.pattern,
        "idle": args.idle,
        "seconds": args.seconds,
        "limits": {args.limits: limits.model_dump()},
    }
    with tempfile.TemporaryDirectory(prefix="bl_eto_flood_") as tmp:
        pki = Path(tmp) / "pki"
        ensure_pki(pki)
        result.update(measure(pki, limits, args.pattern, args.idle, args.seconds))
    result["targets"] = {"join_max_s": f"<= {JOIN_LIMIT_S}"}
    return result


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(sys.argv[1:])))
