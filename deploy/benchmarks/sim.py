"""Simulator benchmark: capture through the service against the bare simulator and a raw render.

A secured router runs in this process and the simulator bridge in its own (``python -m
sim_bridge``, mutual TLS, the deployment's access rules); this process asks as the executive.
In the same run:

- ``capture_ms_p50``: the wall time of a capture request over the bus (render, sky fill,
  segmentation, the truth published, encode, transfer, decode) over the mast sweep
  `sim_core.capture_angles` of the default world (seed 0);
- interleaved with it, view by view (the order alternating): ``bare_capture_ms_p50``, a
  ``Simulation.capture()`` of the same view in a bare simulator of the same world and
  configuration in this process, and ``raw_render_ms_p50``, the bare
  ``pybullet.getCameraImage`` of it (`sim_core.raw_render`);
- ``core``: `sim_core` afterwards (its own captures and the bare drive tour);
- ``drive_realtime_factor``: mission seconds per wall second of drive requests (physics only);
- ``raw_durable_append_ms_p50``, interleaved with the captures too: the bare floor of making a
  capture durable, one ``os.write`` of a capture-sized record (the image, 49 KB) and one
  ``os.fsync`` in the state directory's file system; against it ``commit_ms_mean``, the
  service's whole durable commit per request (the publication log's fsync and the checkpoint),
  parsed from its log at shutdown, a mean over every request (``checkpoint_ms_mean`` is the
  checkpoint's part alone), so the ratio is taken to the appends' mean.

The requests are named as the executive names them (``<mission>:<step>:<n>``): a drive begins a
step and the captures of a sweep of `SWEEP` views (each a slew and a capture) share one, so the
simulator's checkpoint keeps and writes the step's answers as in a mission (issue 33).

Ratios (issue 18): capture through the service / bare capture <= 1.15, bare capture / raw
render <= 1.1; issue 33: the commit per request / a bare fsynced append <= 2 (two fsyncs: the
publication log's and the checkpoint's).
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.keys import RoverKeys
from common.messages import (
    DriveReply,
    DriveRequest,
    Empty,
    Image,
    PointCameraReply,
    PointCameraRequest,
    RoverState,
)
from common.router import Router
from common.security import ensure_pki
from common.wiring import roles
from deploy.benchmarks import sim_core
from deploy.benchmarks.report import ratio, report
from sim_bridge.simulation import Simulation
from sim_bridge.world import World

REPO = Path(__file__).resolve().parents[2]
CHECKPOINTS = re.compile(r"(\d+) checkpoints in ([\d.]+) s wall \(([\d.]+) ms each\)")
COMMITS = re.compile(r"(\d+) durable commits in ([\d.]+) s wall \(([\d.]+) ms each")
ROVER = "bench"
KEYS = RoverKeys(ROVER)
#: Views per sweep: the captures that share one executive step (a mission's ~4.6 per step).
SWEEP = 5


def _rid(step: str, n: int) -> str:
    """A request id of the executive's form (``<mission>:<step>:<n>``)."""
    return f"bench:{step}:{n}"


def _durable_append(fd: int, record: bytes) -> None:
    """The bare floor of a durable commit: one write, one fsync."""
    view = memoryview(record)
    while view:
        view = view[os.write(fd, view) :]
    os.fsync(fd)


async def _measure(endpoint: str, pki: str, n_captures: int, bare: Simulation, disk: Path
                   ) -> dict[str, float]:
    """The service's captures interleaved with the bare simulator's, raw renders of the same
    view (``bare``: the same world and configuration, in this process) and bare durable
    appends (a file in ``disk``), then drives."""
    security = BusSecurity(mode="mtls", pki_dir=pki, role="executive", rover=ROVER)
    async with Bus(BusConfig(connect=[endpoint], security=security)) as bus:
        if await bus.wait_alive([KEYS.alive("sim_bridge")], timeout=60):
            raise RuntimeError("sim_bridge did not come up")
        out: dict[str, float] = {}
        angles = sim_core.capture_angles(n_captures + 2)
        timed: dict[str, list[float]] = {"service": [], "bare": [], "raw": [], "fsync": []}
        record = os.urandom(128 * 128 * 3 + 1024)  # a capture's delta: the image and a little
        fd = os.open(disk / "raw-durable.bin", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        try:
            for k, (yaw, pitch) in enumerate(angles):
                step, n = f"s{k // SWEEP}", 2 * (k % SWEEP)
                await bus.request(KEYS.point_camera, PointCameraRequest(yaw=yaw, pitch=pitch),
                                  PointCameraReply, request_id=_rid(step, n))
                bare.set_camera(yaw, pitch)
                order = ("service", "bare", "raw", "fsync")
                for part in order if k % 2 else order[::-1]:  # alternated: load hits all alike
                    t0 = time.perf_counter()
                    if part == "service":
                        await bus.request(KEYS.capture, Empty(), Image,
                                          request_id=_rid(step, n + 1))
                    elif part == "bare":
                        bare.capture()
                    elif part == "raw":
                        sim_core.raw_render(bare)
                    else:
                        _durable_append(fd, record)
                    if k >= 2:
                        timed[part].append((time.perf_counter() - t0) * 1e3)
        finally:
            os.close(fd)
        ms = timed["service"]
        out["capture_ms_p50"] = statistics.median(ms)
        out["capture_ms_max"] = max(ms)
        out["bare_capture_ms_p50"] = statistics.median(timed["bare"])
        out["raw_render_ms_p50"] = statistics.median(timed["raw"])
        out["raw_durable_append_ms_p50"] = statistics.median(timed["fsync"])
        out["raw_durable_append_ms_mean"] = statistics.fmean(timed["fsync"])
        pose = await bus.request(KEYS.pose, Empty(), RoverState)
        x, y, h = pose.x, pose.y, pose.heading
        sim_s = wall_s = dist = 0.0
        for k in range(8):
            h += math.radians(135 if k % 2 else -45)
            x, y = x + 6 * math.cos(h), y + 6 * math.sin(h)
            t0 = time.perf_counter()
            r = await bus.request(KEYS.drive, DriveRequest(x=x, y=y, timeout_s=120), DriveReply,
                                  timeout=120, request_id=_rid(f"d{k}", 0))
            wall_s += time.perf_counter() - t0
            sim_s += r.elapsed_s
            dist += r.distance_m
            x, y = r.state.x, r.state.y
        out["drive_realtime_factor"] = sim_s / wall_s
        out["drive_sim_s"] = sim_s
        out["drive_distance_m"] = dist
    return out


def run(argv: list[str] | None = None) -> dict:
    flags = set(argv or [])
    if flags - {"--quick"}:
        raise SystemExit(f"bench sim: unknown options {sorted(flags - {'--quick'})} (--quick)")
    n_captures = 20 if "--quick" in flags else 40
    with tempfile.TemporaryDirectory(prefix="bl_eto_bench_sim_") as tmp:
        pki = str(Path(tmp) / "pki")
        ensure_pki(pki, roles(), rovers=[ROVER])
        security = RouterSecurity(pki_dir=pki, rover_ids=[ROVER])
        with Router(["tls/127.0.0.1:0"], security=security) as router:
            endpoint = next(loc for loc in router.locators if "127.0.0.1" in loc)
            log_path = Path(tmp) / "sim_bridge.log"
            with log_path.open("w") as log:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "sim_bridge", "--connect", endpoint, "--rover-id",
                     ROVER, "--pki", pki, "--log-level", "INFO",
                     "--set", f'state_dir="{Path(tmp) / "state"}"'],
                    cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                )
                world_cfg, sim_cfg, time_model = sim_core.mission_sim()
                bare = Simulation(World.generate(world_cfg),
                                  sim_cfg.model_copy(update={"cache_dir": str(Path(tmp))}),
                                  time_model)
                try:
                    service = asyncio.run(_measure(endpoint, pki, n_captures, bare, Path(tmp)))
                finally:
                    bare.close()
                    proc.terminate()
                    proc.wait(timeout=10)
            text = log_path.read_text(errors="replace")
            found = CHECKPOINTS.findall(text)
            if found:  # the durable checkpoint after every request (issue 14), fsynced
                n, _wall_s, each_ms = found[-1]
                service["checkpoints"] = int(n)
                service["checkpoint_ms_mean"] = float(each_ms)
            commits = COMMITS.findall(text)
            if commits:  # the whole commit: the publication log's fsync and the checkpoint
                service["commit_ms_mean"] = float(commits[-1][2])
    print("bench sim: bare simulator ...", file=sys.stderr, flush=True)
    core = sim_core.run(n_captures=n_captures)
    figures = {
        "service_capture_ms_p50": service["capture_ms_p50"],
        "bare_capture_ms_p50": service["bare_capture_ms_p50"],
        "service_drive_realtime_factor": service["drive_realtime_factor"],
        "bare_drive_realtime_factor": core["drive_realtime_factor"],
        "bare_drive_m_per_wall_s": core["drive_m_per_wall_s"],
    }
    raw = {"raw_render_ms_p50": service["raw_render_ms_p50"],
           "raw_durable_append_ms_p50": service["raw_durable_append_ms_p50"],
           "raw_durable_append_ms_mean": service["raw_durable_append_ms_mean"]}
    ratios = {  # the three measured interleaved, view by view
        "service_capture_over_bare_capture": ratio(
            service["capture_ms_p50"], service["bare_capture_ms_p50"], "<= 1.15"
        ),
        "bare_capture_over_raw_render": ratio(
            service["bare_capture_ms_p50"], service["raw_render_ms_p50"], "<= 1.1"
        ),
        "service_capture_over_raw_render": ratio(
            service["capture_ms_p50"], service["raw_render_ms_p50"], "<= 1.27"
        ),
    }
    if "checkpoint_ms_mean" in service:
        figures["service_checkpoint_ms_mean"] = service["checkpoint_ms_mean"]
    if "commit_ms_mean" in service:
        figures["service_commit_ms_mean"] = service["commit_ms_mean"]
        ratios["service_commit_over_raw_durable_append"] = ratio(  # mean over mean
            service["commit_ms_mean"], service["raw_durable_append_ms_mean"], "<= 2"
        )
    return report("sim", figures, raw, ratios, {"service": service, "core": core})
