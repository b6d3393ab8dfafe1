"""What an attack gets (`Target`: a live mission and stolen credentials) and how it is judged
(`compare`: the attacked report against a clean run's)."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity
from common.keys import RoverKeys
from common.messages import ClockTick, Detection, MissionDone
from common.runinfo import outcome
from sim_bridge.world import World, WorldConfig

#: report.json sections that differ between an attacked and a clean run by design: what was
#: rejected (the forgeries), and the run's own metadata (ports, paths, mission id, git).
BY_DESIGN = ("rejected", "run")


@dataclass
class Outcome:
    """An attack's verdict: ``passed`` and why (``details``, one line each)."""

    name: str
    passed: bool
    details: list[str] = field(default_factory=list)


@dataclass
class Target:
    """A live mission under attack (`deploy.attack.mission` fills it in)."""

    endpoint: str  # the router, tls/127.0.0.1:<port>
    pki_dir: Path  # the mission's credentials: every role's key (the attacker's loot)
    rover_id: str
    seed: int
    minutes: float
    out: Path  # the attacked mission's output directory
    attacked: asyncio.Future[dict[str, Any]]  # its report.json, once the mission has ended
    clean_report: asyncio.Future[dict[str, Any]]  # a clean run's of the same seed

    @property
    def keys(self) -> RoverKeys:
        return RoverKeys(self.rover_id)

    @contextlib.asynccontextmanager
    async def session(self, role: str) -> AsyncIterator[Bus]:
        """A bus session with ``role``'s certificate and key: a compromised process of it."""
        config = BusConfig(
            connect=[self.endpoint],
            connect_timeout_ms=30_000,
            security=BusSecurity(pki_dir=str(self.pki_dir), role=role),
        )
        async with Bus(config, role=role) as bus:
            yield bus

    async def report(self) -> dict[str, Any]:
        return await self.attacked

    async def clean(self) -> dict[str, Any]:
        return await self.clean_report

    def world(self) -> World:
        """The mission's world, from its seed and configuration (the world is a function of
        the seed: what an attacker with run.json and config.json can compute)."""
        config = json.loads((self.out / "config.json").read_text())
        size = config["common"]["workspace"]["size_m"]
        world = config.get("sim_bridge", {}).get("world", {})
        return World.generate(WorldConfig(**{**world, "seed": self.seed, "size_m": size}))

    async def until(self, bus: Bus, mission_s: float) -> float:
        """Wait (on ``bus``, a role that hears the clock) until mission time reaches
        ``mission_s`` [s]; the time heard [s]."""
        async for _key, tick in bus.subscribe(self.keys.clock, ClockTick):
            if tick.mission_time_s >= mission_s:
                return tick.mission_time_s
        raise RuntimeError("the clock subscription ended")


def _key(det: Detection | dict[str, Any]) -> tuple[str, float]:
    if isinstance(det, Detection):
        return det.image_id, round(det.time_s, 6)
    return str(det["image_id"]), round(float(det["time_s"]), 6)


def compare(
    name: str,
    clean: dict[str, Any],
    attacked: dict[str, Any],
    detections: list[Detection] = (),  # type: ignore[assignment]
    summaries: list[MissionDone] = (),  # type: ignore[assignment]
) -> Outcome:
    """Pass: the attacked report equals the clean one but for `BY_DESIGN`, none of the forged
    ``detections`` is scored, and every forged detection and summary is listed as rejected.
    (Forged detections are known by image id and mission time, which the forger picks.)"""
    details: list[str] = []
    a, b = outcome(clean), outcome(attacked)
    for part in BY_DESIGN:
        a.pop(part, None)
        b.pop(part, None)
    differ = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    for k in differ:
        details.append(f"report differs in {k}: clean {str(a.get(k))[:120]} | attacked "
                       f"{str(b.get(k))[:120]}")
    forged = {_key(d) for d in detections}
    counted = [d for d in attacked.get("detections", []) if _key(d) in forged]
    if counted:
        details.append(f"{len(counted)} forged detections counted")
    rejected = attacked.get("rejected", {})
    listed = {_key(d) for d in rejected.get("detections", [])}
    unlisted = forged - listed
    if unlisted:
        details.append(f"{len(unlisted)} of {len(forged)} forged detections not listed as "
                       "rejected")
    dumped = [s.model_dump(mode="json") for s in summaries]
    heard = [r["summary"] for r in rejected.get("summaries", [])]
    missing = [s for s in dumped if s not in heard]
    if missing:
        details.append(f"{len(missing)} of {len(dumped)} forged summaries not listed as rejected")
    reasons = sorted({d["reason"] for d in rejected.get("detections", []) if _key(d) in forged}
                     | {r["reason"] for r in rejected.get("summaries", []) if r["summary"]
                        in dumped})
    passed = not details
    details.append(
        f"{len(forged)} detections and {len(dumped)} summaries forged; "
        f"rejected as: {', '.join(reasons) or '-'}; scores: "
        f"{attacked.get('rocks_found')}/{attacked.get('rocks_total')} "
        f"(strict {attacked.get('rocks_found_strict')}), clean "
        f"{clean.get('rocks_found')}/{clean.get('rocks_total')} "
        f"(strict {clean.get('rocks_found_strict')})"
    )
    return Outcome(name, passed, details)
