"""End to end: a short bl-eto mission with every service as its own process over the router.

Runs ``python deploy/up.py`` twice on the same seed: images were captured and classified, the
maps changed, the report is consistent, and the second run gives the same report apart from
wall time.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MINUTES = 4.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _mission(out: Path) -> dict:
    result = subprocess.run(
        [sys.executable, "deploy/up.py", "--method", "bl-eto", "--seed", "1", "--minutes",
         str(MINUTES), "--out", str(out), "--port", str(_free_port()), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stderr[-4000:]
    return json.loads((out / "report.json").read_text())


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, Path]:
    base = tmp_path_factory.mktemp("missions")
    return _mission(base / "a"), _mission(base / "b"), base / "a"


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


def _stable(report: dict) -> dict:
    """The report without what differs between runs by design: wall time, the mission id."""
    out = {k: v for k, v in report.items() if k != "wall_s"}
    run = dict(out.get("run", {}))
    assert run.pop("mission_id", "").startswith("bl-eto-s1-")
    run["config"] = {**run.get("config", {})}
    run["config"]["common"] = {
        k: v for k, v in run["config"].get("common", {}).items() if k != "mission_id"
    }
    out["run"] = run
    return out


def test_same_seed_same_mission(reports: tuple[dict, dict, Path]) -> None:
    a, b, _ = reports
    assert a["run"]["mission_id"] != b["run"]["mission_id"]  # two missions, one outcome
    assert _stable(a) == _stable(b)
