"""End to end: a short bl-eto mission with every service as its own process over the router.

Runs ``python deploy/up.py`` twice on the same seed: images were captured and classified, the
maps changed, the report is consistent, and the second run gives the same report apart from
wall time. A third run on that seed has the simulator, the executive, the evaluator and the
link killed -9 along the way (issue #14) and gives the same report too.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tests.support.reports import stable

REPO = Path(__file__).resolve().parents[2]
MINUTES = 4.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _argv(out: Path) -> list[str]:
    return [sys.executable, "deploy/up.py", "--method", "bl-eto", "--seed", "1", "--minutes",
            str(MINUTES), "--out", str(out), "--port", str(_free_port()), "--quiet"]


def _mission(out: Path) -> dict:
    result = subprocess.run(_argv(out), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]
    return json.loads((out / "report.json").read_text())


def _mission_with_kills(out: Path, kills: list[tuple[float, str]]) -> tuple[dict, str]:
    """A mission whose services named in ``kills`` are killed -9 once mission time (as the
    launcher prints it) passes their minute; up.py restarts them. The report and up.py's log."""
    proc = subprocess.Popen(
        _argv(out), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    pids: dict[str, int] = {}
    log: list[str] = []

    def read_log() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            log.append(line)
            started = re.search(r"started (\S+) \(pid (\d+)\)", line)
            if started:
                pids[started.group(1)] = int(started.group(2))

    reader = threading.Thread(target=read_log, daemon=True)
    reader.start()
    pending = sorted(kills)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            progress = re.match(r"\[mission\]\s+([\d.]+)/", line)
            while progress and pending and float(progress.group(1)) >= pending[0][0]:
                os.kill(pids[pending.pop(0)[1]], signal.SIGKILL)
        assert proc.wait(timeout=600) == 0, "".join(log)[-4000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    reader.join(timeout=10)
    assert not pending, f"the mission ended before {pending} were killed"
    return json.loads((out / "report.json").read_text()), "".join(log)


@pytest.fixture(scope="module")
def missions(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("missions")


@pytest.fixture(scope="module")
def reports(missions: Path) -> tuple[dict, dict, Path]:
    return _mission(missions / "a"), _mission(missions / "b"), missions / "a"


def test_short_mission_end_to_end(reports: tuple[dict, dict, Path]) -> None:
    report, _, out = reports
    assert report["method"] == "bl-eto" and report["seed"] == 1
    assert report["images"] >= 5  # at least one full camera sweep was captured and classified
    assert report["images_executive"] == report["images"]
    assert report["image_labels_missing"] == 0  # every image was classified and its label heard
    assert 0 <= report["rocks_found"] <= report["rocks_total"] == 21
    assert report["fraction_found"] == pytest.approx(report["rocks_found"] / 21)
    assert report["path_length_m"] > 0.0
    assert 0.0 <= report["image_label_accuracy"] <= 1.0
    assert report["map_events"].get("prior", 0) == 1  # the uplinked prior changed Phi_c
    # the default config lowers Phi_c on the imaged ground of every image that shows ground
    assert 0 < report["map_events"].get("imaged", 0) <= report["images"]
    assert (out / "fig_final.png").stat().st_size > 10_000


def test_same_seed_same_mission(reports: tuple[dict, dict, Path]) -> None:
    a, b, _ = reports
    assert a["run"]["mission_id"] != b["run"]["mission_id"]  # two missions, one outcome
    assert a["run"]["mission_id"].startswith("bl-eto-s1-")
    assert stable(a) == stable(b)


def test_a_frozen_service_and_a_killed_router_lose_nothing(
    reports: tuple[dict, dict, Path], tmp_path: Path
) -> None:
    """The chaos harness on the same seed: map_server frozen (SIGSTOP: only the heartbeat
    watchdog notices), then the router killed; the mission completes, every detection
    perception published reaches the map journal and the report, and the outcome is the
    clean run's (a request in flight when the router died is redone: the drive it was part
    of may end a few centimetres apart)."""
    from deploy.chaos import Fault, chaos_mission

    clean, _b, clean_out = reports
    faults = [Fault("stop", "map_server", 1.5), Fault("kill", "router", 2.5)]
    record = chaos_mission(
        1, faults, MINUTES, "bl-eto", tmp_path / "chaos", [], clean_out, REPO / "runs" / "pki"
    )
    assert record["exit_code"] == 0, record["log_tail"]
    assert record["faulted"]["complete"] and not record["missing_services"]
    assert record["lost"] == {"not_in_report": [], "not_in_journal": []}
    stop, kill = record["faults"]
    assert stop["pid"] and stop["detected_after_s"] is not None and stop["back_after_s"]
    assert kill["pid"] and kill["back_after_s"] is not None
    for key in ("rocks_found", "detections_total", "images", "coarse_steps"):
        assert record["faulted"][key] == clean[key], key
    assert abs(record["faulted"]["path_length_m"] - clean["path_length_m"]) < 1.0


def test_processes_killed_mid_mission_lose_nothing(
    reports: tuple[dict, dict, Path], missions: Path
) -> None:
    """Issue #14: the simulator killed -9 after 1 mission minute, the executive and the
    evaluator together after 2, the link after 3: each is restarted by the launcher and picks
    up where it was, and the report is the report of the mission that was not disturbed."""
    expected = reports[0]
    out = missions / "killed"
    kills = [(1.0, "sim_bridge"), (2.0, "executive"), (2.0, "evaluator"), (3.0, "link")]
    report, log = _mission_with_kills(out, kills)
    for _, name in kills:
        assert re.search(rf"{name} exited with code -9 after [\d.]+ s: restart 1/3", log), name
    logs = {name: (out / "logs" / f"{name}.log").read_text() for _, name in kills}
    assert "restored from the checkpoint" in logs["sim_bridge"]
    assert "resuming at coarse step" in logs["executive"]
    assert "history from executive" in logs["evaluator"]
    assert "restored from the journal" in logs["link"]
    assert stable(report) == stable(expected)
