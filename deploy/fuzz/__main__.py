"""``python -m deploy.fuzz``: fuzz every port of the rover's services, live (issue 13).

  python -m deploy.fuzz                                  # own deployment, 10,000 per port
  python -m deploy.fuzz --per-port 200 --port 22000      # a short run
  python -m deploy.fuzz --only classify 'sub clock'      # some ports (substrings of names)
  python -m deploy.fuzz --connect tls/127.0.0.1:7447 --pki runs/pki --state-dir runs/x/state

Brings up a secured router and the services under test (or joins a running deployment with
``--connect``), draws cases for every serve and sub port from the message contracts, sends
them as each port's rightful caller or publisher, and writes ``<out>/fuzz.json`` and
``<out>/fuzz.md`` (``--report-dir`` copies them as ``report.json`` / ``report.md``). Exit code
0 when there were no findings: no crash, no unanswered request, no state change from input
that was not answered ok, no answer the contract does not allow, no repeated request id
answered differently, no traceback in a service's log.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import re
import shlex
import sys
import time
from pathlib import Path

from common import runinfo
from deploy.fuzz import deployment as dep
from deploy.fuzz.report import markdown, totals
from deploy.fuzz.runner import FuzzConfig, Fuzzer
from deploy.fuzz.tame import ADVANCE_MAX_S, DRIVE_BUDGET_S, DRIVE_NEAR_M, WITHHELD
from deploy.fuzz.targets import SERVICES, targets
from deploy.launcher import REPO

log = logging.getLogger("fuzz")
DROPPED = re.compile(r"dropped message on (\S+):")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.fuzz", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--per-port", type=int, default=10_000, help="payloads per port")
    parser.add_argument("--seed", type=int, default=0, help="hypothesis seed (default 0)")
    parser.add_argument("--only", nargs="+", default=[], metavar="NAME",
                        help="fuzz only the ports whose name contains one of these")
    parser.add_argument("--port", type=int, default=22000, help="router port of the own "
                        "deployment on 127.0.0.1 (default %(default)s)")
    parser.add_argument("--out", type=Path, help="output directory (default runs/fuzz-<time>)")
    parser.add_argument("--report-dir", type=Path, help="also write report.json and report.md "
                        "here (e.g. docs/fuzz)")
    parser.add_argument("--connect", metavar="ENDPOINT", help="join this running deployment "
                        "instead of bringing one up")
    parser.add_argument("--pki", type=Path, help="with --connect: its credentials directory")
    parser.add_argument("--state-dir", type=Path, help="with --connect: the services' state_dir "
                        "(to watch the map server's journal)")
    parser.add_argument("--rover-id", default="r1")
    parser.add_argument("--timeout", type=float, default=30.0, help="request timeout [s]")
    parser.add_argument("--batch", type=int, default=50,
                        help="invalid cases between two state checks (default %(default)s)")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE", help="configuration override of the own "
                        "deployment (as deploy/up.py --set)")
    return parser.parse_args(argv)


def _tracebacks(logs: Path | None) -> dict[str, list[str]]:
    """``{service: [the line before each traceback]}``: an exception that escaped a handler
    or killed a background task (e.g. a subscriber's listener), as the services logged it."""
    out: dict[str, list[str]] = {}
    if logs is None or not logs.is_dir():
        return out
    for path in sorted(logs.glob("*.log")):
        lines = path.read_text(errors="replace").splitlines()
        for i, line in enumerate(lines):
            if line.startswith("Traceback (most recent call last)"):
                out.setdefault(path.stem, []).append(lines[i - 1][:200] if i else "")
    return out


def _drops(logs: Path | None) -> dict[str, dict[str, int]]:
    """``{key: {service: count}}`` of the "dropped message" lines in the services' logs."""
    out: dict[str, dict[str, int]] = {}
    if logs is None or not logs.is_dir():
        return out
    for path in sorted(logs.glob("*.log")):
        for key in DROPPED.findall(path.read_text(errors="replace")):
            out.setdefault(key, {}).setdefault(path.stem, 0)
            out[key][path.stem] += 1
    return out


def notes() -> list[str]:
    return [
        "The executive is not started: it would drive the mission, and the state the probes "
        "watch, on its own. Its sub port (clock) is fuzzed with the others' subscribers.",
        f"Valid drives are tamed: budget <= {DRIVE_BUDGET_S:g} s of mission time, 80 % of the "
        f"waypoints moved within {DRIVE_NEAR_M:g} m of the rover; valid advances <= "
        f"{ADVANCE_MAX_S:g} s; classify requests get unique image ids (to trace what "
        "perception publishes). Bad values are never changed.",
        *(f"{k}: {v}." for k, v in WITHHELD.items()),
        "Own deployment: " + "; ".join(dep.FUZZ_OVERRIDES) + " (nothing fuzzed into the link "
        "reaches the rover during the run; fuzzed clock ticks cross no figure marks); every "
        f"service restarts on failure (at most {dep.MAX_RESTARTS} times).",
        "State is not observable for the planners and the subscribers other than the map "
        "server: for them crashes and unanswered requests count.",
    ]


def _git() -> str:
    rev = runinfo.git_revision(REPO)
    return (rev["revision"] or "?")[:12] + (" (dirty)" if rev["dirty"] else "")


async def amain(args: argparse.Namespace) -> int:
    out = args.out or REPO / "runs" / time.strftime("fuzz-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    chosen = [t for t in targets(args.rover_id)
              if not args.only or any(o in t.name for o in args.only)]
    if not chosen:
        log.error("no port matches %s", args.only)
        return 2
    config = FuzzConfig(per_port=args.per_port, seed=args.seed, timeout_s=args.timeout,
                        batch=args.batch)
    t0 = time.monotonic()
    if args.connect:
        if args.pki is None:
            log.error("--connect needs --pki (the deployment's credentials)")
            return 2
        conn = dep.Connection(args.connect, args.pki, args.rover_id, args.state_dir)
        fuzzer = Fuzzer(conn, config, chosen)
    else:
        fuzzer = Fuzzer(dep.Connection("", Path()), config, chosen)
        fuzzer.generate()  # while the services start
        services = tuple(s for s in SERVICES if any(s in t.services for t in chosen))
        conn = await dep.bring_up(out, args.port, services, args.rover_id,
                                  overrides=args.overrides)
        fuzzer.conn = conn
    try:
        await fuzzer.run()
    finally:
        await dep.take_down(conn)
    drops = _drops(conn.logs)
    ports = []
    for t in chosen:
        stats = fuzzer.stats[t.name]
        stats.drops_logged = drops.get(t.key, {})
        ports.append(stats.to_json())
    command = "python -m deploy.fuzz " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    report = {
        "command": command.strip(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
        "git": _git(),
        "seed": args.seed,
        "per_port": args.per_port,
        "wall_s": round(time.monotonic() - t0, 1),
        "deployment": "own" if not args.connect else f"joined {args.connect}",
        "totals": totals(ports, fuzzer.crashes),
        "crashes": fuzzer.crashes,
        "tracebacks": _tracebacks(conn.logs),
        "restarts": dep.restarts(conn),
        "notes": notes(),
        "ports": ports,
    }
    (out / "fuzz.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    (out / "fuzz.md").write_text(markdown(report))
    if args.report_dir:
        args.report_dir.mkdir(parents=True, exist_ok=True)
        (args.report_dir / "report.json").write_text(json.dumps(report, indent=1,
                                                                default=str) + "\n")
        (args.report_dir / "report.md").write_text(markdown(report))
    t = report["totals"]
    log.info("%d payloads, %d ports: %d crashes, %d unanswered, %d state changes from invalid "
             "input, %d unexpected answers, %d replay mismatches (%s)", t["payloads"],
             t["ports"], t["crashes"], t["unanswered"], t["state_changes_from_invalid_input"],
             t["unexpected_answers"], t["replay_mismatches"], out / "fuzz.json")
    findings = (t["crashes"] + t["unanswered"] + t["state_changes_from_invalid_input"]
                + t["unexpected_answers"] + t["replay_mismatches"]
                + sum(len(v) for v in report["tracebacks"].values()))
    return 0 if findings == 0 else 1


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
    logging.getLogger("hypothesis").setLevel(logging.WARNING)
    # the fuzzer's own probes hear the garbage it publishes on perception's keys
    logging.getLogger("bus").addFilter(lambda r: not r.getMessage().startswith("dropped message"))
    try:
        return asyncio.run(amain(args))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
