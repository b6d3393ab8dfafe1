"""A short run of the intake fuzzer (``python -m deploy.fuzz``) against its own deployment.

About 200 cases per port, every serve and sub port of the services under test, each service
its own process over a secured router (the fuzzer's own credentials). The full run of 10,000
per port and its report are in docs/fuzz/.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

from deploy.fuzz.targets import targets

REPO = Path(__file__).resolve().parents[2]
PER_PORT = 200


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_short_fuzz_run_finds_nothing_and_sees_everything(tmp_path: Path) -> None:
    out = tmp_path / "fuzz"
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.fuzz", "--per-port", str(PER_PORT),
         "--port", str(_free_port()), "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert (out / "fuzz.json").exists(), proc.stderr[-3000:]
    report = json.loads((out / "fuzz.json").read_text())
    ports = {p["port"]: p for p in report["ports"]}
    assert set(ports) == {t.name for t in targets()}
    assert report["totals"] | {"replies": None} == {
        "ports": len(ports), "payloads": PER_PORT * len(ports), "min_per_port": PER_PORT,
        "replies": None, "crashes": 0, "unanswered": 0, "state_changes_from_invalid_input": 0,
        "unexpected_answers": 0, "replay_mismatches": 0,
    }, json.dumps([p for p in report["ports"] if p["findings"]], indent=1)[:3000]
    assert proc.returncode == 0

    # it really reached the intake's every check, and the probes saw what changed
    for p in ports.values():
        if p["kind"] == "serve":
            assert {"decode", "too_large"} <= set(p["replies"]), p["port"]
            assert p["replies"].get("ok", 0) + p["replies"].get("invalid", 0) > 0, p["port"]
        else:
            assert sum(p["drops_logged"].values()) > 0, p["port"]  # heard, and refused
    for group in (("sim_bridge serve drive", "sim_bridge serve capture"),
                  ("map_server serve map_update", "sub uplink_prior"),
                  ("perception serve classify",)):  # each probe saw valid input change state
        assert sum(ports[n]["state"]["changes_from_valid_ok_input"] for n in group) > 0, group
    for name in ("sim_bridge serve drive", "sim_bridge serve pose", "map_server serve phi_c",
                 "map_server serve map_update", "sub uplink_prior", "perception serve classify"):
        assert ports[name]["state"]["checks"] > 0, name
    assert report["tracebacks"] == {}
    assert sum(p["replies"].get("expired", 0) for p in ports.values()) > 0
    assert sum(p["replays"].get("same answer", 0) for p in ports.values()) > 0
    assert (out / "fuzz.md").read_text().startswith("# Fuzz run")
