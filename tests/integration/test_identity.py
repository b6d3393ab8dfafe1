"""One identity per process (issue 28, item 2), on real processes and a real router.

- up.py provisions a fresh machine by a separate, logged step (``python -m deploy.pki init``)
  and, on a provisioned one, starts without the CA key and never opens it;
- each process gets only its own identity directory (the configuration holds no PKI path);
- a role's key for one rover grants nothing on another rover of the same router.
"""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.keys import RoverKeys
from common.messages import Ack, DriveRequest
from common.requests import NoResponder
from common.router import Router
from common.security import ca_key_path, ensure_pki
from deploy import up
from tests.support.patience import patient
from tests.unit.test_pki import opened  # noqa: F401  (the audit-hook fixture)

REPO = Path(__file__).resolve().parents[2]
WAIT = patient(20.0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _up(pki: Path, out: Path) -> int:
    return up.main(["--only", "recorder", "--quiet", "--out", str(out), "--port",
                    str(_free_port()), "--pki", str(pki)])


def test_a_fresh_machine_is_provisioned_by_a_separate_step(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, opened: list[str]  # noqa: F811
) -> None:
    caplog.set_level(logging.INFO, logger="up")
    pki = tmp_path / "pki"
    assert _up(pki, tmp_path / "run1") == 0
    said = caplog.text
    assert "provisioning, a separate step: -m deploy.pki init" in said
    assert ca_key_path(pki).exists()  # made by that step ...
    assert not [p for p in opened if "ca.key" in p], "up.py itself opened the CA key"


def test_up_starts_without_the_ca_key_and_gives_each_process_its_own_identity(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, opened: list[str]  # noqa: F811
) -> None:
    pki = tmp_path / "pki"
    done = subprocess.run([sys.executable, "-m", "deploy.pki", "init", "--pki", str(pki)],
                          cwd=REPO, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    ca_key_path(pki).rename(tmp_path / "kept-offline.key")  # the CA key leaves the machine
    caplog.set_level(logging.INFO, logger="up")
    opened.clear()
    out = tmp_path / "run"
    assert _up(pki, out) == 0
    assert "provisioning" not in caplog.text
    assert not [p for p in opened if "ca.key" in p or p.endswith("offline.key")]
    config = (out / "config.json").read_text()
    assert str(pki) not in config  # no process finds the PKI through the configuration
    recorder = (out / "logs" / "recorder.log").read_text()
    assert "as recorder.r1" in recorder
    router = (out / "logs" / "router.log").read_text()
    assert "mutual TLS + access rules" in router


async def test_a_role_key_of_one_rover_grants_nothing_on_another(tmp_path: Path) -> None:
    """Two rovers on one router: r1's executive cannot drive r2 (issue 28: it could)."""
    pki = tmp_path / "pki"
    ensure_pki(pki, ["executive", "sim_bridge"], rovers=["ra", "rb"])
    port = _free_port()
    with Router([f"tls/127.0.0.1:{port}"],
                security=RouterSecurity(pki_dir=str(pki), rover_ids=["ra", "rb"])):

        def config(role: str, rover: str) -> BusConfig:
            return BusConfig(connect=[f"tls/127.0.0.1:{port}"], connect_timeout_ms=5000,
                             security=BusSecurity(pki_dir=str(pki), role=role, rover=rover))

        rb = RoverKeys("rb")

        async def drive(req: DriveRequest) -> Ack:
            return Ack(detail=f"drove to {req.x:g} {req.y:g}")

        async with (
            Bus(config("sim_bridge", "rb")) as sim,
            Bus(config("executive", "rb")) as own,
            Bus(config("executive", "ra")) as other,
        ):
            sim.serve(rb.drive, drive, DriveRequest)
            assert await own.wait_queryable(rb.drive, WAIT)
            ok = await own.request(rb.drive, DriveRequest(x=1, y=2), Ack, timeout=WAIT)
            assert ok.detail == "drove to 1 2"
            with pytest.raises(NoResponder):  # not even the claim of rb's simulator is seen
                await other.request(rb.drive, DriveRequest(x=1, y=2), Ack, timeout=2.0)
            with pytest.raises(NoResponder):  # and the query itself is denied at the router
                await other.request(rb.drive, DriveRequest(x=1, y=2), Ack, timeout=2.0,
                                    holder=None)
