"""The whole wiring of the system in one table (the dora-rs dataflow idea, in code).

Two declarations, each fact once:

- `KEYS`: every key expression, by name, relative to ``rover/<id>/`` (or ``ground/<id>/``),
  with what travels on it and whether it is sealed (ground truth) or read-only;
- `NODES`: every service and its `Port`s: what it publishes, subscribes to, serves and
  calls, with message types and the largest payload it accepts. `roles` adds the tool roles
  (the ``observer`` of people and tools, the ``recorder``, the ROS 2 ``ros_bridge`` and
  ``ros_viewer``), whose ports follow from `NODES`. Its rows are written as `Node` classes
  (``ExecutivePorts.pose``), whose ports are typed (`Pub`, `Sub`, `Serve`, `Call`), so mypy
  checks every message a service sends and receives through them.

Generated from them: the key expressions services use (`common.keys.RoverKeys`), each
service's ports (`Service.ports`), who answers a request (`server_of`), the key table of
docs/architecture.md (`python -m deploy.docs`), and the router's access-control rules
(`common.security.acl_config`). A test checks that every subscription has a publisher and
every call a server of the same types (tests/unit/test_wiring.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, Literal, TypeVar, cast, overload

from common.messages import (
    AdvanceReply,
    AdvanceRequest,
    Classification,
    ClockTick,
    CoarsePlanReply,
    CoarsePlanRequest,
    DemReply,
    Detection,
    DetectionUpdate,
    DriveReply,
    DriveRequest,
    Empty,
    FinePlanEvent,
    FinePlanReply,
    FinePlanRequest,
    GroundImaged,
    GroundTruth,
    Heartbeat,
    HistoryReply,
    HistoryRequest,
    Image,
    ImageLabel,
    ImageTruth,
    LinkFrame,
    MapEvent,
    MapUpdateReply,
    Message,
    MissionDone,
    MissionStatus,
    OrbitalData,
    PhiCReply,
    PhiCRequest,
    PhiFReply,
    PlanEvent,
    PointCameraReply,
    PointCameraRequest,
    PriorUpdate,
    RoverState,
    SweepRequest,
    decode,
)

#: ``rover``/``ground``: under ``rover/<id>/`` or ``ground/<id>/``; ``ros``: a ROS 2 key of
#: rmw_zenoh's (services/ros_bridge), absolute, ``{rover}`` standing for the rover id.
Scope = Literal["rover", "ground", "ros"]
#: ``token``: declares liveliness tokens on the key (beyond its own ``alive/<name>``);
#: ``graph``: watches the liveliness tokens on the key (a ROS 2 graph).
PortKind = Literal["pub", "sub", "serve", "call", "watch", "token", "graph"]


@dataclass(frozen=True)
class Key:
    """One key expression: ``path`` under the scope's root (``*`` / ``**`` allowed)."""

    path: str
    doc: str
    scope: Scope = "rover"
    sealed: bool = False  # ground truth: the evaluator's alone, never an observer's
    readonly: bool = False  # a query without side effects: observers may call it


KEYS: dict[str, Key] = {
    # simulator bridge
    "clock": Key("sim/clock", "mission time (the simulator's)"),
    "odometry": Key("sim/odometry", "body and mast state during and after requests"),
    "drive": Key("sim/drive", "drive the wheels to a waypoint"),
    "point_camera": Key("sim/camera/point", "slew the mast"),
    "capture": Key("sim/camera/capture", "render a camera image"),
    "images": Key("sim/camera/images", "every captured image, as the capture returned it"),
    "pose": Key("sim/pose", "body and mast state", readonly=True),
    "dem": Key("sim/dem", "terrain elevation model (as from orbit)", readonly=True),
    "advance": Key("sim/advance", "let mission time pass, rover parked"),
    "orbital": Key("sim/orbital", "regions of interest known from orbit", readonly=True),
    # ground truth: evaluator only
    "truth": Key("truth/rocks", "rock positions and classes", sealed=True),
    "image_truth": Key("truth/images", "true label of every captured image", sealed=True),
    "sim_history": Key("truth/history", "odometry and image truth published so far", sealed=True),
    # perception
    "classify": Key("perception/classify", "classify an image, project its rock"),
    "detections": Key("perception/detections", "rocks seen, projected onto the terrain"),
    "image_labels": Key("perception/labels", "perception's label for every image"),
    "perception_history": Key(
        "perception/history", "labels and detections published so far", readonly=True
    ),
    "classifications": Key(
        "perception/classifications", "perception's answer for every image it classified"
    ),
    # map server
    "map_update": Key("map/update", "apply a prior, a detection or imaged ground"),
    "phi_c": Key("map/phi_c", "the coarse information map Phi_c", readonly=True),
    "phi_f": Key("map/phi_f", "build (or fetch) the frozen Phi_f of a camera sweep"),
    "map_events": Key("map/events", "every change of Phi_c"),
    "map_history": Key("map/history", "map events published so far", readonly=True),
    "phi_c_versions": Key("map/phi_c/versions", "Phi_c after every change (as the query answers)"),
    "phi_f_sweeps": Key("map/phi_f/sweeps", "the frozen Phi_f of every camera sweep, once"),
    # planners
    "coarse_plan": Key("planner/coarse/plan", "body ergodic trajectory (unicycle, T=48)"),
    "fine_plan": Key("planner/fine/plan", "camera ergodic trajectory (T=5)"),
    # executive
    "mission_status": Key("executive/status", "progress after every coarse step"),
    "mission_done": Key("executive/done", "the executive's last word"),
    "plan_events": Key("executive/plans", "every body plan adopted"),
    "executive_history": Key(
        "executive/history", "status, plans, downlinks and the last word so far", readonly=True
    ),
    "fine_plan_events": Key("executive/fine_plans", "every camera plan the fine planner returned"),
    # Earth-Mars link, rover side
    "uplink_all": Key("uplink/**", "what arrives on board from the ground"),
    "uplink_prior": Key("uplink/prior", "the science prior, on board"),
    "downlink_all": Key("downlink/**", "what the rover sends to the ground"),
    "downlink_status": Key("downlink/status", "status for the ground"),
    "downlink_detections": Key("downlink/detections", "detections for the ground"),
    "link_history": Key("link/history", "what the link delivered so far", readonly=True),
    # ground station side
    "ground_uplink_all": Key("uplink/**", "what the ground sends", scope="ground"),
    "ground_prior": Key("uplink/prior", "the science prior, sent", scope="ground"),
    "ground_received_all": Key("received/**", "what the ground hears", scope="ground"),
    # health: every service's heartbeat, published on health/<service> (implicit, like its
    # liveliness token)
    "health_all": Key("health/*", "heartbeats of the services' event loops"),
    "ground_history": Key("history", "what the ground sent so far", scope="ground", readonly=True),
    # ROS 2 over rmw_zenoh (services/ros_bridge): the rover is the ROS namespace
    # /rover/<id>; keys <domain>/<topic>/<type>/<hash>, tokens under @ros2_lv/<domain>/
    "ros_topics": Key(
        "*/rover/{rover}/**", "the rover's ROS 2 topics, CDR (rmw_zenoh's keys)", scope="ros"
    ),
    "ros_entities": Key(
        "@ros2_lv/*/*/*/*/*/%/%rover%{rover}/**",
        "liveliness tokens of the rover's ROS 2 node and publishers",
        scope="ros",
    ),
    "ros_graph": Key("@ros2_lv/*/**", "the ROS 2 graph (rmw_zenoh's liveliness tokens)",
                     scope="ros"),
}

#: The rover's ROS 2 namespace (services/ros_bridge): ``ros_topics`` and ``ros_entities``
#: above are its keys and tokens (``/`` -> ``%`` in a token's chunk).
ROS_NAMESPACE = "/rover/{rover}"

#: Liveliness tokens: one per service while it is active, ``alive/<service>``.
ALIVE_PATH = "alive/{service}"
ALIVE_ALL_PATH = "alive/*"
#: Heartbeats: every service publishes `Heartbeat` on ``health/<service>`` from its loop.
HEALTH_PATH = "health/{service}"


@dataclass(frozen=True, eq=False)
class Port:
    """One declared connection of a role: ``key`` names a `KEYS` entry.

    ``max_bytes`` bounds the payload the receiving side accepts before decoding it (requests
    for ``serve``, messages for ``sub``, replies for ``call``); None takes the largest
    ``MAX_BYTES`` of the message types involved.
    """

    kind: PortKind
    key: str
    msg: type[Message] | tuple[type[Message], ...] | None = None
    reply: type[Message] | None = None
    max_bytes: int | None = None
    relay: bool = False  # carries any message; ``msg`` names what is carried today

    def _fields(self) -> tuple[object, ...]:
        return (self.kind, self.key, self.msg, self.reply, self.max_bytes, self.relay)

    def __eq__(self, other: object) -> bool:
        """A value: a typed port (`Sub` ...) equals the plain `Port` of the same declaration."""
        return isinstance(other, Port) and self._fields() == other._fields()

    def __hash__(self) -> int:
        return hash(self._fields())

    @property
    def types(self) -> tuple[type[Message], ...]:
        if self.msg is None:
            return ()
        return self.msg if isinstance(self.msg, tuple) else (self.msg,)

    @property
    def decodes(self) -> type[Message] | None:
        """The one type a subscription to this port decodes; None: any message (a relay's
        port, or one of a few types)."""
        return self.msg if isinstance(self.msg, type) and not self.relay else None

    @property
    def limit(self) -> int:
        """Largest payload [bytes] the receiving side of this port accepts."""
        if self.max_bytes is not None:
            return self.max_bytes
        carried = self.types if self.kind != "call" else (self.reply,) if self.reply else ()
        return max((t.MAX_BYTES for t in carried), default=Message.MAX_BYTES)


M = TypeVar("M", bound=Message)
Q = TypeVar("Q", bound=Message)
R = TypeVar("R", bound=Message)
_A = TypeVar("_A", bound=Message)
_B = TypeVar("_B", bound=Message)
_C = TypeVar("_C", bound=Message)
#: One message type or a few (a port carrying any of them: their union).
Types = type[Message] | tuple[type[Message], ...]


# Typed ports (rclpy's typed handles): the same `Port`, its message types also in its static
# type, so `Service.publish`, `subscribe`, `serve` and `call` are checked by mypy. Invariant:
# a ``Pub[ClockTick]`` takes a ClockTick, not any Message.
class Pub(Port, Generic[M]):
    """A ``pub`` port: `Service.publish` sends an ``M`` on it."""


class Sub(Port, Generic[M]):
    """A ``sub`` port: `Service.subscribe` yields ``M``."""

    def decode(self, payload: bytes) -> M:
        """A payload heard on this port (a history's entry), decoded as a subscription does."""
        return cast(M, decode(payload, self.decodes))  # M is what `sub` inferred from msg


class Serve(Port, Generic[Q, R]):
    """A ``serve`` port: its handler takes a ``Q`` and answers an ``R``."""


class Call(Port, Generic[Q, R]):
    """A ``call`` port: `Service.call` sends a ``Q`` and returns the ``R`` replied."""


@overload
def pub(key: str, msg: type[M]) -> Pub[M]: ...
@overload
def pub(key: str, msg: tuple[type[_A], type[_B]]) -> Pub[_A | _B]: ...
def pub(key: str, msg: Types) -> Pub[Any]:
    return Pub("pub", key, msg)


@overload
def sub(key: str, msg: type[M]) -> Sub[M]: ...
@overload
def sub(key: str, msg: tuple[type[Message], ...]) -> Sub[Message]: ...
def sub(key: str, msg: Types) -> Sub[Any]:
    """Of a few types, any message is decoded (the link relays what comes): a ``Sub[Message]``."""
    return Sub("sub", key, msg)


@overload
def serve(key: str, msg: type[Q], reply: type[R]) -> Serve[Q, R]: ...
@overload
def serve(key: str, msg: tuple[type[_A], type[_B]], reply: type[R]) -> Serve[_A | _B, R]: ...
@overload
def serve(
    key: str, msg: tuple[type[_A], type[_B], type[_C]], reply: type[R]
) -> Serve[_A | _B | _C, R]: ...
def serve(key: str, msg: Types, reply: type[Message]) -> Serve[Any, Any]:
    return Serve("serve", key, msg, reply)


@overload
def call(key: str, msg: type[Q], reply: type[R]) -> Call[Q, R]: ...
@overload
def call(key: str, msg: tuple[type[_A], type[_B]], reply: type[R]) -> Call[_A | _B, R]: ...
def call(key: str, msg: Types, reply: type[Message]) -> Call[Any, Any]:
    return Call("call", key, msg, reply)


def relay_pub(key: str, msg: Types) -> Pub[Message]:
    """A relay's ``pub``: any message goes (``msg`` names what is carried today)."""
    return Pub("pub", key, msg, relay=True)


def relay_sub(key: str, msg: Types) -> Sub[Message]:
    """A relay's ``sub``: any message comes (``msg`` names what is carried today)."""
    return Sub("sub", key, msg, relay=True)


#: Watching the liveliness tokens of the services (``alive/*``): waits and health views.
WATCH = Port("watch", "alive")
CLOCK = sub("clock", ClockTick)


class Node:
    """One row of `NODES`: a service's ports as typed class attributes, each named after its
    `KEYS` entry, in the order declared (``ExecutivePorts.pose`` is a ``Call[Empty,
    RoverState]``). A service passes them to `Service.call` and the others."""

    service: ClassVar[str]

    def __init_subclass__(cls, service: str = "", **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.service = service
        for attr, port in cls._named():
            if attr != (port.key if port.kind != "watch" else "alive"):
                raise ValueError(f"{cls.__name__}.{attr} names the port on {port.key!r}")

    @classmethod
    def _named(cls) -> list[tuple[str, Port]]:
        return [(a, p) for a, p in vars(cls).items() if isinstance(p, Port)]

    @classmethod
    def row(cls) -> tuple[Port, ...]:
        return tuple(p for _, p in cls._named())


class SimBridgePorts(Node, service="sim_bridge"):
    clock = pub("clock", ClockTick)
    odometry = pub("odometry", RoverState)
    image_truth = pub("image_truth", ImageTruth)
    images = pub("images", Image)
    drive = serve("drive", DriveRequest, DriveReply)
    point_camera = serve("point_camera", PointCameraRequest, PointCameraReply)
    capture = serve("capture", Empty, Image)
    pose = serve("pose", Empty, RoverState)
    dem = serve("dem", Empty, DemReply)
    advance = serve("advance", AdvanceRequest, AdvanceReply)
    orbital = serve("orbital", Empty, OrbitalData)
    truth = serve("truth", Empty, GroundTruth)
    sim_history = serve("sim_history", HistoryRequest, HistoryReply)


class PerceptionPorts(Node, service="perception"):  # image messages carry their own time
    classify = serve("classify", Image, Classification)
    detections = pub("detections", Detection)
    image_labels = pub("image_labels", ImageLabel)
    perception_history = serve("perception_history", HistoryRequest, HistoryReply)
    classifications = pub("classifications", Classification)
    dem = call("dem", Empty, DemReply)


class MapServerPorts(Node, service="map_server"):
    clock = CLOCK
    map_update = serve(
        "map_update", (PriorUpdate, DetectionUpdate, GroundImaged), MapUpdateReply
    )
    phi_c = serve("phi_c", PhiCRequest, PhiCReply)
    phi_f = serve("phi_f", SweepRequest, PhiFReply)
    map_events = pub("map_events", MapEvent)
    map_history = serve("map_history", HistoryRequest, HistoryReply)
    phi_c_versions = pub("phi_c_versions", PhiCReply)
    phi_f_sweeps = pub("phi_f_sweeps", PhiFReply)
    uplink_prior = sub("uplink_prior", PriorUpdate)
    dem = call("dem", Empty, DemReply)


class CoarsePlannerPorts(Node, service="coarse_planner"):
    coarse_plan = serve("coarse_plan", CoarsePlanRequest, CoarsePlanReply)


class FinePlannerPorts(Node, service="fine_planner"):
    fine_plan = serve("fine_plan", FinePlanRequest, FinePlanReply)


class ExecutivePorts(Node, service="executive"):
    clock = CLOCK
    alive = WATCH
    pose = call("pose", Empty, RoverState)
    drive = call("drive", DriveRequest, DriveReply)
    point_camera = call("point_camera", PointCameraRequest, PointCameraReply)
    capture = call("capture", Empty, Image)
    advance = call("advance", AdvanceRequest, AdvanceReply)
    classify = call("classify", Image, Classification)
    phi_c = call("phi_c", PhiCRequest, PhiCReply)
    phi_f = call("phi_f", SweepRequest, PhiFReply)
    map_update = call("map_update", (DetectionUpdate, GroundImaged), MapUpdateReply)
    coarse_plan = call("coarse_plan", CoarsePlanRequest, CoarsePlanReply)
    fine_plan = call("fine_plan", FinePlanRequest, FinePlanReply)
    mission_status = pub("mission_status", MissionStatus)
    downlink_status = pub("downlink_status", MissionStatus)
    downlink_detections = pub("downlink_detections", Detection)
    mission_done = pub("mission_done", MissionDone)
    plan_events = pub("plan_events", PlanEvent)
    executive_history = serve("executive_history", HistoryRequest, HistoryReply)
    fine_plan_events = pub("fine_plan_events", FinePlanEvent)


class LinkPorts(Node, service="link"):
    """The link relays any topic; the types name what is carried today (wiring check)."""

    clock = CLOCK
    alive = WATCH
    ground_uplink_all = relay_sub("ground_uplink_all", (LinkFrame, PriorUpdate))
    downlink_all = relay_sub("downlink_all", (MissionStatus, Detection))
    uplink_all = relay_pub("uplink_all", PriorUpdate)
    ground_received_all = relay_pub("ground_received_all", (MissionStatus, Detection))
    link_history = serve("link_history", HistoryRequest, HistoryReply)
    executive_history = call("executive_history", HistoryRequest, HistoryReply)
    ground_history = call("ground_history", HistoryRequest, HistoryReply)


class GroundPorts(Node, service="ground"):
    clock = CLOCK
    alive = WATCH
    orbital = call("orbital", Empty, OrbitalData)
    ground_prior = pub("ground_prior", (LinkFrame, PriorUpdate))
    ground_received_all = sub("ground_received_all", (MissionStatus, Detection))
    ground_history = serve("ground_history", HistoryRequest, HistoryReply)
    link_history = call("link_history", HistoryRequest, HistoryReply)


class EvaluatorPorts(Node, service="evaluator"):
    clock = CLOCK
    alive = WATCH  # which publishers are up: whose history to read at start
    truth = call("truth", Empty, GroundTruth)
    pose = call("pose", Empty, RoverState)
    phi_c = call("phi_c", PhiCRequest, PhiCReply)
    dem = call("dem", Empty, DemReply)
    uplink_prior = sub("uplink_prior", PriorUpdate)
    odometry = sub("odometry", RoverState)
    detections = sub("detections", Detection)
    image_truth = sub("image_truth", ImageTruth)
    image_labels = sub("image_labels", ImageLabel)
    mission_status = sub("mission_status", MissionStatus)
    plan_events = sub("plan_events", PlanEvent)
    map_events = sub("map_events", MapEvent)
    mission_done = sub("mission_done", MissionDone)
    sim_history = call("sim_history", HistoryRequest, HistoryReply)
    perception_history = call("perception_history", HistoryRequest, HistoryReply)
    map_history = call("map_history", HistoryRequest, HistoryReply)
    executive_history = call("executive_history", HistoryRequest, HistoryReply)
    link_history = call("link_history", HistoryRequest, HistoryReply)


#: The rows of the wiring table, in order.
TABLE: tuple[type[Node], ...] = (
    SimBridgePorts, PerceptionPorts, MapServerPorts, CoarsePlannerPorts, FinePlannerPorts,
    ExecutivePorts, LinkPorts, GroundPorts, EvaluatorPorts,
)
#: The wiring table: every service and its ports (the `Node` classes above, as plain data).
NODES: dict[str, tuple[Port, ...]] = {node.service: node.row() for node in TABLE}


@dataclass(frozen=True)
class Role:
    """Who may connect: a service of `NODES` or a tool role; ``ports`` are its flows."""

    name: str
    ports: tuple[Port, ...]
    token: bool = True  # declares rover/<id>/alive/<name> and beats on health/<name>
    doc: str = ""
    #: key expressions (scope, path) it may declare a subscriber on beyond its ports' keys;
    #: what it receives is still filtered key by key
    extra_subscriptions: tuple[tuple[Scope, str], ...] = field(default=())


def observer_ports() -> tuple[Port, ...]:
    """People and tools (tap, zenoh CLI, launcher, recorder): every published key that is not
    sealed, the read-only queries, and the liveliness tokens. Never commands, never truth."""
    published = {p.key: p for ports in NODES.values() for p in ports if p.kind == "pub"}
    subs = tuple(
        Port("sub", name, port.msg) for name, port in published.items() if not KEYS[name].sealed
    )
    served = {p.key: p for ports in NODES.values() for p in ports if p.kind == "serve"}
    calls = tuple(
        Port("call", name, port.msg, port.reply)
        for name, port in served.items()
        if KEYS[name].readonly and not KEYS[name].sealed
    )
    return (*subs, *calls, WATCH, Port("sub", "health_all", Heartbeat))


#: A tool subscribes the whole namespace at once; what it receives is still filtered per key.
WHOLE_NAMESPACE: tuple[tuple[Scope, str], ...] = (("rover", "**"), ("ground", "**"))

#: The mission recorder (services/recorder): the observer's reading rights under its own
#: certificate, plus its own liveliness token (``alive/recorder``), so the launcher can start
#: the publishers after it and the recording is whole from t = 0. The observer holds no token:
#: a tool connecting as observer cannot pass itself off as the recorder.
RECORDER = "recorder"
#: The live ROS 2 view (services/ros_bridge): a part of the observer's reading rights, its own
#: token, and the rover's ROS 2 topics and graph tokens to write: nothing it could command.
ROS_BRIDGE = "ros_bridge"
#: A ROS 2 machine (rmw_zenoh_cpp) looking at the rover: the rover's ROS 2 topics and the ROS
#: graph to read, nothing of the bus's own keys, nothing to write.
ROS_VIEWER = "ros_viewer"


#: What the ROS 2 bridge converts (`KEYS` names, each one the observer reads).
ROS_BRIDGE_READS = (
    "clock", "odometry", "images", "phi_c_versions", "plan_events", "fine_plan_events",
    "detections", "uplink_all", "mission_status", "mission_done", "map_events",
)


def ros_bridge_ports() -> tuple[Port, ...]:
    """The bridge reads a part of what the observer reads (no query) and writes only ROS 2
    keys and tokens."""
    observed = {p.key: p for p in observer_ports() if p.kind == "sub"}
    return (*(observed[k] for k in ROS_BRIDGE_READS), WATCH, Port("pub", "ros_topics"),
            Port("token", "ros_entities"))


def roles() -> dict[str, Role]:
    """Every role the router knows: the services, the observer, the recorder and the ROS 2
    bridge and viewer."""
    out = {name: Role(name, ports) for name, ports in NODES.items()}
    out["observer"] = Role(
        "observer",
        observer_ports(),
        token=False,
        doc="people and tools: read-only",
        extra_subscriptions=WHOLE_NAMESPACE,
    )
    out[RECORDER] = Role(
        RECORDER,
        observer_ports(),
        doc="the mission recorder: what the observer reads, and its own liveliness token",
        extra_subscriptions=WHOLE_NAMESPACE,
    )
    out[ROS_BRIDGE] = Role(
        ROS_BRIDGE,
        ros_bridge_ports(),
        doc="the live ROS 2 view: some of what the observer reads, as ROS 2 topics",
    )
    out[ROS_VIEWER] = Role(
        ROS_VIEWER,
        (Port("sub", "ros_topics"), Port("graph", "ros_graph")),
        token=False,
        doc="a ROS 2 machine (rmw_zenoh_cpp): the rover's ROS 2 topics and the graph, read-only",
    )
    return out


def ports_of(service: str) -> tuple[Port, ...]:
    return NODES[service]


def server_of(key: str) -> str:
    """The service that serves ``key`` (a `KEYS` name)."""
    owners = [name for name, ports in NODES.items() for p in ports if p.kind == "serve"
              and p.key == key]
    if len(owners) != 1:
        raise LookupError(f"{key!r} is served by {owners or 'nobody'}; expected exactly one")
    return owners[0]


def chunks_intersect(a: str, b: str) -> bool:
    """Whether two key expressions (``/``-separated, ``*`` one chunk, ``**`` any number of
    chunks) can match a common key."""
    return _intersect(a.split("/"), b.split("/"))


def _intersect(a: list[str], b: list[str]) -> bool:
    if not a or not b:
        return (not a or a == ["**"]) and (not b or b == ["**"])
    if a[0] == "**":
        return _intersect(a[1:], b) or _intersect(a, b[1:])
    if b[0] == "**":
        return _intersect(a, b[1:]) or _intersect(a[1:], b)
    if a[0] == "*" or b[0] == "*" or a[0] == b[0]:
        return _intersect(a[1:], b[1:])
    return False
