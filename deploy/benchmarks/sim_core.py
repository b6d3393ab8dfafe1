"""Benchmark of the bare simulator (no bus): capture latency and driving realtime factor.

``run()`` builds the default world and a :class:`sim_bridge.simulation.Simulation`, then

- ``capture_ms_p50`` / ``capture_ms_p90``: wall time of ``Simulation.capture()`` at the default
  128 x 128 resolution over a sweep of mast angles (after two warm-up frames);
- ``drive_realtime_factor``: mission seconds per wall second over a closed tour of 10 m legs
  around the start (straight driving, point turns and curves, no rendering), i.e.
  sum(DriveResult.elapsed_s) / wall time of the ``drive_to`` calls.

Timings are wall-clock on a shared machine: run it on a quiet one and read the ranges, not the
third digit. ``python -m deploy.benchmarks.sim_core`` prints the dict as JSON.
"""

from __future__ import annotations

import json
import math
import tempfile
import time

import numpy as np

from sim_bridge.simulation import SimConfig, Simulation
from sim_bridge.world import World, WorldConfig


def run(seed: int = 0, n_captures: int = 40, legs: int = 8, leg_m: float = 10.0) -> dict:
    """Measure the simulator; see the module docstring. Returns a flat dict of numbers."""
    out: dict = {"seed": seed}
    t = time.perf_counter()
    world = World.generate(WorldConfig(seed=seed))
    out["world_generate_s"] = time.perf_counter() - t
    with tempfile.TemporaryDirectory(prefix="bl_eto_bench_") as cache:
        t = time.perf_counter()
        sim = Simulation(world, SimConfig(cache_dir=cache))
        out["sim_init_cold_s"] = time.perf_counter() - t
        try:
            yaws = np.radians(np.linspace(-130.0, 130.0, n_captures))
            for _ in range(2):
                sim.set_camera(0.0, math.radians(-20.0))
                sim.capture()
            ms, cpu_ms = [], []
            for k, yaw in enumerate(yaws):
                sim.set_camera(float(yaw), math.radians(-10.0 - 20.0 * (k % 3)))
                t, c = time.perf_counter(), time.process_time()
                sim.capture()
                ms.append(1e3 * (time.perf_counter() - t))
                cpu_ms.append(1e3 * (time.process_time() - c))
            out["capture_ms_p50"] = float(np.percentile(ms, 50))
            out["capture_ms_p90"] = float(np.percentile(ms, 90))
            out["capture_cpu_ms_p50"] = float(np.percentile(cpu_ms, 50))

            # A closed tour: legs at headings turning by 135 deg, so it mixes point turns,
            # curves and straight driving, staying near the start.
            start = sim.pose()
            x, y, heading = start.x, start.y, start.heading
            sim_s = wall_s = cpu_s = dist = 0.0
            reached = 0
            for k in range(legs):
                heading += math.radians(135.0 if k % 2 else -60.0)
                x = min(max(x + leg_m * math.cos(heading), 5.0), world.size_m - 5.0)
                y = min(max(y + leg_m * math.sin(heading), 5.0), world.size_m - 5.0)
                t, c = time.perf_counter(), time.process_time()
                r = sim.drive_to(x, y)
                wall_s += time.perf_counter() - t
                cpu_s += time.process_time() - c
                sim_s += r.elapsed_s
                dist += r.distance_m
                reached += int(r.reached)
            out["drive_sim_s"] = sim_s
            out["drive_wall_s"] = wall_s
            out["drive_distance_m"] = dist
            out["drive_legs_reached"] = f"{reached}/{legs}"
            out["drive_cpu_s"] = cpu_s
            out["drive_realtime_factor"] = sim_s / wall_s
            out["drive_realtime_factor_cpu"] = sim_s / cpu_s
        finally:
            sim.close()
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
