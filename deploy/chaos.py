"""Chaos harness: a mission with processes killed and frozen on purpose, next to a clean one.

``python -m deploy.chaos --seed S --faults kill:perception@20,stop:map_server@35``

Each fault is ``kind:service@minute``: at that mission minute the service's whole process
group gets SIGKILL (``kill``) or SIGSTOP (``stop``: frozen; its liveliness token stays, only
the launcher's heartbeat watchdog can notice). ``crash:all@minute`` is the whole machine going
down: SIGKILL of up.py and of every process it started at once, then ``up.py --resume`` on the
same directory, as an operator would. ``--random N`` draws N faults over every
process, the router included (seeded by ``--seed``); ``--study --seeds 0-9`` runs one faulted
mission per seed with every process killed at least once over the study; ``--plan every-twice``
deals every process killed twice and frozen twice, and the pairs (`PAIRS`) killed and frozen
twice at once, over the study's seeds.

For every faulted mission the harness also runs (or reuses, ``--reference DIR``) the same seed
without faults, and writes ``chaos.json``: each fault (planned minute, when it was injected,
when the launcher detected it, when the service was back), the outcome of both runs (rocks
found, detections, path, images, complete), their differences, and whether any detection was
lost: every detection perception published (heard here, as the observer) must be in the map
server's journal and in the report. Mission time is the simulator's, so ideally a faulted
mission's report equals the clean one's.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import re
import signal
import socket
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, get_args

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity
from common.keys import RoverKeys
from common.messages import ClockTick, Detection, Method
from common.workspace import WORKSPACE
from deploy.launcher import REPO

#: Every process of deploy/deployment.toml, and the router.
PROCESSES = (
    "router",
    "recorder",
    "sim_bridge",
    "map_server",
    "perception",
    "coarse_planner",
    "fine_planner",
    "link",
    "ground",
    "evaluator",
    "executive",
)
OUTCOME = (
    "complete",
    "rocks_found",
    "detections_total",
    "path_length_m",
    "images",
    "false_detections",
    "coarse_steps",
    "mission_time_s",
)
STARTED = re.compile(r"started (\w+) \(pid (\d+)\)")


@dataclass
class Fault:
    kind: str  # kill | stop | crash (service "all": up.py and every process, then --resume)
    service: str
    minute: float
    injected_mission_s: float | None = None
    injected_wall_s: float | None = None
    pid: int | None = None
    detected_wall_s: float | None = None  # the launcher noticed (exit seen or watchdog kill)
    back_wall_s: float | None = None  # the service was started again
    note: str = ""

    @classmethod
    def parse(cls, text: str) -> Fault:
        try:
            kind, rest = text.split(":", 1)
            service, minute = rest.split("@", 1)
            fault = cls(kind.strip(), service.strip(), float(minute))
        except ValueError as exc:
            raise argparse.ArgumentTypeError(
                f"fault {text!r}: expected kind:service@minute"
            ) from exc
        if fault.kind not in ("kill", "stop", "crash"):
            raise argparse.ArgumentTypeError(f"fault {text!r}: kind is kill, stop or crash")
        if fault.kind == "crash":
            if fault.service != "all":
                raise argparse.ArgumentTypeError(f"fault {text!r}: a crash is crash:all@minute")
        elif fault.service not in PROCESSES:
            raise argparse.ArgumentTypeError(
                f"fault {text!r}: service is one of {', '.join(PROCESSES)}"
            )
        return fault


@dataclass
class Run:
    out: Path
    seed: int
    method: str
    minutes: float
    faults: list[Fault] = field(default_factory=list)
    exit_code: int | None = None
    wall_s: float = 0.0
    published: list[dict[str, Any]] = field(default_factory=list)  # detections heard
    log_tail: list[str] = field(default_factory=list)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def random_faults(
    rng: random.Random, services: list[str], minutes: float, stop_share: float = 0.3
) -> list[Fault]:
    """One fault per service at distinct random minutes well inside the mission; a share of
    them freezes (SIGSTOP) instead of killing."""
    times = sorted(rng.uniform(0.1 * minutes, 0.85 * minutes) for _ in services)
    return [
        Fault("stop" if rng.random() < stop_share else "kill", name, round(t, 2))
        for name, t in zip(services, times, strict=True)
    ]


#: Pairs faulted at the same instant (issue 29): the executive with the simulator (a step cut
#: in the middle on both sides), the simulator with the map server (the state a replan needs).
PAIRS: tuple[tuple[str, str], ...] = (("executive", "sim_bridge"), ("sim_bridge", "map_server"))


def every_twice_plan(
    n_missions: int, minutes: float, rng: random.Random, times: int = 2
) -> list[list[Fault]]:
    """A study's faults, mission by mission: every process of `PROCESSES` killed ``times``
    times and frozen ``times`` times, and each of `PAIRS` killed and frozen ``times`` times
    at once (both at the same minute), dealt over ``n_missions`` (each event where its
    processes were hit least, then to the mission with fewest events); within a mission the
    events fall at distinct minutes over 10-85 % of its length, in a seeded random order."""
    events: list[list[tuple[str, str]]] = []
    for _ in range(times):
        for kind in ("kill", "stop"):
            events += [[(kind, name)] for name in PROCESSES]
            events += [[(kind, a), (kind, b)] for a, b in PAIRS]
    rng.shuffle(events)
    plan: list[list[list[tuple[str, str]]]] = [[] for _ in range(n_missions)]
    for event in events:  # where these processes were hit least, then the emptiest mission
        names = {name for _, name in event}

        def load(k: int, names: set[str] = names) -> tuple[int, int, int]:
            hits = sum(1 for e in plan[k] for _, n in e if n in names)
            return hits, len(plan[k]), k

        plan[min(range(n_missions), key=load)].append(event)
    out: list[list[Fault]] = []
    for mission in plan:
        m = len(mission)
        slots = [minutes * (0.1 + 0.75 * (i + 0.5) / max(m, 1)) for i in range(m)]
        out.append(
            [
                Fault(kind, name, round(t, 2))
                for t, event in zip(slots, mission, strict=True)
                for kind, name in event
            ]
        )
    return out


def services_to_hit(k: int, n: int, rng: random.Random, study: bool) -> list[str]:
    """Which processes mission ``k`` faults: in a study, the next ``n`` of every process in
    turn (so ceil(10 / n) missions hit each at least once); alone, ``n`` drawn at random."""
    if study:
        return [PROCESSES[(k * n + i) % len(PROCESSES)] for i in range(n)]
    return rng.sample(list(PROCESSES), min(n, len(PROCESSES)))


class MissionRun:
    """One ``deploy/up.py`` mission, its pids followed from its log, its faults injected on
    the mission clock (heard as the observer)."""

    def __init__(self, run: Run, extra: list[str], pki: Path) -> None:
        self.run = run
        self.extra = extra
        self.pki = pki
        self.port = _free_port()
        self.pids: dict[str, int] = {}
        self.t0 = time.monotonic()
        self.proc: asyncio.subprocess.Process | None = None

    async def go(self) -> Run:
        run = self.run
        argv = [
            sys.executable,
            "deploy/up.py",
            "--seed",
            str(run.seed),
            "--method",
            run.method,
            "--minutes",
            str(run.minutes),
            "--out",
            str(run.out),
            "--port",
            str(self.port),
            "--pki",
            str(self.pki),
            "--quiet",
            *self.extra,
        ]
        self.proc = await asyncio.create_subprocess_exec(
            *argv,
            cwd=str(REPO),
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
            start_new_session=True,
        )
        reader = asyncio.ensure_future(self._read_log())
        faults = asyncio.ensure_future(self._inject())
        await self.proc.wait()
        crashed = [f for f in run.faults if f.kind == "crash" and f.pid is not None]
        if crashed:  # the whole machine went down: up.py --resume, as an operator would
            with contextlib.suppress(Exception):
                await asyncio.wait_for(reader, 5.0)
            crashed[0].detected_wall_s = self._now()
            resume = [  # the same port: the observer's session here reconnects by itself
                sys.executable, "deploy/up.py", "--resume", str(run.out), "--port",
                str(self.port), "--pki", str(self.pki), "--quiet",
            ]
            self.proc = await asyncio.create_subprocess_exec(
                *resume,
                cwd=str(REPO),
                stdout=asyncio.subprocess.PIPE,
                stderr=asyncio.subprocess.STDOUT,
                start_new_session=True,
            )
            crashed[0].back_wall_s = self._now()
            reader = asyncio.ensure_future(self._read_log())
            await self.proc.wait()
        run.exit_code = self.proc.returncode
        run.wall_s = time.monotonic() - self.t0
        faults.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await faults
        with contextlib.suppress(Exception):
            await asyncio.wait_for(reader, 5.0)
        return run

    def _now(self) -> float:
        return time.monotonic() - self.t0

    async def _read_log(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        async for raw in self.proc.stdout:
            line = raw.decode(errors="replace").rstrip()
            self.run.log_tail = [*self.run.log_tail, line][-40:]
            m = STARTED.search(line)
            if m:
                name, pid = m.group(1), int(m.group(2))
                for f in self.run.faults:
                    if (
                        f.service == name
                        and f.pid is not None
                        and f.pid != pid
                        and f.back_wall_s is None
                    ):
                        f.back_wall_s = self._now()
                self.pids[name] = pid
            for f in self.run.faults:
                if f.pid is None or f.detected_wall_s is not None:
                    continue
                if (
                    f"{f.service} exited with code" in line
                    or f"{f.service}: no heartbeat" in line
                    or f"{f.service}: unanswered" in line
                ):
                    f.detected_wall_s = self._now()

    async def _inject(self) -> None:
        keys = RoverKeys("r1")
        config = BusConfig(
            connect=[f"tls/127.0.0.1:{self.port}"],
            connect_timeout_ms=-1,
            security=BusSecurity(pki_dir=str(self.pki), role="observer"),
        )
        pending = sorted(self.run.faults, key=lambda f: f.minute)
        async with Bus(config) as bus:
            clock = bus.subscribe(keys.clock, ClockTick)
            detections = bus.subscribe(keys.detections, Detection)

            async def hear() -> None:
                async for _k, d in detections:
                    self.run.published.append(
                        {
                            "image_id": d.image_id,
                            "time_s": d.time_s,
                            "position": list(d.position) if d.position else None,
                        }
                    )

            listener = asyncio.ensure_future(hear())
            try:
                async for _key, tick in clock:
                    while pending and tick.mission_time_s >= pending[0].minute * 60.0:
                        self._fire(pending.pop(0), tick.mission_time_s)
                    if not pending:
                        await asyncio.Event().wait()  # keep listening to detections
            finally:
                listener.cancel()

    def _fire(self, fault: Fault, mission_s: float) -> None:
        fault.injected_mission_s, fault.injected_wall_s = mission_s, self._now()
        if fault.kind == "crash":  # kill -9 of up.py and of every process it started
            assert self.proc is not None
            fault.pid = self.proc.pid
            for group in [self.proc.pid, *self.pids.values()]:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(group, signal.SIGKILL)
            return
        pid = self.pids.get(fault.service)
        if pid is None:
            fault.note = "not running when due"
            return
        fault.pid = pid
        sig = signal.SIGKILL if fault.kind == "kill" else signal.SIGSTOP
        try:
            os.killpg(pid, sig)
        except ProcessLookupError:
            fault.note = "already gone"


def outcome(out: Path) -> dict[str, Any]:
    """The comparable outcome of a mission: from report.json (empty if there is none)."""
    try:
        report = json.loads((out / "report.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {"complete": False, "report": "missing"}
    return {k: report.get(k) for k in OUTCOME}


def ran_its_length(outcome: dict[str, Any], minutes: float) -> bool:
    """A complete report of a mission that ran its whole length (a mission the executive
    stopped early, e.g. because a service never came back, also ends with a report)."""
    t = outcome.get("mission_time_s") or 0.0
    return bool(outcome.get("complete")) and t >= 0.99 * minutes * 60.0


def journal_detections(out: Path) -> list[dict[str, Any]]:
    """The detection records of the map server's journal (every one it accepted)."""
    from common.journal import Journal

    path = next((out / "state").rglob("map.journal"), None)
    if path is None:
        return []
    return [r for r in Journal(path).replay() if r.get("kind") == "detection"]


def lost_detections(run: Run) -> dict[str, list[str]]:
    """Detections perception published that the report or the journal lacks (by image id
    and time, and by time and position)."""
    try:
        report = json.loads((run.out / "report.json").read_text())
    except (OSError, json.JSONDecodeError):
        report = {"detections": []}
    in_report = {(d["image_id"], round(d["time_s"], 6)) for d in report.get("detections", [])}
    in_journal = {round(r.get("stamp_s", -1.0), 6) for r in journal_detections(run.out)}
    lost_report, lost_journal = [], []
    for d in run.published:
        if (d["image_id"], round(d["time_s"], 6)) not in in_report:
            lost_report.append(d["image_id"])
        if d["position"] is not None and round(d["time_s"], 6) not in in_journal:
            lost_journal.append(d["image_id"])
    return {"not_in_report": lost_report, "not_in_journal": lost_journal}


async def _mission(run: Run, extra: list[str], pki: Path) -> Run:
    return await MissionRun(run, extra, pki).go()


def compare(clean: dict[str, Any], faulted: dict[str, Any]) -> dict[str, Any]:
    return {
        k: {"clean": clean.get(k), "faulted": faulted.get(k)}
        for k in OUTCOME
        if clean.get(k) != faulted.get(k)
    }


def chaos_mission(
    seed: int,
    faults: list[Fault],
    minutes: float,
    method: str,
    out: Path,
    extra: list[str],
    reference: Path | None,
    pki: Path,
) -> dict[str, Any]:
    """One faulted mission and its clean reference; the chaos.json record."""
    out.mkdir(parents=True, exist_ok=True)
    if reference is None:
        reference = out / "clean"
        if not (reference / "report.json").exists():
            print(f"chaos: clean reference, seed {seed} ...", file=sys.stderr, flush=True)
            asyncio.run(_mission(Run(reference, seed, method, minutes), extra, pki))
    faulted = Run(out / "faulted", seed, method, minutes, faults)
    planned = ", ".join(f"{f.kind}:{f.service}@{f.minute:g}" for f in faults)
    print(
        f"chaos: seed {seed} with {planned}",
        file=sys.stderr,
        flush=True,
    )
    asyncio.run(_mission(faulted, extra, pki))
    clean_outcome, faulted_outcome = outcome(reference), outcome(faulted.out)
    health = {}
    with contextlib.suppress(OSError, json.JSONDecodeError):
        health = json.loads((faulted.out / "health.json").read_text())
    record = {
        "seed": seed,
        "method": method,
        "minutes": minutes,
        "faults": [
            {
                **asdict(f),
                "detected_after_s": None
                if f.detected_wall_s is None or f.injected_wall_s is None
                else round(f.detected_wall_s - f.injected_wall_s, 3),
                "back_after_s": None
                if f.back_wall_s is None or f.injected_wall_s is None
                else round(f.back_wall_s - f.injected_wall_s, 3),
            }
            for f in faults
        ],
        "exit_code": faulted.exit_code,
        "clean": clean_outcome,
        "faulted": faulted_outcome,
        "differences": compare(clean_outcome, faulted_outcome),
        "identical": clean_outcome == faulted_outcome,
        "detections_published": len(faulted.published),
        "lost": lost_detections(faulted),
        "missing_services": health.get("missing", []),
        "wall_s": round(faulted.wall_s, 1),
        "log_tail": faulted.log_tail if faulted.exit_code else [],
    }
    return record


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.chaos",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--seed", type=int, default=0, help="world seed (default: %(default)s)")
    parser.add_argument("--method", default="bl-eto", choices=get_args(Method))
    parser.add_argument(
        "--minutes", type=float, default=WORKSPACE.minutes, help="mission length [min]"
    )
    parser.add_argument(
        "--faults",
        type=lambda s: [Fault.parse(x) for x in s.split(",") if x.strip()],
        default=[],
        help="kind:service@minute,... (kind: kill or stop)",
    )
    parser.add_argument("--random", type=int, metavar="N", help="N random faults per mission")
    parser.add_argument("--study", action="store_true", help="one faulted mission per --seeds")
    parser.add_argument(
        "--plan",
        choices=("random", "every-twice"),
        default="random",
        help="a --study's faults: 'random' (--random N per mission, 3 by default) or "
        "'every-twice' (every process killed twice and frozen twice, and the pairs "
        f"{', '.join('+'.join(p) for p in PAIRS)} killed and frozen twice at once, dealt over "
        "the seeds)",
    )
    parser.add_argument("--seeds", default="0-9", help="seeds of a --study (default: %(default)s)")
    parser.add_argument("--reference", type=Path, help="a clean run of the same seed to reuse")
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "chaos")
    parser.add_argument("--pki", type=Path, default=REPO / "runs" / "pki")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="passed to every up.py",
    )
    args = parser.parse_args(argv)
    extra = [x for o in args.overrides for x in ("--set", o)]
    seeds = _seeds(args.seeds) if args.study else [args.seed]
    planned: list[list[Fault]] | None = None
    if args.study and args.plan == "every-twice":
        planned = every_twice_plan(len(seeds), args.minutes, random.Random(seeds[0]))
    records = []
    for k, seed in enumerate(seeds):
        rng = random.Random(seed * 7919 + 17)
        if planned is not None:
            faults = planned[k]
        elif args.random or (args.study and not args.faults):
            faults = random_faults(
                rng, services_to_hit(k, args.random or 3, rng, args.study), args.minutes
            )
        else:
            faults = [Fault(f.kind, f.service, f.minute) for f in args.faults]
        record = chaos_mission(
            seed,
            faults,
            args.minutes,
            args.method,
            args.out / f"seed_{seed}",
            [*extra],
            None if args.study else args.reference,
            args.pki,
        )
        records.append(record)
        print(
            json.dumps(
                {k: record[k] for k in ("seed", "identical", "exit_code", "lost", "differences")}
            ),
            flush=True,
        )
    hit = sorted({f["service"] for r in records for f in r["faults"]})
    summary = {
        "missions": len(records),
        "completed": sum(1 for r in records if ran_its_length(r["faulted"], r["minutes"])),
        "identical_to_clean": sum(1 for r in records if r["identical"]),
        "detections_published": sum(r["detections_published"] for r in records),
        "detections_lost": sum(
            len(r["lost"]["not_in_report"]) + len(r["lost"]["not_in_journal"]) for r in records
        ),
        "processes_hit": hit,
        "every_process_hit": sorted(PROCESSES) == hit,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "chaos.json").write_text(
        json.dumps({"summary": summary, "missions": records}, indent=1, default=str)
    )
    print(json.dumps(summary))
    return 0 if summary["completed"] == len(records) and not summary["detections_lost"] else 1


if __name__ == "__main__":
    sys.exit(main())
