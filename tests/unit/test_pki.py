"""One identity per process (issue 28, item 2): each role on each rover has its own certificate
(CN ``<role>.<rover>``) in its own 0700 directory, certificates are short-lived, and only the
provisioning step reads the CA key: the launcher's check and start never open it."""

from __future__ import annotations

import datetime as dt
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common import security
from common.security import (
    CERT_DAYS,
    SecurityError,
    acl_config,
    ca_key_path,
    check_pki,
    credentials,
    ensure_pki,
    identity_dir,
)
from common.wiring import roles
from deploy import up

ROLES = ["executive", "map_server", "observer"]
_OPENED: list[str] = []
_WATCHING = False


def _hook(event: str, args: tuple) -> None:
    if _WATCHING and event == "open" and args and isinstance(args[0], str | bytes | Path):
        _OPENED.append(str(args[0] if not isinstance(args[0], bytes) else args[0].decode()))


sys.addaudithook(_hook)  # audit hooks cannot be removed: it records only while _WATCHING


@pytest.fixture
def opened() -> Iterator[list[str]]:
    """The paths this process opens while the test body runs (sys.addaudithook)."""
    global _WATCHING
    _OPENED.clear()
    _WATCHING = True
    try:
        yield _OPENED
    finally:
        _WATCHING = False


def _cert(pki: Path, role: str, rover: str) -> x509.Certificate:
    home = identity_dir(pki, role, rover)
    return x509.load_pem_x509_certificate((home / "cert.pem").read_bytes())


def test_each_identity_names_role_and_rover_in_its_own_0700_directory(tmp_path: Path) -> None:
    ensure_pki(tmp_path, ROLES, rovers=["r1", "r2"])
    for rover in ("r1", "r2"):
        for role in ROLES:
            home = identity_dir(tmp_path, role, rover)
            assert home.name == f"{role}.{rover}"
            assert home.stat().st_mode & 0o777 == 0o700, home
            assert (home / "key.pem").stat().st_mode & 0o777 == 0o600
            cert = _cert(tmp_path, role, rover)
            cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
            assert cn == f"{role}.{rover}"
            eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
            assert list(eku) == [ExtendedKeyUsageOID.CLIENT_AUTH]
            life = cert.not_valid_after_utc - cert.not_valid_before_utc
            assert life <= dt.timedelta(days=CERT_DAYS, minutes=5)
            assert (home / "ca.pem").read_bytes() == (tmp_path / "ca.pem").read_bytes()
    assert ca_key_path(tmp_path).parent.stat().st_mode & 0o777 == 0o700
    assert not (identity_dir(tmp_path, "executive", "r1") / "ca.key").exists()


def test_the_rules_name_each_identity_with_its_own_rover_s_keys() -> None:
    config = acl_config(["r1", "r2"])
    subjects = {s["id"]: s["cert_common_names"] for s in config["subjects"]}
    assert subjects["executive.r1"] == ["executive.r1"] and "executive" not in subjects
    rules = {r["id"]: r for r in config["rules"]}
    policy = next(p for p in config["policies"] if p["subjects"] == ["executive.r1"])
    exprs = {e for rid in policy["rules"] for e in rules[rid]["key_exprs"]}
    assert "rover/r1/sim/drive" in exprs
    assert not any(e.startswith(("rover/r2/", "ground/r2/")) for e in exprs), sorted(exprs)


def test_the_check_finds_what_to_issue_without_opening_the_ca_key(
    tmp_path: Path, opened: list[str]
) -> None:
    assert check_pki(tmp_path, ROLES) == ["ca: missing"]
    ensure_pki(tmp_path, ROLES)
    assert any(p.endswith("ca.key") for p in opened)  # the hook sees provisioning read it
    opened.clear()
    assert check_pki(tmp_path, ROLES) == []
    (identity_dir(tmp_path, "map_server", "r1") / "cert.pem").unlink()
    assert check_pki(tmp_path, ROLES) == ["map_server.r1: missing"]
    identity_dir(tmp_path, "executive", "r1").chmod(0o755)
    assert "executive.r1: readable by others" in check_pki(tmp_path, ROLES)
    assert not [p for p in opened if p.endswith("ca.key")], opened


def test_certificates_are_short_lived_and_renewed_before_they_expire(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ensure_pki(tmp_path, ROLES, days=3)
    assert check_pki(tmp_path, ROLES) == []
    later = dt.datetime.now(dt.UTC) + dt.timedelta(days=2.5)
    monkeypatch.setattr(security, "_now", lambda: later)
    assert set(check_pki(tmp_path, ROLES)) >= {f"{r}.r1: expiring" for r in ROLES}
    issued = ensure_pki(tmp_path, ROLES, days=3)
    assert "executive.r1: expiring" in issued


def test_with_the_ca_key_kept_elsewhere_a_valid_pki_still_serves(tmp_path: Path) -> None:
    ensure_pki(tmp_path, ROLES)
    ca_key_path(tmp_path).rename(tmp_path / "offline.key")
    assert ensure_pki(tmp_path, ROLES) == []  # nothing to issue: the key is not needed
    assert credentials(tmp_path, "executive", "r1").cert.exists()
    (identity_dir(tmp_path, "executive", "r1") / "cert.pem").unlink()
    with pytest.raises(SecurityError, match="no certificate authority"):
        ensure_pki(tmp_path, ROLES)
    assert (tmp_path / "ca.pem").exists()  # never replaced by a new CA


def test_the_launcher_s_provisioning_check_never_opens_the_ca_key(
    tmp_path: Path, opened: list[str]
) -> None:
    """up.py's own code path on a provisioned machine: the check, then nothing to do."""
    ensure_pki(tmp_path, rovers=["r1"])
    opened.clear()
    assert up.provision(tmp_path, "r1") == []
    assert opened and not [p for p in opened if "ca.key" in p], opened


def test_a_service_is_given_its_own_identity_directory_alone(tmp_path: Path) -> None:
    argv = up.identity(tmp_path, "perception", "r1")
    assert argv == ["--set", f'bus.security.identity_dir="{tmp_path}/ids/perception.r1"']
    assert all(str(tmp_path / "ca") not in a for a in argv)


def test_every_role_of_the_wiring_is_provisioned(tmp_path: Path) -> None:
    ensure_pki(tmp_path)
    names = {p.name for p in (tmp_path / "ids").iterdir()}
    assert names == {f"{r}.r1" for r in roles()} | {"router"}
