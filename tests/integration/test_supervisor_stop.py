"""Supervisor.stop_all leaves no process behind: not one a restart was starting meanwhile, and
not one whose supervisor died (a study's CI run found a timed-out mission's processes alive
after its up.py had returned)."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

from deploy.launcher import ServiceSpec, Supervisor
from tests.support.patience import patient
from tests.support.processes import processes

SLEEPER = "import time; time.sleep(600)"


def alive_with(marker: str) -> list[int]:
    """Pids of the live (not zombie) processes whose command line holds ``marker``."""
    return [pid for pid, _, cmd in processes() if marker in cmd and pid != os.getpid()]


def spec(name: str) -> ServiceSpec:
    return ServiceSpec(name=name, module="unused", liveliness=False, heartbeat=False)


async def gone(marker: str, timeout_s: float = 10.0) -> list[int]:
    """The processes with ``marker`` still alive after up to ``timeout_s`` (scaled for a busy
    machine: a guard that had not yet started Python when its parent died takes its start-up
    to see it and exit)."""
    deadline = time.monotonic() + patient(timeout_s)
    while alive_with(marker) and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    return alive_with(marker)


async def test_a_process_being_started_when_stop_all_begins_is_stopped_too(tmp_path: Path) -> None:
    marker = f"bleto-late-{uuid.uuid4().hex}"
    sup = Supervisor(tmp_path, echo=False)
    early = sup.add(spec("early"), [sys.executable, "-c", SLEEPER, marker])
    late = sup.add(spec("late"), [sys.executable, "-c", SLEEPER, marker])
    await sup._start(early)
    starting = asyncio.ensure_future(sup._start(late))  # a restart or deferred start in flight
    await asyncio.sleep(0)  # it has forked and waits for its pipes: `late.proc` is not set yet
    assert late.proc is None
    await sup.stop_all(grace_s=2.0)
    await starting
    assert await gone(marker) == [], "a process started during stop_all was left running"


def test_services_stop_when_their_supervisor_is_killed(tmp_path: Path) -> None:
    """SIGKILL of the supervising process (up.py) reaches no handler: the kernel's parent-death
    signal, armed by deploy.guard, stops its services anyway."""
    marker = f"bleto-orphan-{uuid.uuid4().hex}"
    program = f"""
import asyncio, os, sys
from pathlib import Path
from deploy.launcher import ServiceSpec, Supervisor

async def main():
    sup = Supervisor(Path({str(tmp_path)!r}), echo=False)
    for name in ("a", "b"):
        sup.add(ServiceSpec(name=name, module="unused", liveliness=False, heartbeat=False),
                [sys.executable, "-c", {SLEEPER!r}, os.environ["MARKER"]])
    await sup.start_all()
    print("started", flush=True)
    await asyncio.sleep(600)

asyncio.run(main())
"""
    script = tmp_path / "supervisor.py"  # the marker only in the services' command lines
    script.write_text(program)
    repo = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen(
        [sys.executable, str(script)],
        cwd=repo,
        env={**os.environ, "MARKER": marker, "PYTHONPATH": str(repo)},
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "started"
        deadline = time.monotonic() + patient(30)
        while len(alive_with(marker)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(alive_with(marker)) == 2
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        left = asyncio.run(gone(marker))
        assert left == [], "services outlived their killed supervisor"
    finally:
        proc.kill()
        for pid in alive_with(marker):
            os.kill(pid, signal.SIGKILL)
