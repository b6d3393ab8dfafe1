"""Study benchmark: one 6-mission study run twice, on Ray and on the plain local pool.

The study: bl-eto, fixed and random on seeds 0 and 1, `MINUTES` mission minutes each, two
missions at a time, every mission a whole ``deploy/up.py`` (router and services as processes).
Missions this short are mostly start-up (~8 of their ~10 s of wall time), which is where an
engine's overhead shows. One untimed mission first warms the file caches (without it, the
engine that runs second is ~15 % faster, whichever it is). Reports, per engine, missions per
hour over the runner's wall time (first submission to last result) and with the engine's
start-up included; Ray's start-up on its own (``ray.init`` embedded, the first empty task's
round trip, ``ray.shutdown``); and whether the two engines' reports are the same (they must
be: same seed, same mission).
"""

from __future__ import annotations

import contextlib
import logging
import sys
import tempfile
import time
from pathlib import Path

from deploy.study.runner import run_study
from deploy.study.spec import StudyFile, resolve

MINUTES = 2.0
SEEDS = [0, 1]
JOBS = 2


def _stable(report: dict) -> dict:
    return {k: v for k, v in report.items() if k != "wall_s"}


def ray_startup() -> dict:
    """Embedded Ray's own cost on this machine: init, a first (empty) task, shutdown [s]."""
    import ray

    t0 = time.perf_counter()
    ray.init(
        address="local",
        include_dashboard=False,
        logging_level=logging.ERROR,
        log_to_driver=False,
        object_store_memory=128 * 2**20,
    )
    t1 = time.perf_counter()
    ray.get(ray.remote(lambda: None).remote())
    t2 = time.perf_counter()
    ray.shutdown()
    t3 = time.perf_counter()
    return {"init_s": t1 - t0, "first_task_s": t2 - t1, "shutdown_s": t3 - t2}


def run() -> dict:
    result: dict = {
        "study": {
            "methods": ["bl-eto", "fixed", "random"],
            "seeds": SEEDS,
            "minutes": MINUTES,
            "jobs": JOBS,
            "missions": 3 * len(SEEDS),
        },
    }
    reports: dict[str, dict[str, dict]] = {}
    with tempfile.TemporaryDirectory(prefix="bl_eto_study_") as tmp:
        # untimed warm-up: whichever engine ran first would otherwise pay for cold file caches
        warm = resolve(
            StudyFile(name="warm-up", methods=["fixed"], seeds=[0], minutes=MINUTES),
            Path(tmp) / "warm-up",
        )
        with contextlib.redirect_stdout(sys.stderr):
            run_study(warm, engine="local", progress="plain", outputs=False)
        for engine in ("local", "ray"):
            spec = StudyFile(name=f"bench-{engine}", seeds=SEEDS, minutes=MINUTES, jobs=JOBS)
            study = resolve(spec, Path(tmp) / engine)
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(sys.stderr):  # stdout is for the one JSON object
                outcome = run_study(study, engine=engine, progress="plain", outputs=False)
            total = time.perf_counter() - t0
            ok = [r for r in outcome.ran if r["status"] == "ok"]
            reports[engine] = {r["key"]: _stable(r["report"]) for r in ok}
            walls = [r["wall_s"] for r in ok]
            result[engine] = {
                "missions_ok": len(ok),
                "missions_failed": len(outcome.ran) - len(ok),
                "engine_startup_s": outcome.startup_s,
                "runner_wall_s": outcome.wall_s,
                "total_wall_s": total,
                "missions_per_hour": 3600.0 * len(ok) / outcome.wall_s if outcome.wall_s else None,
                "missions_per_hour_with_startup": 3600.0 * len(ok) / total,
                "mission_wall_s_mean": sum(walls) / len(walls) if walls else None,
            }
    result["ray_startup"] = ray_startup()
    result["reports_identical"] = bool(reports["local"]) and reports["local"] == reports["ray"]
    return result
