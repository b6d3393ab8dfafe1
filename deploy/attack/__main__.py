"""``python -m deploy.attack [NAME ...]``: run attacks against live missions (`deploy.attack`).

A clean mission and one attacked mission per attack (``--seed``, ``--minutes``), each by
``deploy/up.py`` under ``--workdir``; prints PASS or FAIL and the reasons per attack. Exit 0
when every attack passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import tempfile
from pathlib import Path

from deploy.attack import collect
from deploy.attack.mission import run_attacks


def main(argv: list[str] | None = None) -> int:
    attacks = collect()
    parser = argparse.ArgumentParser(
        prog="python -m deploy.attack", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="attacks: " + ", ".join(attacks),
    )
    parser.add_argument("names", nargs="*", help="attacks to run (default: all; --list)")
    parser.add_argument("--list", action="store_true", help="list the attacks and exit")
    parser.add_argument("--seed", type=int, default=0, help="world seed (default: %(default)s)")
    parser.add_argument("--minutes", type=float, default=2.0,
                        help="mission length [min] (default: %(default)s)")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="where the missions' outputs go (default: a new temp directory)")
    parser.add_argument("--parallel", action="store_true",
                        help="run every mission at once (faster, heavier)")
    args = parser.parse_args(argv)
    if args.list:
        for name, attack in attacks.items():
            print(f"{name:32s} {(attack.__doc__ or '').strip().splitlines()[0]}")
        return 0
    unknown = sorted(set(args.names) - set(attacks))
    if unknown:
        parser.error(f"unknown attacks {unknown}; --list names them")
    chosen = {n: attacks[n] for n in (args.names or attacks)}
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)-7s %(message)s",
                        datefmt="%H:%M:%S")
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="attack-"))
    outcomes = asyncio.run(run_attacks(chosen, workdir, args.seed, args.minutes, args.parallel))
    for o in outcomes:
        print(f"{'PASS' if o.passed else 'FAIL'}  {o.name}")
        for line in o.details:
            print(f"      {line}")
    print(f"missions in {workdir}")
    return 0 if all(o.passed for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
