"""The mission profile's grouping of sampled stacks (deploy/benchmarks/profile_stacks.py), on
hand-built stacks shaped as py-spy writes them (root first, leaf last)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from deploy.benchmarks import profile_stacks as ps

REPO = Path("/repo")
SITE = "/venv/lib/python3.11/site-packages/"
STDLIB = "/usr/lib/python3.11/"

# frames as (function, short file)
MAIN = ("<module>", "services/executive/__main__.py")
RUN_ONCE = ("BaseEventLoop._run_once", "asyncio/base_events.py")
HANDLE = ("Handle._run", "asyncio/events.py")
SELECT = ("EpollSelector.select", "selectors.py")
SERVE = ("Bus._serve", "common/bus.py")
CAPTURE_H = ("SimBridge.on_capture", "sim_bridge/service.py")
CAPTURE = ("Simulation.capture", "sim_bridge/simulation.py")
RENDER = ("Simulation.camera_image", "sim_bridge/simulation.py")
SEGMENT = ("Simulation.segment_view", "sim_bridge/simulation.py")
DRIVE = ("Simulation.drive_to", "sim_bridge/simulation.py")
TICK = ("Simulation._tick", "sim_bridge/simulation.py")
PACK = ("pack", "common/codec.py")
SAVE = ("Checkpoint.save", "common/durable.py")
NLPSOL = ("nlpsol", "casadi/casadi.py")
CONV = ("Conv2d._conv_forward", "torch/nn/modules/conv.py")
IMPORT = ("_find_and_load", "<frozen importlib._bootstrap>")
WORKER = ("_worker", "concurrent/futures/thread.py")
THREAD_RUN = ("Thread.run", "threading.py")
BOOT = ("Thread._bootstrap", "threading.py")
PLAN = ("CoarsePlanner.solve", "services/coarse_planner/planner.py")
FIGURE = ("draw_map", "services/evaluator/figures.py")


def stack(*frames: ps.Frame) -> Sequence[ps.Frame]:
    return list(frames)


@pytest.mark.parametrize(
    ("frames", "category"),
    [
        ((MAIN, RUN_ONCE, SELECT), "asyncio idle"),
        ((MAIN, RUN_ONCE, HANDLE, SERVE, CAPTURE_H, CAPTURE, RENDER), "render"),
        ((MAIN, RUN_ONCE, HANDLE, SERVE, CAPTURE_H, CAPTURE, SEGMENT),
         "capture beyond the raw render"),
        ((BOOT, WORKER, DRIVE, TICK), "physics"),
        # the checkpoint below the handler is IO, the reply's encoding msgpack, though both run
        # below common/bus.py
        ((MAIN, RUN_ONCE, HANDLE, SERVE, CAPTURE_H, SAVE), "fsync/IO"),
        ((MAIN, RUN_ONCE, HANDLE, SERVE, CAPTURE_H, PACK), "msgpack encode/decode"),
        ((MAIN, RUN_ONCE, HANDLE, SERVE), "zenoh (bus)"),
        ((BOOT, WORKER, PLAN, NLPSOL), "IPOPT/CasADi"),
        ((MAIN, RUN_ONCE, HANDLE, CONV), "torch inference"),
        # importing torch runs torch's code: start-up, not inference
        ((MAIN, IMPORT, ("<module>", "torch/__init__.py")), "start-up: imports"),
        ((BOOT, WORKER), "thread idle"),
        ((BOOT, THREAD_RUN), "native thread (zenoh callbacks)"),
        ((MAIN, RUN_ONCE, HANDLE, SERVE, FIGURE), "other Python"),
        ((), "no Python frame"),
    ],
)
def test_a_sample_is_named_by_the_first_rule_that_matches(
    frames: tuple[tuple[str, str], ...], category: str
) -> None:
    assert ps.classify(stack(*frames)) == category
    assert category in ps.CATEGORIES


def test_leaf_rules_look_at_the_leaf_only() -> None:
    # a worker's _worker frame above running code is not idle; the code is
    assert ps.classify(stack(BOOT, WORKER, PLAN)) == "other Python"
    # a select that is not the leaf does not make the sample idle
    assert ps.classify(stack(MAIN, SELECT, FIGURE)) == "other Python"


def test_the_bus_is_only_the_innermost_project_frame() -> None:
    # stdlib below bus code is still the bus's work; project code below it is not
    ssl_write = ("SSLSocket.write", "ssl.py")
    assert ps.classify(stack(MAIN, RUN_ONCE, HANDLE, SERVE, ssl_write)) == "zenoh (bus)"
    assert ps.classify(stack(MAIN, RUN_ONCE, HANDLE, SERVE, PLAN)) == "other Python"


def test_short_file_strips_the_machine_prefix() -> None:
    assert ps.short_file(SITE + "torch/nn/modules/conv.py", REPO) == "torch/nn/modules/conv.py"
    assert ps.short_file("/repo/sim_bridge/simulation.py", REPO) == "sim_bridge/simulation.py"
    assert ps.short_file(STDLIB + "asyncio/events.py", REPO) == "asyncio/events.py"
    assert ps.short_file("<frozen runpy>", REPO) == "<frozen runpy>"


def test_summary_adds_seconds_by_category_and_ranks_own_and_total_time() -> None:
    samples = (
        [(stack(MAIN, RUN_ONCE, SELECT), 0.05)] * 6
        + [(stack(MAIN, RUN_ONCE, HANDLE, SERVE, CAPTURE_H, CAPTURE, RENDER), 0.05)] * 3
        + [(stack(MAIN, RUN_ONCE, HANDLE, SERVE, FIGURE), 0.05)] * 1
    )
    s = ps.summarise_samples(samples)
    assert s["sampled_s"] == pytest.approx(0.5)
    assert s["by_category_s"] == pytest.approx(
        {"asyncio idle": 0.3, "render": 0.15, "other Python": 0.05})
    assert s["busy_s"] == pytest.approx(0.2)  # idle left out
    assert s["other_python_by_file_s"] == pytest.approx({"services/evaluator/figures.py": 0.05})
    own = s["top_own"]
    assert own[0]["function"] == ps.label(SELECT) and own[0]["category"] == "asyncio idle"
    assert own[1]["function"] == ps.label(RENDER) and own[1]["s"] == pytest.approx(0.15)
    total = {r["function"]: r["s"] for r in s["top_total"]}
    assert total[ps.label(MAIN)] == pytest.approx(0.5)  # on every stack
    assert total[ps.label(RUN_ONCE)] == pytest.approx(0.5)
    assert total[ps.label(SERVE)] == pytest.approx(0.2)
    # a frame twice on one stack (recursion) counts once for that sample
    rec = ps.summarise_samples([(stack(MAIN, FIGURE, FIGURE), 1.0)])
    assert {r["function"]: r["s"] for r in rec["top_total"]}[ps.label(FIGURE)] == 1.0


def speedscope(threads: dict[str, list[ps.Sample]]) -> dict[str, Any]:
    """A py-spy speedscope document of ``threads`` (full file paths, as --full-filenames)."""
    frames: list[tuple[str, str]] = []

    def index(f: tuple[str, str]) -> int:
        if f not in frames:
            frames.append(f)
        return frames.index(f)

    def full(file: str) -> str:
        return file if file.startswith("<") else str(REPO / file)

    profiles = [
        {"type": "sampled", "name": name, "unit": "seconds",
         "samples": [[index(f) for f in st] for st, _ in samples],
         "weights": [w for _, w in samples]}
        for name, samples in threads.items()
    ]
    return {"shared": {"frames": [{"name": n, "file": full(f), "line": 1} for n, f in frames]},
            "profiles": profiles}


def test_a_process_summary_keeps_its_threads_and_their_cpu() -> None:
    doc = speedscope({
        'Thread 11 "asyncio_0"': [(stack(BOOT, WORKER, DRIVE, TICK), 0.05)] * 4
        + [(stack(BOOT, WORKER), 0.05)] * 4,
        'Thread 10 "MainThread"': [(stack(MAIN, RUN_ONCE, SELECT), 0.05)] * 8,
    })
    threads = ps.speedscope_threads(doc, REPO)
    assert threads[0][1][0][0][-1] == TICK  # files shortened against the repository
    p = ps.summarise_process(threads, pid=10, threads_cpu_s={10: 0.01, 11: 0.2})
    assert p["main_thread"]["name"] == 'Thread 10 "MainThread"'  # by id, not by order
    assert p["main_thread"]["by_category_s"] == pytest.approx({"asyncio idle": 0.4})
    worker = p["threads"]['Thread 11 "asyncio_0"']
    assert worker["cpu_s"] == pytest.approx(0.2)
    assert worker["by_category_s"] == pytest.approx({"physics": 0.2, "thread idle": 0.2})
    assert p["busy_s"] == pytest.approx(0.2)
    folded = ps.collapsed(threads).splitlines()
    assert 'Thread 11 "asyncio_0";' + ";".join(
        ps.label(f) for f in (BOOT, WORKER, DRIVE, TICK)) + " 200" in folded


def test_beyond_floor_scales_by_coverage_and_takes_the_floor_off_the_simulator() -> None:
    samples: list[ps.Sample] = (
        [(stack(BOOT, WORKER, CAPTURE, RENDER), 0.05)] * 20  # 1.0 s sampled
        + [(stack(BOOT, WORKER, DRIVE, TICK), 0.05)] * 40  # 2.0 s
        + [(stack(BOOT, WORKER, FIGURE), 0.05)] * 10  # 0.5 s
        + [(stack(BOOT, WORKER), 0.05)] * 30  # idle
    )
    sim = ps.summarise_process([("Thread 1", samples)], pid=1)
    rows = ps.beyond_floor(
        {"sim_bridge": {"wall_s": 10.0, "profile": sim}},  # 5 s sampled of 10: scale 2
        floor_render_s=1.5, floor_drive_s=1.0)
    got = {r["category"]: r["s"] for r in rows}
    assert got == pytest.approx({
        "render": 2 * 1.0 - 1.5,
        "physics": 2 * 2.0 - 1.0,
        "other Python: services/evaluator/figures.py": 2 * 0.5,
    })
    assert [r["s"] for r in rows] == sorted((r["s"] for r in rows), reverse=True)
    assert all(r["scale"] == pytest.approx(2.0) for r in rows)


def test_sampling_lag_is_the_largest_reported() -> None:
    log = ("py-spy> 1.20s behind in sampling, results may be inaccurate.\n"
           "py-spy> 33.05s behind in sampling, results may be inaccurate.\n"
           "py-spy> 2.5s behind in sampling\n")
    assert ps.sampling_lag(log) == pytest.approx(33.05)
    assert ps.sampling_lag("py-spy> Wrote speedscope file") is None
