"""An in-process Zenoh router: mutual TLS, the generated access rules, explicit limits.

`deploy/router.py` runs one as a process; the tests and benchmarks start one in-process. Its
configuration models are `common.bus_config`'s (`RouterSecurity`, `RouterLimits`).
"""

from __future__ import annotations

import json
from typing import Any

import zenoh

from common.bus import init_zenoh_log
from common.bus_config import ROUTER_QUERY_TIMEOUT_MS, RouterLimits, RouterSecurity
from common.security import (
    ROUTER_ROLE,
    SecurityError,
    acl_config,
    credentials,
    identity_credentials,
    tls_listen_config,
)


class Router:
    """An in-process Zenoh router (zenohd is on neither PyPI nor Debian here).

    With ``security`` it listens on tls/ endpoints, demands a client certificate from the
    deployment's CA and enforces the access rules generated from the wiring table
    (`common.security.acl_config`); ``extra_roles`` adds roles beyond the table (tests).
    ``limits`` bound what a connection may hold before it is a session (default
    `RouterLimits()`; `ZENOH_DEFAULT_LIMITS` for comparison in `deploy.benchmarks.flood`).
    """

    def __init__(
        self,
        listen: list[str],
        admin: bool = True,
        security: RouterSecurity | None = None,
        extra_roles: dict[str, Any] | None = None,
        extra_grants: dict[str, Any] | None = None,
        limits: RouterLimits | None = None,
    ) -> None:
        init_zenoh_log()
        limits = limits or RouterLimits()
        listen = [limits.endpoint(e) for e in listen]
        conf: dict[str, Any] = {
            "mode": "router",
            "listen": {"endpoints": listen},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "adminspace": {"enabled": admin},
            # the router would end a query after its default 10 s with no reply at all: the
            # caller's own timeout (a drive may take minutes on a slow machine) decides
            "queries_default_timeout": ROUTER_QUERY_TIMEOUT_MS,
        }
        if security is not None:
            bad = [e for e in listen if not e.startswith("tls/")]
            if bad:
                raise SecurityError(f"a secured router listens on tls/ endpoints, not {bad}")
            cred = (identity_credentials(security.identity_dir) if security.identity_dir
                    else credentials(security.pki_dir, ROUTER_ROLE))
            conf["transport"] = {"link": {"tls": tls_listen_config(cred)}}
            conf["access_control"] = acl_config(security.rover_ids, extra_roles, extra_grants)
        conf.setdefault("transport", {})["unicast"] = limits.transport()
        self.secured = security is not None
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))

    @property
    def locators(self) -> list[str]:
        """Endpoints the router really listens on (port 0 resolved), from the admin space."""
        zid = str(self.session.zid())
        for reply in self.session.get(f"@/{zid}/router", timeout=2.0):
            if reply.ok is not None:
                return list(json.loads(reply.ok.payload.to_bytes()).get("locators", []))
        return []

    def close(self) -> None:
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
