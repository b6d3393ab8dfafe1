"""The router's connection limits (issue 28, item 6) on a real secured router: the limits are
applied, and what they cannot do with zenoh 1.10.2 is pinned (docs/security.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.bus_config import RouterLimits, RouterSecurity
from common.router import Router
from common.security import ensure_pki
from deploy.benchmarks.flood import JOIN_LIMIT_S, idle_drop_s, measure


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Identities of rover r1: the flood benchmark's router carries r1 alone (an identity
    names its rover, issue 28 item 2)."""
    path = tmp_path_factory.mktemp("pki-r1")
    ensure_pki(path, rovers=["r1"])
    return path


def test_an_idle_connection_is_dropped_after_the_handshake_timeout(pki: Path) -> None:
    """The TLS handshake timeout reaches zenoh (it is read per endpoint, after ``#``)."""
    limits = RouterLimits(tls_handshake_timeout_ms=1500)
    with Router(["tls/127.0.0.1:0"], security=RouterSecurity(pki_dir=str(pki)),
                limits=limits) as router:
        endpoint = next(loc for loc in router.locators if loc.startswith("tls/127.0.0.1:"))
        host, _, port = endpoint.removeprefix("tls/").rpartition(":")
        assert 1.2 < idle_drop_s(host, int(port), timeout_s=9.0) < 7.0  # zenoh's default: 10 s


@pytest.mark.xfail(
    strict=True,
    reason="zenoh 1.10.2's TLS listener sleeps 100 ms after every failed handshake "
    "(TLS_ACCEPT_THROTTLE_TIME, fixed at build time): 150 connections closed at once stop new "
    "sessions for about 15 s, and no configuration changes that",
)
def test_a_session_joins_within_5_s_of_a_burst_of_refused_connections(pki: Path) -> None:
    """150 (a 15 s stall) rather than 80: on a loaded machine opening the burst takes seconds
    the router spends draining it, and an 8 s stall could shrink below 5 s (a strict xpass)."""
    result = measure(pki, RouterLimits(), "closed", 150, 1.0)
    assert result["join_max_s"] <= JOIN_LIMIT_S, result


def test_a_handful_of_held_connections_does_not_delay_a_join(pki: Path) -> None:
    """The measurement itself, on a flood too small to matter (5 connections, 1 s)."""
    result = measure(pki, RouterLimits(), "held", 5, 1.0)
    assert result["all_within_limit"] and result["failed_joins"] == 0, result
