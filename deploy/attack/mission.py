"""Runs the missions of an attack session: one clean mission and one attacked mission per
attack, each ``deploy/up.py`` on its own port and output directory, all with one PKI (made
first, by the explicit provisioning step ``python -m deploy.pki init``)."""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity
from common.keys import RoverKeys
from common.readiness import wait_ready
from deploy.attack import Attack
from deploy.attack.target import Outcome, Target

log = logging.getLogger("attack")
REPO = Path(__file__).resolve().parents[2]
ROVER = "r1"
#: Services an attack waits for before it starts: the mission is live.
LIVE = ("sim_bridge", "perception", "executive", "evaluator")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def provision(pki: Path) -> None:
    """The mission's credentials, made once before any mission starts."""
    if not (pki / "ca.pem").exists():
        subprocess.run(
            [sys.executable, "-m", "deploy.pki", "init", "--pki", str(pki)],
            cwd=REPO, check=True, capture_output=True,
        )


class Mission:
    """One ``deploy/up.py`` mission as a child process."""

    def __init__(self, out: Path, seed: int, minutes: float, pki: Path) -> None:
        self.out, self.seed, self.minutes, self.pki = out, seed, minutes, pki
        self.port = free_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.proc: asyncio.subprocess.Process | None = None

    async def start(self) -> None:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, "deploy/up.py", "--seed", str(self.seed), "--minutes",
                str(self.minutes), "--out", str(self.out), "--port", str(self.port), "--pki",
                str(self.pki), "--rover-id", ROVER, "--quiet", "--no-record"]
        self.log_path = self.out.with_name(self.out.name + ".up.log")
        with self.log_path.open("wb") as sink:
            self.proc = await asyncio.create_subprocess_exec(
                *argv, cwd=REPO, stdout=sink, stderr=subprocess.STDOUT
            )
        log.info("mission %s: up.py pid %d on port %d", self.out.name, self.proc.pid, self.port)

    async def live(self, timeout: float) -> None:
        """Until the mission's services are up (seen as the observer)."""
        deadline = time.monotonic() + timeout
        while not (self.out / "config.json").exists():
            if time.monotonic() > deadline or (self.proc and self.proc.returncode is not None):
                raise RuntimeError(f"mission {self.out} did not start: {self.tail()}")
            await asyncio.sleep(0.2)
        config = BusConfig(
            connect=[self.endpoint],
            connect_timeout_ms=int(1000 * max(1.0, deadline - time.monotonic())),
            security=BusSecurity(pki_dir=str(self.pki), role="observer"),
        )
        async with Bus(config, role="observer") as bus:
            missing = await wait_ready(
                bus, RoverKeys(ROVER), LIVE, max(1.0, deadline - time.monotonic()), routes=()
            )
        if missing:
            raise RuntimeError(f"mission {self.out}: not up: {missing}; {self.tail()}")

    async def report(self, timeout: float) -> dict[str, Any]:
        """The mission's report.json once up.py has exited."""
        assert self.proc is not None
        try:
            await asyncio.wait_for(self.proc.wait(), timeout)
        except TimeoutError:
            self.proc.terminate()
            await self.proc.wait()
            raise RuntimeError(f"mission {self.out} did not end in {timeout:.0f} s") from None
        path = self.out / "report.json"
        if not path.exists():
            raise RuntimeError(f"mission {self.out}: no report.json; {self.tail()}")
        return dict(json.loads(path.read_text()))

    def stop(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.terminate()

    def tail(self) -> str:
        try:
            return self.log_path.read_text()[-2000:]
        except OSError:
            return ""


async def run_attacks(
    attacks: dict[str, Attack],
    workdir: Path,
    seed: int = 0,
    minutes: float = 2.0,
    parallel: bool = False,
    timeout_s: float = 900.0,
) -> list[Outcome]:
    """A clean mission and one attacked mission per attack of ``attacks``, all of ``seed`` and
    ``minutes``; each attack's `Outcome`. ``parallel``: every mission at once (else the clean
    one alongside the first attack, the rest one after another)."""
    pki = workdir / "pki"
    await asyncio.to_thread(provision, pki)
    clean = Mission(workdir / "clean", seed, minutes, pki)
    await clean.start()
    clean_report: asyncio.Task[dict[str, Any]] = asyncio.create_task(clean.report(timeout_s))

    async def one(name: str, attack: Attack) -> Outcome:
        mission = Mission(workdir / name, seed, minutes, pki)
        await mission.start()
        try:
            await mission.live(timeout_s)
            attacked: asyncio.Task[dict[str, Any]] = asyncio.create_task(
                mission.report(timeout_s)
            )
            target = Target(
                endpoint=mission.endpoint, pki_dir=pki, rover_id=ROVER, seed=seed,
                minutes=minutes, out=mission.out, attacked=attacked,
                clean_report=clean_report,
            )
            return await asyncio.wait_for(attack(target), timeout_s)
        except Exception as exc:  # an attack that cannot run has not passed
            log.exception("attack %s could not run", name)
            return Outcome(name, False, [f"could not run: {exc!r}"])
        finally:
            mission.stop()

    try:
        if parallel:
            return list(await asyncio.gather(*(one(n, a) for n, a in attacks.items())))
        return [await one(n, a) for n, a in attacks.items()]
    finally:
        clean.stop()
        if not clean_report.done():
            clean_report.cancel()
