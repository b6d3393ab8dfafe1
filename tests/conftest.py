"""Shared fixtures: an in-process Zenoh router on a free port, bus sessions, service processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.router import Router
from common.security import ANY_ROVER, ensure_pki
from common.wiring import roles
from tests.support.roles import TEST_GRANTS, TEST_ROLES

REPO = Path(__file__).resolve().parent.parent

#: The slow tier, in one place: every integration test (real processes over a real router) and
#: the unit tests that train, render or simulate for many seconds (each over ~10 s on a quiet
#: 2-core machine). ``python -m pytest -m "not slow"`` is the inner loop; CI runs everything.
SLOW_UNIT = (
    "tests/unit/test_drive_regression.py",
    "tests/unit/test_perception_model.py::test_seg_training_is_reproducible_and_learns_the_count",
    "tests/unit/test_perception_model.py::test_training_is_reproducible_and_beats_chance",
    "tests/unit/test_perception_imports.py",
    "tests/unit/test_study_series.py",
    "tests/unit/test_simulation.py::test_deterministic_images_and_physics_across_processes",
    "tests/unit/test_simulation.py::test_a_restored_simulation_goes_on_bit_for_bit",
    "tests/unit/test_simulation.py::test_default_physics_rate_drives_like_240_hz",
    "tests/unit/test_figures.py::test_redraw_from_the_files_of_a_run",
    "tests/unit/test_time_model.py::test_free_slews_move_the_simulated_mast_in_no_mission_time",
    "tests/unit/test_truth.py",
    "tests/unit/test_schedule.py::test_steps_since_the_last_plan_stay_within_the_request_bound",
    "tests/unit/test_geometry_model.py::test_the_cli_writes_the_tables_and_ceilings_bound_the_",
    "tests/unit/test_sim_probe.py",
    "tests/unit/test_import_rules.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the slow tier (`SLOW_UNIT` and tests/integration/) ``slow``."""
    for item in items:
        nodeid = item.nodeid
        if nodeid.startswith("tests/integration/") or nodeid.startswith(SLOW_UNIT):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The test deployment's CA and credentials: every role of the wiring table plus the
    test roles (tests/support/roles.py), each an identity for any rover (``<role>.*``: the
    tests use many rover ids on one router)."""
    path = tmp_path_factory.mktemp("pki")
    ensure_pki(path, [*roles(), *TEST_ROLES], rovers=[ANY_ROVER])
    return path


@pytest.fixture(scope="session")
def router(pki: Path) -> Iterator[Router]:
    """The secured router every test shares: mutual TLS, access rules for any rover id."""
    security = RouterSecurity(pki_dir=str(pki), rover_ids=[ANY_ROVER])
    with Router(
        ["tls/127.0.0.1:0"], security=security, extra_roles=TEST_ROLES, extra_grants=TEST_GRANTS
    ) as r:
        yield r


@pytest.fixture(scope="session")
def endpoint(router: Router) -> str:
    locators = [loc for loc in router.locators if loc.startswith("tls/127.0.0.1:")]
    assert locators, f"router has no loopback locator: {router.locators}"
    return locators[0]


def config_as(endpoint: str, pki: Path, role: str) -> BusConfig:
    return BusConfig(
        connect=[endpoint],
        connect_timeout_ms=5000,
        lease_ms=1000,
        security=BusSecurity(pki_dir=str(pki), role=role),
    )


@pytest.fixture
def bus_config(endpoint: str, pki: Path) -> BusConfig:
    """The test process's own session: the ``tester`` role."""
    return config_as(endpoint, pki, "tester")


@pytest.fixture
async def bus(bus_config: BusConfig) -> AsyncIterator[Bus]:
    async with Bus(bus_config) as b:
        yield b


class ServiceProcess:
    """A service started as its own OS process (subprocess, never fork)."""

    def __init__(self, module: str, args: list[str], log_path: Path) -> None:
        self.log_path = log_path
        self._fh = open(log_path, "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-u", "-m", module, *args],
            cwd=REPO,
            stdout=self._fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def signal(self, sig: int) -> None:
        os.killpg(self.proc.pid, sig)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def log(self) -> str:
        self._fh.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.proc.wait(timeout=5)
        self._fh.close()


@pytest.fixture
def start_service(endpoint: str, pki: Path, tmp_path: Path) -> Iterator:
    started: list[ServiceProcess] = []

    def _start(module: str, *args: str, rover_id: str = "t1") -> ServiceProcess:
        name = module.replace(".", "_")
        proc = ServiceProcess(
            module,
            [
                "--connect",
                endpoint,
                "--pki",
                str(pki),
                "--rover-id",
                rover_id,
                "--set",
                f'state_dir="{tmp_path / "state"}"',
                *args,
            ],
            tmp_path / f"{name}-{len(started)}-{time.monotonic_ns()}.log",
        )
        started.append(proc)
        return proc

    yield _start
    for proc in started:
        proc.stop()
