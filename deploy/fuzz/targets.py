"""The ports under fuzz, read from the wiring table (`common.wiring.NODES`), and what each may
change.

Every ``serve`` port of a service under test is a `Target` called with the credentials of its
rightful caller (the first role that declares the call); every ``sub`` port of the services
under test is a target published with the credentials of its rightful publisher, one target
per published key (the clock reaches four subscribers at once). ``domain`` groups the targets
whose cases may touch the same state, so domains run in parallel and the targets of one
domain one after the other; ``mutating`` says whether a request the contract accepts may
legitimately change that state (a valid drive moves the rover), else nothing may change
whatever the reply.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from common.keys import RoverKeys
from common.messages import Message
from common.wiring import KEYS, NODES, Port, chunks_intersect

#: The services the fuzzer brings up and whose ports it fuzzes. The executive is left out: it
#: would drive the mission (and the state the probes watch) on its own.
SERVICES = (
    "sim_bridge", "map_server", "perception", "coarse_planner", "fine_planner",
    "evaluator", "link", "ground",
)

#: Served keys whose valid requests change state by design (what the probes watch).
MUTATING_SERVES = {
    "drive": "moves the rover and its clock",
    "point_camera": "slews the mast and charges mission time",
    "capture": "charges mission time for the image",
    "advance": "advances the mission clock",
    "map_update": "changes Phi_c and appends to the journal",
    "classify": "publishes the image's label (and a detection)",
}
#: Published keys whose valid messages change a watched state by design.
MUTATING_SUBS = {"uplink_prior": "an uplinked prior changes Phi_c"}

#: Which probed state a service's ports can touch (`deploy.fuzz.probes`).
DOMAIN_OF_SERVICE = {
    "sim_bridge": "sim_bridge",
    "map_server": "map_server",
    "perception": "perception",
    "coarse_planner": "coarse_planner",
    "fine_planner": "fine_planner",
}


@dataclass(frozen=True)
class Subscriber:
    """One service's subscription port on a fuzzed key."""

    service: str
    port: Port

    @property
    def types(self) -> tuple[type[Message], ...]:
        return self.port.types

    @property
    def limit(self) -> int:
        return self.port.limit

    @property
    def accepts_any(self) -> bool:
        """A relay, or a port of several types: the subscription decodes any registered
        message (`common.service.Service.subscribe`) and the service sorts them."""
        return self.port.relay or isinstance(self.port.msg, tuple)


@dataclass(frozen=True)
class Target:
    """A port under fuzz: where cases go, as whom, and what the answers may do."""

    name: str  # e.g. "map_server serve map_update", "sub clock"
    kind: str  # "serve" or "sub"
    key_name: str  # the `KEYS` name of the port
    key: str  # the concrete key expression cases are sent on
    role: str  # the rightful caller (serve) or publisher (sub)
    types: tuple[type[Message], ...]
    limit: int  # payload limit of the receiving side [bytes]
    domain: str
    mutating: str = ""  # why a valid case may change the domain's state ("": it may not)
    service: str = ""  # the server (serve)
    subscribers: tuple[Subscriber, ...] = field(default=())
    relay: bool = False

    @property
    def accepts_any(self) -> bool:
        return self.kind == "sub" and any(s.accepts_any for s in self.subscribers)

    @property
    def services(self) -> tuple[str, ...]:
        """The processes a case reaches."""
        return (self.service,) if self.kind == "serve" else tuple(
            s.service for s in self.subscribers
        )


def _caller(key_name: str) -> str:
    callers = [n for n, ports in NODES.items() for p in ports if p.kind == "call"
               and p.key == key_name]
    if not callers:
        raise LookupError(f"nobody calls {key_name!r}")
    return callers[0]


def _publisher(keys: RoverKeys, sub_key: str) -> tuple[str, str]:
    """(role, concrete key) of the first declared publisher whose key meets ``sub_key``."""
    want = keys.key(sub_key)
    for role, ports in NODES.items():
        for p in ports:
            if p.kind == "pub" and chunks_intersect(keys.key(p.key), want):
                have = keys.key(p.key)
                if "*" not in have:
                    return role, have
                return role, want if "*" not in want else want.replace("**", "fuzz")
    raise LookupError(f"nobody publishes on {want}")


def targets(rover_id: str = "r1", services: tuple[str, ...] = SERVICES) -> list[Target]:
    """Every serve and sub port of ``services``, in wiring-table order."""
    keys = RoverKeys(rover_id)
    out: list[Target] = []
    subs: dict[str, list[tuple[Subscriber, str, str]]] = {}
    for service in services:
        for port in NODES[service]:
            if port.kind == "serve":
                out.append(Target(
                    name=f"{service} serve {port.key}",
                    kind="serve",
                    key_name=port.key,
                    key=keys.key(port.key),
                    role=_caller(port.key),
                    types=port.types,
                    limit=port.limit,
                    domain=DOMAIN_OF_SERVICE.get(service, service),
                    mutating=MUTATING_SERVES.get(port.key, ""),
                    service=service,
                ))
            elif port.kind == "sub":
                role, key = _publisher(keys, port.key)
                subs.setdefault(key, []).append((Subscriber(service, port), role, port.key))
    for key, entries in subs.items():
        subscribers = tuple(s for s, _, _ in entries)
        role, key_name = entries[0][1], entries[0][2]
        relay = any(s.port.relay for s in subscribers)
        mutating = next((MUTATING_SUBS[k] for _, _, k in entries if k in MUTATING_SUBS), "")
        types = tuple(dict.fromkeys(t for s in subscribers for t in s.types))
        out.append(Target(
            name=f"sub {key_name}" + ("" if "*" not in KEYS[key_name].path else f" ({key})"),
            kind="sub",
            key_name=key_name,
            key=key,
            role=role,
            types=types,
            limit=max(s.limit for s in subscribers),
            domain="map_server" if mutating else "subscribers",
            mutating=mutating,
            subscribers=subscribers,
            relay=relay,
        ))
    return out
