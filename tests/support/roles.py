"""Roles of the test suite beyond the wiring table, for the test router's access rules.

- ``tester``: the test process itself, playing any service's side of any port (each test
  drives one real service through its declared keys), plus a free ``test/**`` namespace for
  the bus façade's own tests. The security tests never use it: they use the real roles.
- ``echo``: `tests.support.echo_service`, with the ports it declares.
"""

from __future__ import annotations

from common.security import Grant
from common.wiring import NODES, WATCH, Port, Role
from tests.support.echo_service import EchoService

MESSAGES = (
    "put",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


def _every_port() -> tuple[Port, ...]:
    ports = {(p.kind, p.key): p for ports in NODES.values() for p in ports}
    mirrored = {
        "pub": "sub",
        "sub": "pub",
        "serve": "call",
        "call": "serve",
    }
    for (kind, key), port in list(ports.items()):
        if kind in mirrored:
            ports.setdefault(
                (mirrored[kind], key),
                Port(mirrored[kind], key, port.msg, port.reply, relay=port.relay),
            )
    ports[("watch", "alive")] = WATCH
    return tuple(ports.values())


TEST_ROLES: dict[str, Role] = {
    "tester": Role("tester", _every_port(), token=False, doc="the test process"),
    "echo": Role("echo", EchoService.ports),
}

TEST_GRANTS: dict[str, list[Grant]] = {
    "tester": [
        *((flow, message, "test/**") for message in MESSAGES for flow in ("ingress", "egress")),
        ("ingress", "liveliness_token", "rover/*/alive/*"),  # stands in for absent services
        ("ingress", "liveliness_token", "rover/*/alive/*/*"),  # and claims their roles
    ],
}
