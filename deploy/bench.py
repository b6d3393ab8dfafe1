"""Benchmarks: ``python -m deploy.bench {bus,sim,planners,perception,mission,study,intake,record}``.

Each prints ONE JSON object on stdout (progress goes to stderr). Targets are stated in the
output next to the figures; the benchmarks measure, they do not assert.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import sys
import time

BENCHES = {
    "bus": "deploy.benchmarks.bus",
    "sim": "deploy.benchmarks.sim",
    "planners": "deploy.benchmarks.planners",
    "perception": "deploy.benchmarks.perception",
    "mission": "deploy.benchmarks.mission",
    "study": "deploy.benchmarks.study",
    "intake": "deploy.benchmarks.intake",
    "record": "deploy.benchmarks.record",
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("name", choices=sorted(BENCHES), help="which benchmark to run")
    parser.add_argument(
        "options", nargs=argparse.REMAINDER, help="the benchmark's own flags (e.g. bus --secure)"
    )
    args = parser.parse_args(argv)
    try:
        module = importlib.import_module(BENCHES[args.name])
    except ModuleNotFoundError as exc:
        print(f"bench {args.name}: not available ({exc})", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    takes_flags = "argv" in inspect.signature(module.run).parameters
    if args.options and not takes_flags:
        parser.error(f"bench {args.name} takes no options: {' '.join(args.options)}")
    result = module.run(args.options) if takes_flags else module.run()
    result["bench"] = args.name
    result["bench_wall_s"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(result, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
