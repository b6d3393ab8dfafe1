"""Replay a recorded mission on Zenoh: ``python -m deploy.replay runs/<run>/mission.mcap``.

Publishes the recording's raw channels (every message the recorder heard, byte for byte, on
its own key) in the recorded order, paced by the mission clock: ``--rate R`` plays R mission
seconds per wall second (default 1), ``--fast`` as fast as the subscribers take it. Whatever
listens sees the mission again: ``python -m deploy.tap``, the ``zenoh`` CLI (``<out>/
zenoh-observer.json5``), the evaluator (``--evaluate`` runs it and writes ``<out>/report.json``
from the replay).

**Ground truth.** A recording holds none: the recorder has the observer's rights, and truth
is sealed. The replay rebuilds it from what made it: the world of the recorded seed and
configuration (``sim_bridge.world``: the same seed gives the same world), and for each
recorded image the simulator's view rendered again from the image's recorded camera pose with
the rover's body put back where it stood (`sim_bridge.truth`), labelled by the labelling rule.
It serves that truth in the simulator bridge's place: the rocks on ``truth``, each image's
``ImageTruth`` on ``image_truth`` just before the image, the DEM, the orbital regions, the
rover's pose (the latest replayed odometry) and Phi_c (the latest replayed version).

**Access.** By default the replay starts its own secured router (``--port``, credentials of
``--pki``) whose access rules are the wiring's plus a ``replay`` role granted every
publication of the wiring and those queries: one process plays every publisher, and nobody
else may. ``--insecure`` for plain tcp; ``--connect ENDPOINT`` joins a running router instead
(as ``--role``, which that router must grant what the replay sends).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.clock_guard import ClockLimits
from common.keys import RoverKeys
from common.messages import (
    DemReply,
    Empty,
    GroundTruth,
    Heartbeat,
    Image,
    Message,
    OrbitalData,
    PhiCReply,
    PhiCRequest,
    RoverState,
    decode,
)
from common.rawjson import recorded_payload
from common.requests import Unavailable
from common.router import Router
from common.security import SecurityError, ensure_pki, zenoh_client_file
from common.service import apply_overrides, load_config
from common.wiring import NODES, WATCH, Port, Role, roles
from deploy.launcher import REPO, Deployment, Supervisor, python_argv

log = logging.getLogger("replay")

REPLAY_ROLE = "replay"
#: The queries the replay answers in the simulator bridge's and the map server's place.
SERVED = ("truth", "pose", "dem", "orbital", "phi_c")
DEFAULT_DEPLOYMENT = REPO / "deploy" / "deployment.toml"
#: The followers' rate cap for a ``--fast`` replay [mission s per wall s]: no pace to bound.
REPLAY_MAX_RATE = 1e9


def replay_role() -> Role:
    """Every publication of the wiring, the services' heartbeats (``health/*``: recorded like
    the rest, so a replay carries them), the queries of `SERVED` and the liveliness watch."""
    pubs = {p.key: p for ports in NODES.values() for p in ports if p.kind == "pub"}
    pubs["health_all"] = Port("pub", "health_all", Heartbeat)
    serves = {
        p.key: p for ports in NODES.values() for p in ports if p.kind == "serve" and p.key in SERVED
    }
    return Role(
        REPLAY_ROLE,
        (*pubs.values(), *serves.values(), WATCH),
        token=False,
        doc="a recorded mission played back",
    )


# -- the recording -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Recorded:
    """What a recording says of its mission (its MCAP metadata)."""

    path: Path
    run: dict[str, Any]
    rover_id: str
    messages: int  # raw messages
    first_odometry: bytes | None

    @property
    def config(self) -> dict[str, Any]:
        return self.run.get("config") or {}


def raw_messages(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """``(key, log_time [ns], payload)`` of the raw channels, in the order recorded: each
    payload byte for byte as heard (`common.rawjson.recorded_payload` turns a raw channel's
    JSON form back into it)."""
    schemas: dict[int, dict[str, Any] | None] = {}
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            if channel.id not in schemas:
                raw = "raw_form" in channel.metadata and schema is not None
                schemas[channel.id] = json.loads(schema.data) if raw and schema else None
            got = recorded_payload(channel.topic, channel.message_encoding, channel.metadata,
                                   schemas[channel.id], message.data)
            if got is not None:
                yield got[0], message.log_time, got[1]


def read_recording(path: Path) -> Recorded:
    """The metadata and a first pass over the raw messages (count, first odometry)."""
    with open(path, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    run_json = meta.get("run", {}).get("run_json")
    if run_json is None:
        raise ValueError(f"{path}: no run metadata (run_json): not a mission recording")
    rover_id = meta.get("recording", {}).get("rover_id", "r1")
    odometry = RoverKeys(rover_id).odometry
    count, first = 0, None
    for key, _t, payload in raw_messages(path):
        count += 1
        if first is None and key == odometry:
            first = payload
    return Recorded(path, json.loads(run_json), rover_id, count, first)


def wall_delay(log_time_ns: int, t0_ns: int, wall0: float, rate: float | None, now: float) -> float:
    """Wall seconds to wait before a message recorded at ``log_time_ns`` goes out when the
    first went out at wall ``wall0`` [s] and ``rate`` mission seconds pass per wall second
    (None: no waiting)."""
    if rate is None:
        return 0.0
    return max(0.0, wall0 + (log_time_ns - t0_ns) / 1e9 / rate - now)


# -- the truth and the queries -----------------------------------------------------------------


class StandIn:
    """What the replay answers in the simulator bridge's and the map server's place."""

    def __init__(self, recorded: Recorded, config_path: Path) -> None:
        from sim_bridge.service import SimBridgeConfig
        from sim_bridge.simulation import Simulation
        from sim_bridge.world import World

        seed = recorded.run.get("seed", 0)
        cfg = load_config(SimBridgeConfig, "sim_bridge", config_path, [f"world.seed={seed}"])
        self.world = World.generate(cfg.world)
        self.sim = Simulation(self.world, cfg.sim, cfg.time_model)
        self.pose: RoverState | None = (
            None if recorded.first_odometry is None else decode(recorded.first_odometry, RoverState)
        )
        self.phi_c: PhiCReply | None = None

    def close(self) -> None:
        self.sim.close()

    def image_truth(self, image: Image) -> Message:
        from sim_bridge.truth import recorded_image_truth

        return recorded_image_truth(self.sim, image)

    async def truth(self, _: Empty) -> GroundTruth:
        from sim_bridge.truth import ground_truth

        return ground_truth(self.world)

    async def orbital(self, _: Empty) -> OrbitalData:
        from sim_bridge.truth import regions

        return OrbitalData(regions=regions(self.world), size_m=self.world.size_m)

    async def dem(self, _: Empty) -> DemReply:
        heights = np.asarray(self.world.heights, dtype=float)
        return DemReply(heights=heights, size_m=self.world.size_m)

    async def pose_reply(self, _: Empty) -> RoverState:
        if self.pose is None:
            raise Unavailable("the recording holds no odometry")
        return self.pose

    async def phi_c_reply(self, _: PhiCRequest) -> PhiCReply:
        if self.phi_c is None:
            raise Unavailable("no version of Phi_c replayed yet")
        return self.phi_c


# -- the replay --------------------------------------------------------------------------------


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.replay",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("mcap", type=Path, help="a recording (<run>/mission.mcap)")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument(
        "--rate", type=float, default=1.0, help="mission seconds per wall second (default 1)"
    )
    pace.add_argument("--fast", action="store_true", help="no pacing: as fast as it goes")
    parser.add_argument(
        "--out", type=Path, help="output directory (default: runs/replay-<timestamp>)"
    )
    parser.add_argument(
        "--evaluate",
        action="store_true",
        help="run the evaluator on the replay: <out>/report.json (and figures)",
    )
    parser.add_argument(
        "--delay", type=float, default=0.0, help="wall seconds to wait before playing [s]"
    )
    parser.add_argument("--port", type=int, default=7447, help="own router's port (7447)")
    parser.add_argument(
        "--connect", metavar="ENDPOINT", help="join this running router instead of starting one"
    )
    parser.add_argument(
        "--role", default=REPLAY_ROLE, help="role to authenticate as (default: replay)"
    )
    parser.add_argument("--pki", type=Path, default=REPO / "runs" / "pki", help="credentials")
    parser.add_argument("--insecure", action="store_true", help="plain tcp, no access control")
    parser.add_argument("--logs", action="store_true", help="stream the evaluator's log")
    args = parser.parse_args(argv)
    if args.rate <= 0.0:
        parser.error("--rate must be positive")
    return args


def _bus_config(endpoint: str, args: argparse.Namespace) -> BusConfig:
    return BusConfig(
        connect=[endpoint],
        connect_timeout_ms=20_000,
        security=BusSecurity(
            mode="insecure" if args.insecure else "mtls", pki_dir=str(args.pki), role=args.role
        ),
    )


def replay_clock_limits(rate: float | None, limit: float = ClockLimits().max_rate) -> list[str]:
    """Overrides that let the followers take the replay's clock at its pace (``None``: as fast
    as it goes). Their guard caps mission time gained per wall second at the simulator's
    plausible speed (`common.clock_guard`); here the replay is the clock and its pace is the
    operator's choice: a replay paced faster than any simulator runs (``--fast`` on a fast
    machine, a large ``--rate``) is not refused as a walked clock. ``limit``: the recorded
    configuration's cap; slower paces change nothing."""
    if rate is not None and rate <= limit:
        return []
    return [f"common.clock_limits.max_rate={REPLAY_MAX_RATE if rate is None else 2.0 * rate!r}"]


def _write_run(out: Path, recorded: Recorded, endpoint: str, args: argparse.Namespace) -> Path:
    """``<out>/run.json`` as recorded (the report embeds it) and ``<out>/config.json``: the
    recorded configuration with this replay's credentials."""
    (out / "run.json").write_text(json.dumps(recorded.run, indent=1, sort_keys=True))
    doc = apply_overrides(
        recorded.config,
        [
            f"common.bus.security.mode={json.dumps('insecure' if args.insecure else 'mtls')}",
            f"common.bus.security.pki_dir={json.dumps(str(args.pki.resolve()))}",
            f"common.bus.connect=[{json.dumps(endpoint)}]",
            *replay_clock_limits(
                None if args.fast else args.rate,
                ClockLimits.model_validate(
                    recorded.config.get("common", {}).get("clock_limits", {})
                ).max_rate,
            ),
        ],
    )
    path = out / "config.json"
    path.write_text(json.dumps(doc, indent=1, sort_keys=True))
    return path


def _evaluator(sup: Supervisor, config: Path, out: Path, endpoint: str, recorded: Recorded,
               rover_id: str) -> None:
    """The evaluator as deploy/deployment.toml runs it, on this replay."""
    from deploy.up import expand

    spec = next(s for s in Deployment.load(DEFAULT_DEPLOYMENT).services if s.name == "evaluator")
    run = recorded.run
    subs = {
        "config": str(config.resolve()),
        "connect": endpoint,
        "rover_id": rover_id,
        "out": str(out.resolve()),
        "seed": str(run.get("seed")),
        "method": str(run.get("method")),
        "minutes": str(run.get("minutes")),
    }
    sup.add(spec, python_argv(spec.module, expand(spec, subs)))


async def play(bus: Bus, recorded: Recorded, stand_in: StandIn, rate: float | None,
               stop: asyncio.Event) -> int:
    """Publish every raw message in order, paced; the truth of each image just before it."""
    keys = RoverKeys(recorded.rover_id)
    sent, t0, wall0 = 0, None, 0.0
    for key, log_time, payload in raw_messages(recorded.path):
        if stop.is_set():
            break
        if t0 is None:
            t0, wall0 = log_time, time.monotonic()
        delay = wall_delay(log_time, t0, wall0, rate, time.monotonic())
        if delay > 0.0:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), delay)
        if key == keys.images:
            image = decode(payload, Image)
            truth = await asyncio.to_thread(stand_in.image_truth, image)
            bus.publish(keys.image_truth, truth)
        elif key == keys.odometry:
            stand_in.pose = decode(payload, RoverState)
        elif key == keys.phi_c_versions:
            stand_in.phi_c = decode(payload, PhiCReply)
        bus.publish_raw(key, payload)
        sent += 1
        if sent % 200 == 0:
            await asyncio.sleep(0)  # let the queries in between
            log.info("replayed %d/%d messages (mission time %.0f s)", sent, recorded.messages,
                     log_time / 1e9)
    return sent


async def run(args: argparse.Namespace) -> int:
    recorded = read_recording(args.mcap)
    rover_id = recorded.rover_id
    keys = RoverKeys(rover_id)
    out = args.out or REPO / "runs" / time.strftime("replay-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    proto = "tcp" if args.insecure else "tls"
    endpoint = args.connect or f"{proto}/127.0.0.1:{args.port}"
    router = None
    if args.connect is None:
        security = None
        if not args.insecure:
            ensure_pki(args.pki, [*roles(), REPLAY_ROLE])
            security = RouterSecurity(pki_dir=str(args.pki), rover_ids=[rover_id])
            observer = zenoh_client_file(args.pki, "observer", endpoint)
            (out / observer.name).write_text(observer.read_text())
        router = Router([endpoint], security=security, extra_roles={REPLAY_ROLE: replay_role()})
        log.info("router on %s (%s)", endpoint, "insecure" if args.insecure else "secured")
    config_path = _write_run(out, recorded, endpoint, args)
    log.info(
        "%s: %d messages, %s seed %s, %s min; rebuilding the world for its ground truth",
        args.mcap, recorded.messages, recorded.run.get("method"), recorded.run.get("seed"),
        recorded.run.get("minutes"),
    )
    stand_in = await asyncio.to_thread(StandIn, recorded, config_path)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    sup = Supervisor(out, echo=args.logs)
    code = 0
    try:
        async with Bus(_bus_config(endpoint, args)) as bus:
            bus.serve(keys.key("truth"), stand_in.truth, Empty)
            bus.serve(keys.key("pose"), stand_in.pose_reply, Empty)
            bus.serve(keys.key("dem"), stand_in.dem, Empty)
            bus.serve(keys.key("orbital"), stand_in.orbital, Empty)
            bus.serve(keys.key("phi_c"), stand_in.phi_c_reply, PhiCRequest)
            for port in replay_role().ports:
                if port.kind == "pub" and "*" not in keys.key(port.key):
                    bus.declare_publisher(keys.key(port.key))
            if args.evaluate:
                _evaluator(sup, config_path, out, endpoint, recorded, rover_id)
                await sup.start_all()
                missing = await bus.wait_alive([keys.alive("evaluator")], timeout=120.0)
                if missing:
                    log.error("the evaluator did not come up (log: %s)", out / "logs")
                    return 1
            if args.delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(stop.wait(), args.delay)
            t0 = time.monotonic()
            sent = await play(bus, recorded, stand_in, None if args.fast else args.rate, stop)
            log.info("replayed %d messages in %.1f s wall", sent, time.monotonic() - t0)
            if args.evaluate and not stop.is_set():
                ends = (stop, sup.mission_over, sup.failure)
                waits = {asyncio.ensure_future(e.wait()) for e in ends}
                await asyncio.wait(waits, timeout=600.0, return_when=asyncio.FIRST_COMPLETED)
                if not sup.mission_over.is_set():
                    log.error("the evaluator did not finish (log: %s)", out / "logs")
                    code = 1
                else:
                    log.info("report: %s", out / "report.json")
            elif stop.is_set():
                code = 130
            else:
                await asyncio.sleep(0.5)  # let the last messages leave
    finally:
        await sup.stop_all()
        stand_in.close()
        if router is not None:
            router.close()
    return code


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )
    try:
        return asyncio.run(run(args))
    except (SecurityError, ValueError, OSError) as exc:
        log.error("%s", exc)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
