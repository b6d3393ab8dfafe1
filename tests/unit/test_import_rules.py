"""The pure modules stay pure: importing one loads neither zenoh nor the bus (STYLE.md, item 1).

Each module is imported in a fresh interpreter, so what it pulls in is what ``sys.modules``
holds afterwards, not what an earlier test happened to import.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

#: What a pure module must not load: the zenoh binding and the modules that open sessions.
FORBIDDEN = ("zenoh", "common.bus", "common.router")

#: The logic that must be importable and testable without a bus.
PURE = (
    "services.map_server.maps",
    "services.coarse_planner.planner",
    "services.fine_planner.planner",
    "services.executive.schedule",
    "services.perception.localise",
    "common.ergodic",
    "common.requests",
    "common.bus_config",
    "common.inbox",
)


def loaded_by(module: str) -> list[str]:
    """The `FORBIDDEN` modules in ``sys.modules`` after importing ``module`` alone."""
    code = (
        "import importlib, json, sys\n"
        f"importlib.import_module({module!r})\n"
        f"print(json.dumps(sorted(m for m in {FORBIDDEN!r} if m in sys.modules)))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=240
    )
    assert done.returncode == 0, done.stderr
    return list(json.loads(done.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("module", PURE)
def test_a_pure_module_loads_neither_zenoh_nor_the_bus(module: str) -> None:
    assert loaded_by(module) == []


def test_the_check_sees_a_module_that_imports_the_bus() -> None:
    """The control: a service shell imports the bus, and the check says so."""
    assert loaded_by("common.service") == ["common.bus", "zenoh"]
