"""Recording benchmark: the same 90-minute mission with and without the recorder.

A bl-eto mission (seed 0, 90 mission minutes) through ``deploy/up.py``, every service its own
process, run ``PAIRS`` times each way in the order without, with, with, without (ABBA, so a
drift of the machine's load falls on both alike), after one untimed 2-minute mission that
warms the file caches. Reports each run's wall time (up.py start to end) and the evaluator's
(``wall_s``: from its start to report.json), the mean slowdown of recording on both, the
recorder's CPU seconds and all processes' CPU with and without it (less at the mercy of other
jobs on the machine than wall time), the recording's size and message count, each service's
CPU seconds, and whether the reports are the same (they must be: the recorder only listens;
the publishers wait for it at start, nothing else). Goal: recording costs at most 10 % of the
mission's wall time. Run it on a checkout that does not change meanwhile: run.json records
the git revision and dirty flag, and the report embeds it.
"""

from __future__ import annotations

import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import runinfo
from deploy.benchmarks.mission import cpu_seconds_by_service

REPO = Path(__file__).resolve().parents[2]
MINUTES = 90.0
SEED = 0
PAIRS = 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _mission(out: Path, minutes: float, record: bool) -> dict:
    cmd = [sys.executable, "deploy/up.py", "--method", "bl-eto", "--seed", str(SEED),
           "--minutes", str(minutes), "--out", str(out), "--port", str(_free_port()), "--quiet"]
    if not record:
        cmd.append("--no-record")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    result: dict = {"record": record, "exit_code": proc.returncode, "run_wall_s": wall}
    report_path = out / "report.json"
    if proc.returncode != 0 or not report_path.exists():
        result["error"] = proc.stderr[-2000:]
        return result
    report = json.loads(report_path.read_text())
    result["report"] = report
    result["mission_wall_s"] = report["wall_s"]
    result["cpu_s_by_service"] = cpu_seconds_by_service(out / "logs")
    mcap = out / "mission.mcap"
    if mcap.exists():
        from mcap.reader import make_reader

        with open(mcap, "rb") as fh:
            summary = make_reader(fh).get_summary()
        stats = summary.statistics if summary is not None else None
        if stats is None:
            raise RuntimeError(f"{mcap}: no summary statistics (the recording was not closed)")
        result["mcap_mb"] = mcap.stat().st_size / 1e6
        result["mcap_messages"] = stats.message_count
        result["mcap_channels"] = stats.channel_count
    return result


def _stable(report: dict) -> dict:
    """What must not depend on the recorder (one more process): the run's outcome."""
    return runinfo.outcome(report)


def run(minutes: float = MINUTES, pairs: int = PAIRS) -> dict:
    runs: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="bl_eto_record_") as tmp:
        print("warm-up: one untimed 2-minute mission", file=sys.stderr, flush=True)
        _mission(Path(tmp) / "warm-up", 2.0, record=True)
        order = [False, True, True, False] * pairs
        for i, record in enumerate(order[: 2 * pairs]):
            print(f"mission {i + 1}/{2 * pairs}: {'with' if record else 'without'} recording",
                  file=sys.stderr, flush=True)
            runs.append(_mission(Path(tmp) / f"run-{i}", minutes, record))
    ok = [r for r in runs if "report" in r]
    result: dict = {"method": "bl-eto", "seed": SEED, "minutes": minutes, "pairs": pairs,
                    "order": ["record" if r["record"] else "no-record" for r in runs]}
    for key in ("run_wall_s", "mission_wall_s"):
        with_rec = [r[key] for r in ok if r["record"]]
        without = [r[key] for r in ok if not r["record"]]
        result[key] = {"record": with_rec, "no_record": without}
        if with_rec and without:
            result[f"slowdown_{key.removesuffix('_s')}"] = (
                statistics.mean(with_rec) / statistics.mean(without) - 1.0
            )
    cpu_with = [sum(r["cpu_s_by_service"].values()) for r in ok if r["record"]]
    cpu_without = [sum(r["cpu_s_by_service"].values()) for r in ok if not r["record"]]
    result["cpu_s_total"] = {"record": cpu_with, "no_record": cpu_without}
    if cpu_with and cpu_without:  # CPU is less at the mercy of other jobs than wall time
        result["cpu_added_by_recording"] = (
            statistics.mean(cpu_with) / statistics.mean(cpu_without) - 1.0
        )
    recorded = [r for r in ok if r["record"]]
    if recorded:
        result["recorder_cpu_s"] = [r["cpu_s_by_service"].get("recorder") for r in recorded]
        result["mcap_mb"] = [round(r["mcap_mb"], 1) for r in recorded]
        result["mcap_messages"] = [r["mcap_messages"] for r in recorded]
    result["cpu_s_by_service"] = [r["cpu_s_by_service"] for r in ok]
    reports = [_stable(r["report"]) for r in ok]
    result["same_reports"] = bool(reports) and all(r == reports[0] for r in reports)
    first = ok[0]["report"] if ok else {}
    for key in ("rocks_found", "images", "path_length_m"):
        result[key] = first.get(key)
    result["errors"] = [r["error"] for r in runs if "error" in r]
    result["targets"] = {"slowdown_run_wall": "<= 0.10 (recording costs at most 10 %)"}
    return result
