"""Bring up the deployment the fuzzer runs against: a secured router and the services under
test, each its own process, with the fuzzer's own credentials (`deploy.launcher.Supervisor`).

The services and their arguments come from ``deploy/deployment.toml`` and the configuration
from ``deploy/mission.toml`` as in ``deploy/up.py``, with what a fuzz run changes:

- every service restarts on failure (bounded), so one crash is counted and the run goes on;
- the link's light time is 10^9 s: nothing fuzzed into the link reaches the rover during the
  run (its inputs are fuzzed for crashes; the map server's uplink input is fuzzed directly);
- the evaluator draws no figures at mission marks (fuzzed clock ticks would cross them).
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from pathlib import Path

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity
from common.keys import RoverKeys
from common.security import ensure_pki
from deploy.launcher import REPO, Deployment, ServiceSpec, Supervisor, python_argv
from deploy.up import DEFAULT_CONFIG, DEFAULT_DEPLOYMENT, expand, resolve_config, substitutions

log = logging.getLogger("fuzz")

#: Configuration a fuzz run sets (see the module docstring).
FUZZ_OVERRIDES = [
    "common.workspace.light_time_s=1.0e9",
    "ground.prior_sent_at_s=-720.0",  # the prior stays in flight too (not at -light time)
    "evaluator.figure_minutes=[]",
]
MAX_RESTARTS = 5


@dataclass
class Connection:
    """Where the fuzzer connects and what it can see of the deployment."""

    endpoint: str
    pki: Path
    rover_id: str = "r1"
    state_dir: Path | None = None  # the services' state_dir (the map server's journal)
    logs: Path | None = None  # one <service>.log per process
    supervisor: Supervisor | None = None

    def bus_config(self, role: str) -> BusConfig:
        return BusConfig(
            connect=[self.endpoint],
            connect_timeout_ms=20_000,
            security=BusSecurity(pki_dir=str(self.pki), role=role),
        )

    @property
    def journal(self) -> Path | None:
        if self.state_dir is None:
            return None
        return self.state_dir / self.rover_id / "map_server" / "map.journal"


async def bring_up(
    out: Path,
    port: int,
    services: tuple[str, ...],
    rover_id: str = "r1",
    seed: int = 0,
    overrides: list[str] | None = None,
    ready_timeout_s: float = 120.0,
) -> Connection:
    """Start a router on 127.0.0.1:``port`` and ``services``; return once every token is up."""
    out.mkdir(parents=True, exist_ok=True)
    pki = (out / "pki").resolve()
    for what in ensure_pki(pki):
        log.info("credentials in %s: issued %s", pki, what)
    deployment = Deployment.load(DEFAULT_DEPLOYMENT)
    endpoint = f"tls/127.0.0.1:{port}"
    security = [
        'common.bus.security.mode="mtls"',
        f"common.bus.security.pki_dir={json.dumps(str(pki))}",
    ]
    names = {s.name for s in deployment.services}
    config = resolve_config(
        DEFAULT_CONFIG, [*FUZZ_OVERRIDES, *(overrides or [])], names, out, security
    )
    args = argparse.Namespace(rover_id=rover_id, seed=seed, method="bl-eto", minutes=90.0)
    subs = substitutions(args, out, endpoint, config)
    sup = Supervisor(out, echo=False)
    router = ServiceSpec(
        name="router", module="deploy.router", liveliness=False, max_restarts=2,
        args=["--listen", endpoint, "--pki", str(pki), "--rover-id", rover_id],
    )
    sup.add(router, python_argv(router.module, router.args))
    specs = []
    for spec in deployment.services:
        if spec.name not in services:
            continue
        spec = spec.model_copy(update={
            "restart": "on-failure", "max_restarts": MAX_RESTARTS, "start_after": [],
            "restart_delay_s": 0.5,
        })
        specs.append(spec)
        sup.add(spec, python_argv(spec.module, expand(spec, subs)))
    await sup.start_all()
    conn = Connection(endpoint, pki, rover_id, out / "state", out / "logs", sup)
    keys = RoverKeys(rover_id)
    async with Bus(conn.bus_config("observer")) as bus:
        missing = await bus.wait_alive([keys.alive(s.name) for s in specs], ready_timeout_s)
    if missing:
        sup.report_missing([k.rsplit("/", 1)[-1] for k in missing])
        await sup.stop_all()
        raise RuntimeError(f"not up after {ready_timeout_s:.0f} s: {', '.join(missing)}")
    log.info("deployment up: %s on %s", ", ".join(s.name for s in specs), endpoint)
    return conn


async def take_down(conn: Connection) -> None:
    if conn.supervisor is not None:
        await conn.supervisor.stop_all()


def restarts(conn: Connection) -> dict[str, int]:
    """How often the supervisor restarted each service (its own deployment only)."""
    if conn.supervisor is None:
        return {}
    return {name: c.restarts for name, c in conn.supervisor.children.items() if c.restarts}


def exits(conn: Connection) -> dict[str, int | None]:
    """Exit codes of processes that are not running (its own deployment only)."""
    if conn.supervisor is None:
        return {}
    out: dict[str, int | None] = {}
    for name, child in conn.supervisor.children.items():
        if child.proc is not None and child.proc.returncode is not None:
            out[name] = child.proc.returncode
    return out


def repo_path(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)

