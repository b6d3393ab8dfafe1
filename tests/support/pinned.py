"""Run a test module's probe in a child process with the numeric paths pinned
(`common.numerics.pinned_env`), as the golden-value tests compare bit for bit."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from common import numerics

REPO = Path(__file__).resolve().parents[2]


def run_pinned(module: str, timeout: float) -> Any:
    """``python -m <module> --json`` in a pinned child; its last stdout line as JSON."""
    proc = subprocess.run(
        [sys.executable, "-m", module, "--json"],
        cwd=REPO,
        env=numerics.pinned_env(),
        capture_output=True,
        text=True,
        check=False,
        timeout=timeout,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{module} child failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.splitlines()[-1])
