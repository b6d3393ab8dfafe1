"""Profile of a whole mission (issue 33): every process of ``deploy/up.py`` sampled by py-spy.

``python -m deploy.bench profile [--minutes M] [--seed S] [--method NAME] [--rate HZ]
[--out DIR]`` runs one mission as `deploy.benchmarks.mission` does, and attaches
``py-spy record --pid P --idle --nonblocking`` to every Python process of it (up.py, the router,
every service) as soon as the process has exec'd past `deploy.guard`. py-spy (the ``profile``
extra: ``pip install -e '.[profile]'``) reads the target's memory with ptrace rights: run it as
the processes' user where ptrace is allowed (root here; elsewhere
``/proc/sys/kernel/yama/ptrace_scope`` 0). ``--idle`` keeps the samples of waiting threads, so
the idle part is visible (`deploy.benchmarks.profile_stacks`); ``--nonblocking`` does not pause
the target to read it.

Three phases, each its own py-spy per process: ``startup`` until the executive has exec'd (the
services import, build and come up), ``mission`` while it lives (Algorithm 1's schedule), and
``winddown`` after it (the evaluator's last figures, the stop); a restarted executive begins
``mission#2`` (and ``health.json``'s restarts are listed: a recovered mission, whose evaluator
counts its ``wall_s`` from its own restart). The evaluator's ``wall_s``, the
mission wall of `deploy.benchmarks.mission`, runs from the evaluator's start to its report, so
it holds a little of the start-up and of the wind-down.

Written to ``DIR`` (default ``runs/bench/profile-<UTC time>/``): ``run/`` (the mission's outputs),
``profiles/<phase>/<process>.speedscope.json`` (speedscope.app opens it) and
``<process>.collapsed`` (folded stacks, flamegraph.pl's input), and ``summary.json``: per process
and phase its wall and CPU seconds (``/proc/<pid>/stat``, polled; per thread too, which also
shows zenoh's native threads that py-spy cannot see) and its samples by category with the top
functions by own and by total time. The floor is `deploy.benchmarks.mission`'s, measured after
the mission on the mission's world (`sim_core`): images x a raw render + metres driven / the bare
simulator's metres per wall second; issue 33's variant (driven sim-seconds / the raw drive
real-time factor) is beside it.

The profiler costs CPU (one py-spy per process and phase, ``pyspy_cpu_s``), so the profiled
mission is slower than an unprofiled one: read the shares, not the absolute seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as dt
import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from common.runinfo import git_revision
from deploy.benchmarks import profile_stacks as stacks
from deploy.benchmarks.mission import (
    cpu_seconds_by_service,
    executive_request_wall,
    floor_parts,
    process_name,
    up_argv,
)
from deploy.benchmarks.report import ratio, report

REPO = Path(__file__).resolve().parents[2]
CLK_TCK = os.sysconf("SC_CLK_TCK")
SCHEDULE = "executive"  # the process whose life is the mission phase


def _next_phase(starts: dict[str, float], base: str) -> str:
    """``base``, or ``base#2``... when it came before (an executive restarted mid-mission)."""
    n = sum(1 for p in starts if p.split("#")[0] == base)
    return f"{base}#{n + 1}" if n else base


def is_mission(phase: str) -> bool:
    return phase.split("#")[0] == "mission"


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except (OSError, ValueError):
            continue
    return out


def descendants(root: int) -> list[int]:
    """``root`` and every process below it (``/proc/<pid>/task/<tid>/children``)."""
    todo, out = [root], []
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += _children(pid)
    return out


def _stat(path: Path) -> tuple[str, list[str]]:
    """(comm, the fields after it) of a ``/proc/.../stat`` file."""
    text = path.read_text()
    return text[text.index("(") + 1 : text.rindex(")")], text[text.rindex(")") + 2 :].split()


def _parent_cmdline(pid: int) -> list[str] | None:
    try:
        _, fields = _stat(Path(f"/proc/{pid}/stat"))
        raw = Path(f"/proc/{fields[1]}/cmdline").read_bytes().split(b"\0")
    except (OSError, ValueError):
        return None
    return [c.decode(errors="replace") for c in raw if c]


def _uptime_s() -> float:
    return float(Path("/proc/uptime").read_text().split()[0])


def _renice(increment: int) -> None:
    """In a py-spy child before exec: a higher priority (negative) keeps it sampling on time
    on a loaded machine; refused (not root), it samples at the default priority."""
    with contextlib.suppress(OSError):
        os.nice(increment)


@dataclasses.dataclass
class Spy:
    phase: str
    proc: subprocess.Popen[bytes]
    output: Path
    log: Path
    cpu_s: float = 0.0


@dataclasses.dataclass
class Watched:
    """One process of the mission: its CPU as last polled, its py-spy runs by phase."""

    pid: int
    name: str
    cmdline: list[str]
    started_s: float  # since boot
    last_seen_s: float = 0.0
    cpu_s: float = 0.0
    threads_cpu_s: dict[int, float] = dataclasses.field(default_factory=dict)  # by thread id
    threads_comm: dict[int, str] = dataclasses.field(default_factory=dict)
    cpu_at_phase: dict[str, tuple[float, dict[int, float]]] = dataclasses.field(
        default_factory=dict)
    spies: list[Spy] = dataclasses.field(default_factory=list)

    @property
    def alive(self) -> bool:
        return Path(f"/proc/{self.pid}").exists()


class Profiler:
    """Attaches py-spy to every Python process below ``root`` and polls their CPU time; a new
    py-spy per process at each phase change (module docstring)."""

    def __init__(
        self, root: int, out: Path, rate: int, nice: int = 0, period_s: float = 0.1
    ) -> None:
        self.root, self.out, self.rate, self.period_s = root, out, rate, period_s
        self.nice = nice
        self.watched: dict[int, Watched] = {}
        self.phase = "startup"
        self.phase_start_s: dict[str, float] = {"startup": _uptime_s()}  # in order
        self._seen: set[int] = set()
        self._stop = threading.Event()
        self.spy = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def _record(self, w: Watched) -> None:
        output = self.out / self.phase / f"{w.name}.speedscope.json"
        output.parent.mkdir(parents=True, exist_ok=True)
        log = output.with_name(f"{w.name}.py-spy.log")
        with open(log, "wb") as fh:
            proc = subprocess.Popen(
                [self.spy, "record", "--pid", str(w.pid), "--idle", "--nonblocking",
                 "--function", "--full-filenames", "--rate", str(self.rate),
                 "--format", "speedscope", "--output", str(output)],
                stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                preexec_fn=(lambda: _renice(self.nice)) if self.nice else None,
            )
        w.spies.append(Spy(self.phase, proc, output, log))

    def _attach(self, pid: int, cmd: list[str]) -> None:
        name = process_name(cmd)
        if any(w.name == name for w in self.watched.values()):
            name = f"{name}-{pid}"  # a restarted service
        _, fields = _stat(Path(f"/proc/{pid}/stat"))
        w = Watched(pid, name, cmd, int(fields[19]) / CLK_TCK)
        w.cpu_at_phase[self.phase] = (0.0, {})
        self.watched[pid] = w
        self._record(w)

    def _sample_cpu(self, w: Watched, now_s: float) -> None:
        try:
            _, fields = _stat(Path(f"/proc/{w.pid}/stat"))
        except (OSError, ValueError):
            return
        w.cpu_s = (int(fields[11]) + int(fields[12])) / CLK_TCK
        w.last_seen_s = now_s
        for task in Path(f"/proc/{w.pid}/task").glob("*"):
            try:
                comm, tf = _stat(task / "stat")
            except (OSError, ValueError):
                continue
            tid = int(task.name)
            w.threads_cpu_s[tid] = (int(tf[11]) + int(tf[12])) / CLK_TCK
            w.threads_comm[tid] = comm

    def _switch(self, phase: str) -> None:
        """End every running py-spy (SIGINT makes it write its file) and start the next."""
        now_s = _uptime_s()
        self.phase = phase
        self.phase_start_s[phase] = now_s
        for w in self.watched.values():
            if not w.alive:
                continue
            for spy in w.spies:
                if spy.proc.returncode is None:
                    os.kill(spy.proc.pid, signal.SIGINT)  # not send_signal: it reaps (no rusage)
            self._sample_cpu(w, now_s)
            w.cpu_at_phase[phase] = (w.cpu_s, dict(w.threads_cpu_s))
            self._record(w)

    def _poll(self) -> None:
        tick = 0
        while not self._stop.is_set():
            now_s = _uptime_s()
            for pid in descendants(self.root):
                if pid in self._seen:
                    continue
                try:
                    raw = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                cmd = [c.decode(errors="replace") for c in raw if c]
                if not cmd or "python" not in Path(cmd[0]).name or "deploy.guard" in cmd:
                    continue  # not Python, or not yet exec'd past the guard
                if pid != self.root and cmd == _parent_cmdline(pid):
                    continue  # forked, not yet exec'd (its name is its parent's)
                self._seen.add(pid)
                if process_name(cmd) == SCHEDULE and not is_mission(self.phase):
                    self._switch(_next_phase(self.phase_start_s, "mission"))
                self._attach(pid, cmd)
            schedule = [w for w in self.watched.values() if w.name.startswith(SCHEDULE)]
            if is_mission(self.phase) and not any(w.alive for w in schedule):
                self._switch(_next_phase(self.phase_start_s, "winddown"))
            if tick % 5 == 0:  # CPU every 5th scan: the scan is what must be quick
                for w in self.watched.values():
                    self._sample_cpu(w, now_s)
            tick += 1
            self._stop.wait(self.period_s)

    def stop(self, timeout_s: float = 60.0) -> list[Watched]:
        """Stop polling; wait for every py-spy to write its file (each stops when its process
        exits; one still running after ``timeout_s`` is interrupted, which makes it write)."""
        self._stop.set()
        self._thread.join(5.0)
        self.phase_start_s["end"] = _uptime_s()
        deadline = time.monotonic() + timeout_s
        for w in self.watched.values():
            for spy in w.spies:
                interrupted = False
                while True:  # os.wait4, not Popen.wait: it gives the child's CPU time
                    pid, status, usage = os.wait4(spy.proc.pid, os.WNOHANG)
                    if pid:
                        spy.cpu_s = usage.ru_utime + usage.ru_stime
                        spy.proc.returncode = os.waitstatus_to_exitcode(status)
                        break
                    if time.monotonic() > deadline and not interrupted:
                        os.kill(spy.proc.pid, signal.SIGINT)
                        interrupted = True
                    time.sleep(0.1)
        return list(self.watched.values())


def _phase_entry(w: Watched, spy: Spy, start_s: float, end_s: float,
                 cpu_end: tuple[float, dict[int, float]]) -> dict[str, Any]:
    """One process's one phase: wall, CPU, and the summary of its samples."""
    cpu0, threads0 = w.cpu_at_phase.get(spy.phase, (0.0, {}))
    cpu1, threads1 = cpu_end
    threads_cpu = {tid: c - threads0.get(tid, 0.0) for tid, c in threads1.items()}
    log_text = spy.log.read_text(errors="replace") if spy.log.exists() else ""
    entry: dict[str, Any] = {
        "wall_s": round(max(0.0, min(end_s, w.last_seen_s) - max(start_s, w.started_s)), 2),
        "cpu_s": round(cpu1 - cpu0, 2),
        "pyspy_cpu_s": round(spy.cpu_s, 2),
        "pyspy_max_lag_s": stacks.sampling_lag(log_text),
        "profile": None,
    }
    if not spy.output.exists():
        return entry
    threads = stacks.speedscope_threads(json.loads(spy.output.read_text()), REPO)
    spy.output.with_name(f"{w.name}.collapsed").write_text(stacks.collapsed(threads))
    prof = stacks.summarise_process(threads, w.pid, threads_cpu)
    sampled = prof["main_thread"]["sampled_s"] if "main_thread" in prof else 0.0
    prof["coverage"] = round(sampled / entry["wall_s"], 3) if entry["wall_s"] > 0 else None
    seen = {int(m.group(1)) for m in map(stacks.THREAD_ID.match, prof["threads"]) if m}
    native: dict[str, float] = defaultdict(float)  # threads py-spy does not see, by name
    for tid, cpu in threads_cpu.items():
        if tid not in seen:
            native[re.sub(r"[-_]?\d+$", "", w.threads_comm.get(tid, "?"))] += cpu
    prof["native_threads_cpu_s"] = {
        k: round(v, 2) for k, v in sorted(native.items(), key=lambda kv: -kv[1]) if v >= 0.01
    }
    entry["profile"] = prof
    return entry


def run_profiled(
    method: str, seed: int, minutes: float, out: Path, rate: int, nice: int = 0
) -> dict[str, Any]:
    """One mission through ``deploy/up.py`` with every process profiled; per process and
    phase, its summary; the report's figures and the executive's wall per request kind."""
    run_dir = out / "run"
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        up_argv(method, seed, minutes, run_dir),
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    profiler = Profiler(proc.pid, out / "profiles", rate, nice)
    try:
        _, stderr = proc.communicate(timeout=3600)
    finally:
        if proc.poll() is None:
            proc.kill()
        watched = profiler.stop()
    starts = profiler.phase_start_s
    bounds = list(starts)  # the phases in order, then "end"
    result: dict[str, Any] = {
        "method": method, "seed": seed, "minutes": minutes, "exit_code": proc.returncode,
        "run_wall_s": round(time.perf_counter() - t0, 2), "rate_hz": rate, "pyspy_nice": nice,
        "phase_wall_s": {a: round(starts[b] - starts[a], 2)
                         for a, b in itertools.pairwise(bounds)},
    }
    logged_cpu = cpu_seconds_by_service(run_dir / "logs") if (run_dir / "logs").exists() else {}
    processes: dict[str, Any] = {}
    for w in watched:
        entry: dict[str, Any] = {
            "pid": w.pid,
            "cmdline": " ".join(w.cmdline[1:]),
            "wall_s": round(w.last_seen_s - w.started_s, 2),
            "cpu_s": round(w.cpu_s, 2),
            "cpu_s_logged": logged_cpu.get(w.name),
            "phases": {},
        }
        for spy in w.spies:
            end = bounds[bounds.index(spy.phase) + 1]
            cpu_end = w.cpu_at_phase.get(end, (w.cpu_s, w.threads_cpu_s))
            entry["phases"][spy.phase] = _phase_entry(w, spy, starts[spy.phase], starts[end],
                                                      cpu_end)
        processes[w.name] = entry
    result["processes"] = processes
    health = run_dir / "health.json"
    events = json.loads(health.read_text()).get("events", []) if health.exists() else []
    # a restart makes the profile one of a recovered mission (and resets the evaluator's wall)
    result["restarts"] = [e for e in events if e.get("event") == "restarted"]
    result["pyspy_cpu_s"] = round(sum(s.cpu_s for w in watched for s in w.spies), 2)
    report_path = run_dir / "report.json"
    if not report_path.exists():
        result["error"] = stderr[-2000:]
        return result
    rep = json.loads(report_path.read_text())
    for key in ("images", "path_length_m", "fraction_found", "coarse_replans", "fine_replans"):
        result[key] = rep.get(key)
    result["mission_wall_s"] = rep.get("wall_s")
    result["driving_sim_s"] = (rep.get("time_breakdown_s") or {}).get("driving_odometry")
    result.update(executive_request_wall(run_dir / "logs"))
    return result


def run(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m deploy.bench profile")
    parser.add_argument("--minutes", type=float, default=20.0, help="mission minutes (20)")
    parser.add_argument("--quick", action="store_true", help="5 mission minutes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default="bl-eto")
    parser.add_argument("--rate", type=int, default=10,
                        help="samples per second and process (10: at 100, and less at 20, "
                        "py-spy fell behind on a 2-core machine at load 20-30)")
    parser.add_argument("--nice", type=int, default=-5,
                        help="py-spy's nice increment (-5: ahead of the mission it samples, so "
                        "it keeps up on a loaded machine; needs root, else ignored)")
    parser.add_argument("--out", type=Path, help="default runs/bench/profile-<UTC time>/")
    args = parser.parse_args(argv or [])
    minutes = 5.0 if args.quick else args.minutes
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    out = args.out or REPO / "runs" / "bench" / f"profile-{stamp}"
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"bench profile: {out} is not empty")
    print(f"bench profile: {args.method}, seed {args.seed}, {minutes:g} min, py-spy at "
          f"{args.rate} Hz -> {out}", file=sys.stderr, flush=True)
    machine = {"cpus": os.cpu_count(), "load_avg_at_start": os.getloadavg()}
    mission = run_profiled(args.method, args.seed, minutes, out, args.rate, args.nice)
    machine["load_avg_at_end"] = os.getloadavg()
    mission["machine"] = machine
    git = git_revision(REPO)
    mission["code"] = git["revision"] and git["revision"] + ("+changes" if git["dirty"] else "")
    if "error" in mission:
        (out / "summary.json").write_text(json.dumps(mission, indent=1) + "\n")
        raise RuntimeError(f"mission failed: {mission['error']}")
    print("bench profile: the simulator's floor ...", file=sys.stderr, flush=True)
    from deploy.benchmarks import sim_core

    core = sim_core.run(n_captures=20)
    render_s, drive_s = floor_parts(mission, core)
    floor_s = render_s + drive_s
    drive_rtf_s = (mission["driving_sim_s"] / core["drive_realtime_factor"]
                   if mission.get("driving_sim_s") else float("nan"))
    procs = mission["processes"].values()
    figures = {
        "mission_wall_s": mission["mission_wall_s"],
        "schedule_wall_s": round(sum(
            s for p, s in mission["phase_wall_s"].items() if is_mission(p)), 2),
        "restarts": len(mission["restarts"]),
        "run_wall_s": mission["run_wall_s"],
        "phase_wall_s": mission["phase_wall_s"],
        "images": mission["images"],
        "path_length_m": mission["path_length_m"],
        "cpu_s_total": round(sum(p["cpu_s"] for p in procs), 2),
        "pyspy_cpu_s": mission["pyspy_cpu_s"],
    }
    raw = {
        "raw_render_ms_p50": core["raw_render_ms_p50"],
        "bare_drive_m_per_wall_s": core["drive_m_per_wall_s"],
        "bare_drive_realtime_factor": core["drive_realtime_factor"],
        "floor_s": floor_s,
        "floor_render_s": render_s,
        "floor_drive_s": drive_s,
        "floor_s_drive_by_sim_seconds": render_s + drive_rtf_s,
    }
    ratios = {
        "profiled_mission_wall_over_simulator_floor": ratio(
            mission["mission_wall_s"], floor_s, "<= 1.25"),
        "profiled_mission_wall_over_floor_by_sim_seconds": ratio(
            mission["mission_wall_s"], render_s + drive_rtf_s, "<= 1.25"),
    }
    in_mission = {name if phase == "mission" else f"{name} [{phase}]": entry
                  for name, p in mission["processes"].items()
                  for phase, entry in p["phases"].items() if is_mission(phase)}
    details = {
        "mission": mission,
        "core": core,
        "beyond_floor_in_mission_phase": stacks.beyond_floor(in_mission, render_s, drive_s),
        "categories": list(stacks.CATEGORIES),
        "idle_categories": sorted(stacks.IDLE),
        "out": str(out),
    }
    if mission["restarts"]:
        print(f"bench profile: {len(mission['restarts'])} restarts (health.json): a recovered "
              "mission, and the evaluator's wall_s is since its last start", file=sys.stderr)
    result = report("profile", figures, raw, ratios, details)
    result["command"] = " ".join(["python -m deploy.bench profile", *(argv or [])])
    (out / "summary.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    print(f"bench profile: summary in {out / 'summary.json'}", file=sys.stderr)
    return result


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1:]), default=float))
