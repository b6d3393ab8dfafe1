"""The router's audit trail (issue 28, item 7) on a real router process: ``python -m
deploy.router --audit-log FILE`` writes a denied operation with its subject, key and action, and
a refused handshake, and nothing for what is allowed."""

from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path
from typing import Any

from common.bus import Bus
from common.keys import RoverKeys
from common.messages import ClockTick, Heartbeat
from common.security import SecurityError, credentials, ensure_pki, probe
from tests.conftest import ServiceProcess, config_as

K = RoverKeys("r1")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _records(path: Path, want: int, timeout: float = 10.0) -> list[dict[str, Any]]:
    deadline = time.monotonic() + timeout
    while True:
        lines = path.read_text().splitlines() if path.exists() else []
        if len(lines) >= want or time.monotonic() > deadline:
            return [json.loads(line) for line in lines]
        await asyncio.sleep(0.1)


async def test_a_denied_put_and_a_refused_handshake_are_in_audit_log(
    pki: Path, tmp_path: Path
) -> None:
    endpoint = f"tls/127.0.0.1:{_free_port()}"
    audit = tmp_path / "logs" / "audit.log"
    pki = tmp_path / "pki"  # identities of rover r1, the rover this router carries
    ensure_pki(pki, ["perception"], rovers=["r1"])
    router = ServiceProcess(
        "deploy.router",
        ["--listen", endpoint, "--pki", str(pki), "--rover-id", "r1", "--audit-log", str(audit)],
        tmp_path / "router.log",
    )
    try:
        # perception's credentials, used for the simulator's clock: denied at the router
        async with Bus(config_as(endpoint, pki, "perception")) as perception:
            perception.publish(K.clock, ClockTick(mission_time_s=1e4))
            perception.publish(K.health("perception"), Heartbeat(
                service="perception", seq=0, loop_lag_ms=0.0, uptime_s=0.0))  # its own: allowed
            got = await _records(audit, 1)
        ensure_pki(tmp_path / "rogue", ["executive"])
        try:
            await asyncio.to_thread(probe, endpoint, credentials(tmp_path / "rogue", "executive"))
        except SecurityError:
            pass
        got = await _records(audit, len(got) + 1)
    finally:
        router.stop()
    denied = [r for r in got if r["event"] == "denied"]
    assert [(r["subject"], r["action"], r["key"]) for r in denied] == [
        ("perception.r1", "put", K.clock)
    ], router.log_path.read_text()
    assert any(r["event"] == "handshake refused" for r in got), got
    assert "router listening on" in router.log_path.read_text()  # stdout still reaches the log
