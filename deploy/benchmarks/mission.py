"""Mission benchmark: a bl-eto mission (seed 0, 90 mission minutes) through `deploy/up.py`.

Every service runs as its own process over the router, as in ``python deploy/up.py``. Reports
the wall time of the whole run (start-up included) and of the mission proper, the report's
figures, and where the wall time goes: each service's CPU seconds, from the line every service
logs when it stops, and the executive's wall seconds per request kind (the schedule is
sequential, so these are the mission's critical path). While it runs, the peak resident memory
of every process of the deployment (``VmHWM`` of ``/proc/<pid>/status``, polled every 0.25 s;
the peak is kept by the kernel, so polling misses nothing but a process that lives < 0.25 s).

The floor, measured after the mission in the same run on the mission's world (`sim_core`):
what the simulator alone needs for the same work, images x a raw TinyRenderer render + metres
driven / the bare simulator's metres per wall second. Ratio (issue 18): mission wall / floor
<= 1.15.

``--quick``: 20 mission minutes. ``--minutes M`` / ``--seed S`` / ``--method NAME`` override.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from deploy.benchmarks import sim_core
from deploy.benchmarks.report import ratio, report

REPO = Path(__file__).resolve().parents[2]
STOPPED = re.compile(r"stopped \(([\d.]+) s wall, ([\d.]+) s cpu\)")
IN_REQUESTS = re.compile(r"wall time in requests ([\d.]+) s: (.*)$", re.MULTILINE)
REQUEST_PART = re.compile(r"(\w+) ([\d.]+) s/(\d+)")


def cpu_seconds_by_service(logs: Path) -> dict[str, float]:
    """CPU seconds of every service of a run, from the last "stopped (... s cpu)" line of its
    log in ``logs``."""
    cpu = {}
    for log in sorted(logs.glob("*.log")):
        match = STOPPED.findall(log.read_text(errors="replace"))
        if match:
            cpu[log.stem] = float(match[-1][1])
    return cpu


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_name(cmdline: list[str]) -> str:
    """A deployment process's name from its command line: the module after ``-m``, last part
    (``services.perception`` -> ``perception``), else the script's stem (``up``)."""
    if "-m" in cmdline[:-1]:
        return cmdline[cmdline.index("-m") + 1].rsplit(".", 1)[-1]
    scripts = [a for a in cmdline[1:] if a.endswith(".py")]
    return Path(scripts[0]).stem if scripts else Path(cmdline[0]).name


def _descendants(root: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2 :].split()
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


class PeakMemory:
    """Polls the peak RSS (VmHWM) of a process tree until stopped; per process name [MB]."""

    def __init__(self, root: int, period_s: float = 0.25) -> None:
        self.root, self.period_s = root, period_s
        self.peak_mb: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)
        self._thread.start()

    def _poll(self) -> None:
        while not self._stop.is_set():
            for pid in _descendants(self.root):
                try:
                    status = Path(f"/proc/{pid}/status").read_text()
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                match = re.search(r"^VmHWM:\s+(\d+) kB", status, re.MULTILINE)
                if match is None:
                    continue
                name = process_name([c.decode(errors="replace") for c in cmd if c])
                mb = int(match.group(1)) / 1024.0
                self.peak_mb[name] = max(self.peak_mb.get(name, 0.0), mb)
            self._stop.wait(self.period_s)

    def stop(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join(5.0)
        return dict(sorted(self.peak_mb.items()))


def floor_parts(mission: dict, core: dict) -> tuple[float, float]:
    """The simulator's floor of a mission [s wall]: its images x a raw render (p50) and its
    path at the bare drive's metres per wall second (`sim_core`), as (render, drive)."""
    render_s = mission["images"] * core["raw_render_ms_p50"] / 1e3
    drive_s = mission["path_length_m"] / core["drive_m_per_wall_s"]
    return render_s, drive_s


def up_argv(method: str, seed: int, minutes: float, out: Path) -> list[str]:
    """The command line of one benchmark mission through ``deploy/up.py`` (quiet, own port)."""
    return [sys.executable, "deploy/up.py", "--method", method, "--seed", str(seed),
            "--minutes", str(minutes), "--out", str(out), "--port", str(_free_port()),
            "--quiet"]


def executive_request_wall(logs: Path) -> dict:
    """The executive's wall time in requests, in all and by request kind, from the last
    summary line of its log (`IN_REQUESTS`); empty when there is none."""
    log = logs / "executive.log"
    spent = IN_REQUESTS.findall(log.read_text(errors="replace") if log.exists() else "")
    if not spent:
        return {}
    total, parts = spent[-1]
    return {
        "executive_wall_s_in_requests": float(total),
        "executive_wall_s_by_request": {
            k: {"s": float(v), "calls": int(n)} for k, v, n in REQUEST_PART.findall(parts)
        },
    }


def run_mission(method: str, seed: int, minutes: float) -> dict:
    """One mission through ``deploy/up.py``; figures, CPU and wall per service, peak RSS."""
    with tempfile.TemporaryDirectory(prefix="bl_eto_mission_") as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            up_argv(method, seed, minutes, out),
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        memory = PeakMemory(proc.pid)
        try:
            _, stderr = proc.communicate(timeout=3600)
        finally:
            peak = memory.stop()
            if proc.poll() is None:
                proc.kill()
        wall = time.perf_counter() - t0
        result: dict = {"method": method, "seed": seed, "minutes": minutes,
                        "exit_code": proc.returncode, "run_wall_s": wall, "peak_rss_mb": peak}
        report_path = out / "report.json"
        if not report_path.exists():
            result["error"] = stderr[-2000:]
            return result
        rep = json.loads(report_path.read_text())
        for key in ("wall_s", "rocks_total", "rocks_found", "fraction_found", "path_length_m",
                    "images", "false_detections", "image_label_accuracy", "coarse_replans",
                    "fine_replans"):
            result[key] = rep.get(key)
        result["mission_wall_s"] = rep.get("wall_s")
        result["cpu_s_by_service"] = cpu_seconds_by_service(out / "logs")
        result.update(executive_request_wall(out / "logs"))
        result["cpu_s_total"] = sum(result["cpu_s_by_service"].values())
    return result


def run(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m deploy.bench mission")
    parser.add_argument("--quick", action="store_true", help="20 mission minutes")
    parser.add_argument("--minutes", type=float, help="mission minutes (default 90)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", default="bl-eto")
    args = parser.parse_args(argv or [])
    minutes = args.minutes or (20.0 if args.quick else 90.0)
    print(f"bench mission: {args.method}, seed {args.seed}, {minutes:g} min ...",
          file=sys.stderr, flush=True)
    mission = run_mission(args.method, args.seed, minutes)
    if "error" in mission:
        raise RuntimeError(f"mission failed: {mission['error']}")
    print("bench mission: the simulator's floor ...", file=sys.stderr, flush=True)
    core = sim_core.run(n_captures=20)
    render_s, drive_s = floor_parts(mission, core)
    floor_s = render_s + drive_s
    figures = {
        "mission_wall_s": mission["mission_wall_s"],
        "run_wall_s": mission["run_wall_s"],
        "images": mission["images"],
        "path_length_m": mission["path_length_m"],
        "cpu_s_total": mission["cpu_s_total"],
        "peak_rss_mb_total": sum(mission["peak_rss_mb"].values()),
    }
    raw = {
        "raw_render_ms_p50": core["raw_render_ms_p50"],
        "bare_drive_m_per_wall_s": core["drive_m_per_wall_s"],
        "floor_s": floor_s,
        "floor_render_s": render_s,
        "floor_drive_s": drive_s,
    }
    ratios = {"mission_wall_over_simulator_floor": ratio(
        mission["mission_wall_s"], floor_s, "<= 1.15"
    )}
    details = {"mission": mission, "core": core, "peak_rss_mb": mission["peak_rss_mb"]}
    return report("mission", figures, raw, ratios, details)


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1:]), default=float))
