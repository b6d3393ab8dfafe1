"""How a process joins the Zenoh network and how the router is set up: configuration only.

`BusConfig` (with `BusSecurity`) is what a process reads from ``[common.bus]``; `RouterSecurity`
and `RouterLimits` are the in-process router's (`common.router.Router`). Pure module: it
builds configuration dicts and reads credentials; `common.bus` and `common.router` hand them to
zenoh, so a config model can be imported (and validated) without zenoh.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, Field, model_validator

from common.security import (
    DEFAULT_ROVER,
    Credentials,
    SecurityError,
    credentials,
    identity_credentials,
    tls_connect_config,
)


class BusSecurity(BaseModel):
    """How a process proves who it is (docs/security.md)."""

    mode: Literal["mtls", "insecure"] = Field(
        "mtls",
        description="mtls: TLS with a client certificate per role, access control at the "
        "router (the default); insecure: plain tcp, no authentication (explicit opt-out)",
    )
    pki_dir: str = Field(
        "runs/pki", description="directory of the deployment's CA and role credentials"
    )
    role: str | None = Field(
        None, description="the role to authenticate as; default: the service's own name"
    )
    rover: str | None = Field(
        None,
        description="the rover of the identity (CN <role>.<rover>); default: the service's "
        "rover_id (r1 for tools)",
    )
    identity_dir: str | None = Field(
        None,
        description="this process's own identity directory (ca.pem, cert.pem, key.pem), as "
        "up.py passes it: the only credentials path the process gets; pki_dir is then unused",
    )


class BusConfig(BaseModel):
    """How a process joins the Zenoh network."""

    mode: Literal["client", "peer"] = Field("client", description="zenoh session mode")
    connect: list[str] = Field(
        default_factory=lambda: ["tls/127.0.0.1:7447"],
        description="router endpoints; several for redundancy or multi-host setups",
    )
    listen: list[str] = Field(
        default_factory=list, description="endpoints to listen on (peer mode only)"
    )
    lease_ms: int = Field(
        3000, gt=0, description="transport lease [ms]: how fast a frozen peer is dropped"
    )
    connect_timeout_ms: int = Field(
        -1, description="how long to wait for a router at start [ms]; -1 waits forever"
    )
    security: BusSecurity = Field(default_factory=BusSecurity)
    vouched: dict[str, str] = Field(
        default_factory=dict,
        max_length=256,
        description="service -> zenoh id of its session, as the launcher that started them "
        "knows it: a role that two sessions claim when this process first looks is trusted "
        "to the vouched one (`ClaimBook`)",
    )
    reply_window: int = Field(
        64,
        ge=0,
        le=4096,
        description="answers remembered per served key for repeated request ids [count]",
    )

    @model_validator(mode="after")
    def _endpoints_match_security(self) -> BusConfig:
        """mtls: only tls/ endpoints (a tcp/ one would be a silent downgrade). insecure (an
        explicit opt-out): a tls/ endpoint means the same host and port over tcp/."""
        if self.security.mode == "insecure":
            self.connect = [_as_tcp(e) for e in self.connect]
            self.listen = [_as_tcp(e) for e in self.listen]
        want = "tls/" if self.security.mode == "mtls" else "tcp/"
        for endpoint in [*self.connect, *self.listen]:
            if not endpoint.startswith(want):
                hint = (
                    "mutual TLS needs tls/ endpoints (or security.mode = insecure)"
                    if want == "tls/"
                    else "an insecure bus uses tcp/ endpoints"
                )
                raise ValueError(f"endpoint {endpoint!r}: {hint}")
        return self

    def credentials(self, role: str | None, rover: str | None = None) -> Credentials | None:
        """The credentials of the role on the rover (None when insecure): the identity
        directory if one is given, else the PKI's; `SecurityError` if they are missing."""
        if self.security.mode == "insecure":
            return None
        if self.security.identity_dir:
            return identity_credentials(self.security.identity_dir)
        who = self.security.role or role
        if not who:
            raise SecurityError("mutual TLS: no role to authenticate as (security.role)")
        where = self.security.rover or rover or DEFAULT_ROVER
        return credentials(self.security.pki_dir, who, where)

    def zenoh_settings(self, cred: Credentials | None = None) -> dict[str, Any]:
        """The session's zenoh configuration (JSON; the bus opens it with
        ``zenoh.Config.from_json5``): scouting off, the lease, TLS with ``cred`` if given."""
        conf: dict[str, Any] = {
            "mode": self.mode,
            "connect": {"endpoints": self.connect, "timeout_ms": self.connect_timeout_ms},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tx": {"lease": self.lease_ms}}},
            "queries_default_timeout": ROUTER_QUERY_TIMEOUT_MS,  # each request sets its own
        }
        if cred is not None:
            conf["transport"]["link"]["tls"] = tls_connect_config(cred)
        if self.mode == "peer":
            default = "tls/127.0.0.1:0" if cred is not None else "tcp/127.0.0.1:0"
            conf["listen"] = {"endpoints": self.listen or [default]}
        return conf


def _as_tcp(endpoint: str) -> str:
    return "tcp/" + endpoint.removeprefix("tls/") if endpoint.startswith("tls/") else endpoint


#: How long the router lets a query run before it ends it [ms]: longer than any request's
#: own timeout (the executive's longest, a drive, is 120 s).
ROUTER_QUERY_TIMEOUT_MS = 600_000


class RouterSecurity(BaseModel):
    """The router's side of mutual TLS and the access rules it enforces."""

    pki_dir: str = "runs/pki"
    rover_ids: list[str] = Field(default_factory=lambda: ["r1"])
    identity_dir: str | None = Field(
        None, description="the router's own identity directory (up.py passes it); else pki_dir's"
    )


class RouterLimits(BaseModel):
    """What a connection may hold at the router before it is a session (issue 28, item 6).

    Set explicitly, not left to zenoh's defaults (`ZENOH_DEFAULT_LIMITS`). They do not stop a
    flood of connections that never finish TLS: zenoh 1.10's TLS listener sleeps 100 ms after
    every failed handshake (``TLS_ACCEPT_THROTTLE_TIME``, fixed when zenoh is built), so each
    such connection, idle until the handshake timeout or closed at once, stops new sessions
    for 100 ms; docs/security.md has the measurement (`python -m deploy.bench flood`).
    """

    tls_handshake_timeout_ms: int = Field(
        10_000,
        gt=0,
        description="time a new connection has to finish the TLS handshake [ms]; zenoh's "
        "value: a shorter one makes an idle connection fail (and cost its 100 ms) sooner",
    )
    accept_timeout_ms: int = Field(
        5000,
        gt=0,
        description="time a TLS link has to finish zenoh's session handshake [ms]: an honest "
        "client needs milliseconds, a silent authenticated one holds an accept_pending slot",
    )
    accept_pending: int = Field(
        100, gt=0, description="links in zenoh's session handshake at once (after TLS) [count]"
    )
    max_sessions: int = Field(
        256,
        gt=0,
        description="sessions the router holds at once [count]: a deployment has about 15 per "
        "rover (services, recorder, tools)",
    )

    def transport(self) -> dict[str, Any]:
        """``transport/unicast`` of the router's zenoh configuration."""
        return {
            "accept_timeout": self.accept_timeout_ms,
            "accept_pending": self.accept_pending,
            "max_sessions": self.max_sessions,
        }

    def endpoint(self, endpoint: str) -> str:
        """A tls/ listen endpoint with the TLS handshake timeout in its configuration part
        (zenoh reads it per endpoint, after ``#``); one that sets it itself is left alone."""
        if not endpoint.startswith("tls/") or "tls_handshake_timeout_ms" in endpoint:
            return endpoint
        sep = ";" if "#" in endpoint else "#"
        return f"{endpoint}{sep}tls_handshake_timeout_ms={self.tls_handshake_timeout_ms}"


#: zenoh 1.10's own values of `RouterLimits` (its DEFAULT_CONFIG and zenoh-link-tls).
ZENOH_DEFAULT_LIMITS = RouterLimits(
    tls_handshake_timeout_ms=10_000, accept_timeout_ms=10_000, accept_pending=100,
    max_sessions=1000,
)

