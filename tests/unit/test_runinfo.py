"""Run metadata (common/runinfo.py): revision, weights hash, configuration, round trip."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from common import runinfo


def test_defaults_are_the_perception_services() -> None:
    from services.perception import registry  # imports torch: only here

    assert runinfo.DEFAULT_WEIGHTS_DIR == registry.WEIGHTS_DIR
    meta = registry.metadata_path(registry.WEIGHTS_DIR)
    assert runinfo.weights_info(None)["file"] == meta.with_suffix(".pt").name


def test_committed_weights_hash_matches_their_metadata() -> None:
    info = runinfo.weights_info(None)
    meta = json.loads(next(runinfo.DEFAULT_WEIGHTS_DIR.glob("*.json")).read_text())
    assert info["dir"] == "services/perception/weights"
    assert info["sha256"] == meta["weights_sha256"]


def test_weights_from_the_resolved_configuration(tmp_path: Path) -> None:
    (tmp_path / "rockseg.json").write_text(json.dumps({"weights_file": "w.pt"}))
    (tmp_path / "w.pt").write_bytes(b"not really weights")
    info = runinfo.weights_info({"perception": {"weights_dir": str(tmp_path)}})
    assert info == {
        "dir": str(tmp_path),
        "file": "w.pt",
        "sha256": hashlib.sha256(b"not really weights").hexdigest(),
    }
    missing = runinfo.weights_info({"perception": {"weights_dir": str(tmp_path / "none")}})
    assert missing["sha256"] is None and "FileNotFoundError" in missing["error"]


@pytest.mark.skipif(shutil.which("git") is None, reason="no git")
def test_git_revision_and_dirty_flag(tmp_path: Path) -> None:
    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", *args],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()

    assert runinfo.git_revision(tmp_path) == {"revision": None, "dirty": None}  # no repository
    git("init", "-q")
    (tmp_path / "a.txt").write_text("1")
    git("add", "a.txt")
    git("commit", "-q", "-m", "one")
    head = git("rev-parse", "HEAD")
    (tmp_path / "untracked.txt").write_text("outputs do not make a checkout dirty")
    assert runinfo.git_revision(tmp_path) == {"revision": head, "dirty": False}
    (tmp_path / "a.txt").write_text("2")
    assert runinfo.git_revision(tmp_path) == {"revision": head, "dirty": True}


def test_collect_is_deterministic_and_round_trips(tmp_path: Path) -> None:
    config = {"common": {"rover_id": "r1"}, "evaluator": {"found_radius_m": 5.0}}
    info = runinfo.collect(config, 3, "fixed", 30.0)
    assert info == runinfo.collect(config, 3, "fixed", 30.0)  # no clock, no host
    assert (info["seed"], info["method"], info["minutes"]) == (3, "fixed", 30.0)
    assert info["config"] == config
    assert info["packages"]["numpy"] and info["packages"]["matplotlib"]
    assert set(info["packages"]) == set(runinfo.PACKAGES)
    assert runinfo.read(tmp_path) is None
    runinfo.write(tmp_path, info)
    assert runinfo.read(tmp_path) == info


def test_two_runs_of_one_mission_agree_on_their_outcome_however_their_processes_fared() -> None:
    from common.runinfo import outcome

    def report(mission_id: str, wall: float, restarts: int, missing: list[str]) -> dict:
        return {
            "rocks_found": 12, "wall_s": wall,
            "run": {"mission_id": mission_id, "seed": 3,
                    "config": {"common": {"mission_id": mission_id, "x": 1}}},
            "health": {"services": {"router": {"restarts": restarts}}, "missing": missing},
        }

    a, b = report("m-a", 70.0, 0, []), report("m-b", 91.0, 2, [])
    assert outcome(a) == outcome(b)
    assert outcome(a) != outcome(report("m-c", 70.0, 0, ["link"]))  # a lost service shows
    assert outcome(a) != outcome({**a, "rocks_found": 11})
    assert outcome(a)["run"]["config"]["common"] == {"x": 1} and "mission_id" in a["run"]
