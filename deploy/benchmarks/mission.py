"""Mission benchmark: a full bl-eto mission (90 mission minutes, seed 0) through `deploy/up.py`.

Every service runs as its own process over the router, as in ``python deploy/up.py``. Reports
the wall time of the whole run (start-up included) and of the mission proper, the report's
figures, and where the wall time goes: each service's CPU seconds, from the line every service
logs when it stops, and the executive's wall seconds per request kind (the schedule is
sequential, so these are the mission's critical path).
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
STOPPED = re.compile(r"stopped \(([\d.]+) s wall, ([\d.]+) s cpu\)")
IN_REQUESTS = re.compile(r"wall time in requests ([\d.]+) s: (.*)$", re.MULTILINE)
REQUEST_PART = re.compile(r"(\w+) ([\d.]+) s/(\d+)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(method: str = "bl-eto", seed: int = 0, minutes: float = 90.0) -> dict:
    with tempfile.TemporaryDirectory(prefix="bl_eto_mission_") as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "deploy/up.py", "--method", method, "--seed", str(seed),
             "--minutes", str(minutes), "--out", str(out), "--port", str(_free_port()),
             "--quiet"],
            cwd=REPO, capture_output=True, text=True, timeout=3600,
        )
        wall = time.perf_counter() - t0
        result: dict = {"method": method, "seed": seed, "minutes": minutes,
                        "exit_code": proc.returncode, "run_wall_s": wall}
        report_path = out / "report.json"
        if not report_path.exists():
            result["error"] = proc.stderr[-2000:]
            return result
        report = json.loads(report_path.read_text())
        for key in ("wall_s", "rocks_total", "rocks_found", "fraction_found", "path_length_m",
                    "images", "false_detections", "image_label_accuracy", "coarse_replans",
                    "fine_replans"):
            result[key] = report.get(key)
        result["mission_wall_s"] = report.get("wall_s")
        cpu = {}
        for log in sorted((out / "logs").glob("*.log")):
            match = STOPPED.findall(log.read_text(errors="replace"))
            if match:
                cpu[log.stem] = float(match[-1][1])
        result["cpu_s_by_service"] = cpu
        executive_log = out / "logs" / "executive.log"
        text = executive_log.read_text(errors="replace") if executive_log.exists() else ""
        spent = IN_REQUESTS.findall(text)
        if spent:
            total, parts = spent[-1]
            result["executive_wall_s_in_requests"] = float(total)
            result["executive_wall_s_by_request"] = {
                k: {"s": float(v), "calls": int(n)} for k, v, n in REQUEST_PART.findall(parts)
            }
        result["cpu_s_total"] = sum(cpu.values())
    result["targets"] = {"run_wall_s": "<= 90 for 90 mission minutes"}
    return result
