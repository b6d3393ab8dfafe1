"""Benchmarks: ``python -m deploy.bench PART`` (all, bus, sim, planners, perception, mission,
scaling, study, intake, record, flood, profile).

Each part prints ONE JSON object on stdout (progress and a table of its ratios go to stderr) in
the common shape of `deploy.benchmarks.report`: the project's figures, the same work done by
the bare library measured in the same run (``raw``), and the ratios with their goals. The
benchmarks measure, they do not assert. ``--quick`` (every part but study) repeats less.

``all`` runs bus, sim, planners, perception and mission, one process each, and writes one JSON
(``--out``, default ``runs/bench/all-<UTC time>.json``) with every ratio, the raw figures (the
machine's calibration) and the peak RSS of every service of the mission.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import inspect
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

BENCHES = {
    "bus": "deploy.benchmarks.bus",
    "sim": "deploy.benchmarks.sim",
    "planners": "deploy.benchmarks.planners",
    "perception": "deploy.benchmarks.perception",
    "mission": "deploy.benchmarks.mission",
    "scaling": "deploy.benchmarks.scaling",
    "study": "deploy.benchmarks.study",
    "intake": "deploy.benchmarks.intake",
    "record": "deploy.benchmarks.record",
    "flood": "deploy.benchmarks.flood",
    "profile": "deploy.benchmarks.profile",  # py-spy of every process of one mission
}
ALL_PARTS = ("bus", "sim", "planners", "perception", "mission")
REPO = Path(__file__).resolve().parents[1]


def run_all(quick: bool, out: Path | None) -> dict[str, Any]:
    """Every part of `ALL_PARTS` in its own process; one combined result (module docstring)."""
    started = dt.datetime.now(dt.UTC)
    result: dict[str, Any] = {
        "date": started.strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": "python -m deploy.bench all" + (" --quick" if quick else ""),
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "load_avg_at_start": os.getloadavg(),
        },
        "ratios": {},
        "calibration": {},
        "peak_rss_mb": {},
        "parts": {},
        "failed": {},
    }
    for part in ALL_PARTS:
        print(f"bench all: {part} ...", file=sys.stderr, flush=True)
        cmd = [sys.executable, "-m", "deploy.bench", part, *(["--quick"] if quick else [])]
        proc = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
        try:
            rep = json.loads(proc.stdout.strip().splitlines()[-1])
        except (json.JSONDecodeError, IndexError):
            result["failed"][part] = f"exit {proc.returncode}, no JSON on stdout"
            continue
        result["parts"][part] = rep
        result["calibration"][part] = rep.get("raw", {})
        for name, r in rep.get("ratios", {}).items():
            result["ratios"][f"{part}.{name}"] = r
        if part == "mission":
            result["peak_rss_mb"] = rep.get("details", {}).get("peak_rss_mb", {})
    result["load_avg_at_end"] = os.getloadavg()
    result["wall_s"] = round((dt.datetime.now(dt.UTC) - started).total_seconds(), 1)
    if out is None:
        out = REPO / "runs" / "bench" / f"all-{started.strftime('%Y%m%dT%H%M%SZ')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1, default=float) + "\n")
    result["written_to"] = str(out)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("name", choices=["all", *sorted(BENCHES)], help="which benchmark to run")
    parser.add_argument(
        "options", nargs=argparse.REMAINDER,
        help="the benchmark's own flags (e.g. --quick; all: --quick, --out FILE)",
    )
    args = parser.parse_args(argv)
    from deploy.benchmarks.report import print_ratios

    t0 = time.perf_counter()
    if args.name == "all":
        sub = argparse.ArgumentParser(prog="python -m deploy.bench all")
        sub.add_argument("--quick", action="store_true", help="fewer repetitions, shorter mission")
        sub.add_argument("--out", type=Path, help="where to write the combined JSON")
        opts = sub.parse_args(args.options)
        result = run_all(opts.quick, opts.out)
        for rep in result["parts"].values():
            print_ratios(rep)
        if result["peak_rss_mb"]:
            print("peak RSS [MB]: " + ", ".join(
                f"{k} {v:.0f}" for k, v in sorted(result["peak_rss_mb"].items())
            ), file=sys.stderr)
        print(f"bench all: written to {result['written_to']}", file=sys.stderr)
        print(json.dumps(result, default=float))
        return 1 if result["failed"] else 0
    try:
        module = importlib.import_module(BENCHES[args.name])
    except ModuleNotFoundError as exc:
        print(f"bench {args.name}: not available ({exc})", file=sys.stderr)
        return 2
    takes_flags = "argv" in inspect.signature(module.run).parameters
    if args.options and not takes_flags:
        parser.error(f"bench {args.name} takes no options: {' '.join(args.options)}")
    result = module.run(args.options) if takes_flags else module.run()
    result["bench"] = args.name
    result["bench_wall_s"] = round(time.perf_counter() - t0, 2)
    if "ratios" in result:
        print_ratios(result)
    print(json.dumps(result, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
