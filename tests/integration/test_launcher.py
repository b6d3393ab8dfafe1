"""deploy/up.py: brings services up from a deployment file, names failures, bounds restarts."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _up(tmp_path: Path, deployment: str, *extra: str) -> subprocess.CompletedProcess[str]:
    """up.py on a test deployment, insecure: the test services are not roles of the wiring
    table (the secured launcher is what tests/integration/test_mission.py runs)."""
    dep = tmp_path / "deployment.toml"
    dep.write_text(deployment)
    return subprocess.run(
        [
            sys.executable,
            "deploy/up.py",
            "--deployment",
            str(dep),
            "--out",
            str(tmp_path / "out"),
            "--port",
            str(_free_port()),
            "--rover-id",
            "up1",
            "--insecure",
            *extra,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=90,
    )


ECHO = """
[[service]]
name = "echo"
module = "tests.support.echo_service"
args = ["--config", "{config}", "--connect", "{connect}", "--rover-id", "{rover_id}",
        "--set", 'state_dir="{out}/state"']
ready_timeout_s = 30
"""


def test_up_brings_services_up_and_exits_cleanly(tmp_path: Path) -> None:
    result = _up(tmp_path, ECHO, "--logs")
    assert result.returncode == 0, result.stderr + result.stdout
    assert "all 1 services up" in result.stderr
    assert "[          echo]" in result.stdout  # --logs: prefixed log streaming
    assert (tmp_path / "out" / "logs" / "echo.log").read_text().count("active") == 1


def test_up_keeps_service_logs_in_files_unless_asked(tmp_path: Path) -> None:
    result = _up(tmp_path, ECHO)
    assert result.returncode == 0, result.stderr + result.stdout
    assert "[          echo]" not in result.stdout + result.stderr
    assert (tmp_path / "out" / "logs" / "echo.log").read_text().count("active") == 1


def test_up_bounds_restarts_and_fails(tmp_path: Path) -> None:
    result = _up(
        tmp_path,
        """
[[service]]
name = "crasher"
module = "tests.support.crasher"
restart = "on-failure"
max_restarts = 2
restart_delay_s = 0.1
ready_timeout_s = 20
""",
    )
    assert result.returncode != 0
    assert "restart 2/2" in result.stderr and "giving up" in result.stderr
    assert "failing on purpose" in result.stderr  # its last log lines are shown


def test_up_names_a_service_that_does_not_come_up(tmp_path: Path) -> None:
    result = _up(
        tmp_path,
        ECHO.replace("ready_timeout_s = 30", "ready_timeout_s = 8")
        + """
[[service]]
name = "silent"
module = "tests.support.echo_service"
args = ["--config", "{config}", "--connect", "{connect}", "--rover-id", "other"]
ready_timeout_s = 3
""",
    )
    assert result.returncode == 1
    assert "not up after" in result.stderr and "silent" in result.stderr


def test_up_set_overrides_reach_the_resolved_config(tmp_path: Path) -> None:
    result = _up(
        tmp_path,
        ECHO,
        "--set",
        'echo.greeting="hi"',
        "--set",
        "common.log_level='DEBUG'",
    )
    assert result.returncode == 0, result.stderr
    resolved = json.loads((tmp_path / "out" / "config.json").read_text())
    assert resolved["echo"]["greeting"] == "hi"
    assert resolved["common"]["log_level"] == "DEBUG"
    assert resolved["coarse_planner"]["planner"]["horizon"] == 48  # the rest of mission.toml


def test_up_refuses_an_override_of_an_unknown_section(tmp_path: Path) -> None:
    result = _up(tmp_path, ECHO, "--set", "nosuch.key=1")
    assert result.returncode == 2
    assert "unknown section 'nosuch'" in result.stderr
