"""Simulator benchmark through the service: capture latency and driving real-time factor.

A router runs in this process and the simulator bridge in its own (``python -m sim_bridge``);
``capture_ms_p50`` is the wall time of a capture request over the bus (128x128 render, encode,
transfer, decode), ``drive_realtime_factor`` the mission seconds per wall second of drive
requests (physics only, no rendering). The bare-simulator figures of `sim_core` are included
under ``core``.
"""

from __future__ import annotations

import asyncio
import math
import statistics
import subprocess
import sys
import time

from common.bus import Bus, BusConfig, Router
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
from deploy.benchmarks import sim_core

KEYS = RoverKeys("bench")


async def _measure(endpoint: str) -> dict[str, float]:
    async with Bus(BusConfig(connect=[endpoint])) as bus:
        if await bus.wait_alive([KEYS.alive("sim_bridge")], timeout=120):
            raise RuntimeError("sim_bridge did not come up")
        out: dict[str, float] = {}
        ms = []
        for k in range(42):
            yaw = math.radians(-120 + 6 * k)
            await bus.request(KEYS.point_camera, PointCameraRequest(yaw=yaw, pitch=-0.4),
                              PointCameraReply)
            t0 = time.perf_counter()
            await bus.request(KEYS.capture, Empty(), Image)
            if k >= 2:
                ms.append((time.perf_counter() - t0) * 1e3)
        out["capture_ms_p50"] = statistics.median(ms)
        out["capture_ms_max"] = max(ms)
        pose = await bus.request(KEYS.pose, Empty(), RoverState)
        x, y, h = pose.x, pose.y, pose.heading
        sim_s = wall_s = dist = 0.0
        for k in range(8):
            h += math.radians(135 if k % 2 else -45)
            x, y = x + 6 * math.cos(h), y + 6 * math.sin(h)
            t0 = time.perf_counter()
            r = await bus.request(KEYS.drive, DriveRequest(x=x, y=y, timeout_s=120), DriveReply,
                                  timeout=120)
            wall_s += time.perf_counter() - t0
            sim_s += r.elapsed_s
            dist += r.distance_m
            x, y = r.state.x, r.state.y
        out["drive_realtime_factor"] = sim_s / wall_s
        out["drive_sim_s"] = sim_s
        out["drive_distance_m"] = dist
    return out


def run() -> dict:
    with Router(["tcp/127.0.0.1:0"]) as router:
        endpoint = router.locators[0]
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge", "--connect", endpoint, "--rover-id", "bench",
             "--log-level", "WARNING"],
        )
        try:
            result = asyncio.run(_measure(endpoint))
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    result["core"] = sim_core.run()
    result["targets"] = {"capture_ms_p50": "<= 25", "drive_realtime_factor": ">= 10"}
    return result
