"""The wiring table (`common.wiring`) is consistent (the dora-style dataflow check).

Every subscribed key has a publisher of the same message type on an intersecting key, every
called key exactly one server with the same request and reply types, no autonomy service
touches ground truth, and every service class takes its ports from the table.
"""

from __future__ import annotations

import pytest

from common.keys import RoverKeys
from common.messages import (
    Classification,
    Detection,
    FinePlanEvent,
    Image,
    PhiCReply,
    PhiFReply,
    PlanEvent,
    RoverState,
)
from common.wiring import KEYS, NODES, Port, chunks_intersect, roles, server_of
from tests.support.service_classes import service_classes

KEYS_OF = RoverKeys("w1")


def _key(port: Port) -> str:
    return KEYS_OF.key(port.key) if port.kind != "watch" else KEYS_OF.alive_all


ALL = [(name, port) for name, ports in NODES.items() for port in ports]


def test_every_service_takes_its_row_of_the_table() -> None:
    """Each service's ports are its role's: a row of `NODES`, or the recorder's or the ROS 2
    bridge's (tool roles run as services, with the observer's ports and their own)."""
    classes = {cls.name: cls for cls in service_classes()}
    assert set(classes) == set(NODES) | {"recorder", "ros_bridge"}
    table = roles()
    for name, cls in classes.items():
        assert cls.ports == table[name].ports, name


def test_every_port_names_a_key() -> None:
    for name, port in ALL:
        assert port.kind == "watch" or port.key in KEYS, f"{name}: {port.key}"


def test_key_expressions_intersect_as_zenoh_does() -> None:
    assert chunks_intersect("rover/r1/uplink/**", "rover/r1/uplink/prior")
    assert chunks_intersect("rover/r1/**", "rover/r1/sim/camera/point")
    assert chunks_intersect("rover/*/sim/clock", "rover/r1/sim/clock")
    assert chunks_intersect("a/**/c", "a/c")
    assert not chunks_intersect("rover/r1/uplink/**", "rover/r1/downlink/status")
    assert not chunks_intersect("rover/r1/sim/clock", "rover/r1/sim/clock/x")
    assert not chunks_intersect("rover/*/x", "rover/x")


@pytest.mark.parametrize(("name", "port"), [a for a in ALL if a[1].kind == "sub"])
def test_subscriptions_have_publishers(name: str, port: Port) -> None:
    for t in port.types:
        publishers = [
            other
            for other, p in ALL
            if p.kind == "pub" and t in p.types and chunks_intersect(_key(p), _key(port))
        ]
        assert publishers, f"{name} subscribes {port.key} ({t.__name__}): nobody publishes it"


@pytest.mark.parametrize(("name", "port"), [a for a in ALL if a[1].kind == "call"])
def test_calls_have_exactly_one_server_of_the_same_types(name: str, port: Port) -> None:
    owner = server_of(port.key)
    served = next(p for p in NODES[owner] if p.kind == "serve" and p.key == port.key)
    assert set(port.types) <= set(served.types), f"{name} calls {port.key}"
    assert port.reply is served.reply, f"{name} expects {port.reply} from {port.key}"


@pytest.mark.parametrize(("name", "port"), ALL)
def test_only_the_evaluator_reads_ground_truth(name: str, port: Port) -> None:
    if port.kind in ("sub", "call") and port.key in KEYS and KEYS[port.key].sealed:
        assert name == "evaluator", f"{name} reads sealed {port.key}"


@pytest.mark.parametrize("name", ["observer", "recorder"])
def test_the_observer_reads_no_truth_and_commands_nothing(name: str) -> None:
    observer = roles()[name]
    assert observer.ports, "the observer must see something"
    for port in observer.ports:
        assert port.kind in ("sub", "call", "watch")
        if port.kind != "watch":
            assert not KEYS[port.key].sealed, port.key
        if port.kind == "call":
            assert KEYS[port.key].readonly, port.key
    seen = {p.key for p in observer.ports if p.kind == "sub"}
    assert {"clock", "odometry", "detections", "mission_status", "map_events"} <= seen
    assert not {"truth", "image_truth"} & seen


def test_the_recorder_reads_what_the_observer_reads_and_holds_its_token() -> None:
    observer, recorder = roles()["observer"], roles()["recorder"]
    assert recorder.ports == observer.ports
    assert recorder.extra_subscriptions == observer.extra_subscriptions
    assert recorder.token and not observer.token  # a tool cannot pass itself off as it


def test_the_ros_bridge_reads_what_the_observer_reads_and_writes_only_ros_keys() -> None:
    """The live ROS 2 view (services/ros_bridge) commands nothing: it reads some of the
    observer's keys, only publishes on the rover's ROS 2 keys and holds tokens in the ROS
    graph; the ROS 2 viewer only reads those."""
    observer, bridge, viewer = (roles()[n] for n in ("observer", "ros_bridge", "ros_viewer"))
    extra = [p for p in bridge.ports if p not in observer.ports]
    assert [(p.kind, p.key) for p in extra] == [("pub", "ros_topics"), ("token", "ros_entities")]
    assert {p.kind for p in bridge.ports} == {"sub", "watch", "pub", "token"}  # no query
    assert {(p.kind, p.key) for p in viewer.ports} == {("sub", "ros_topics"),
                                                       ("graph", "ros_graph")}
    assert not viewer.token and bridge.token
    for key in ("ros_topics", "ros_entities", "ros_graph"):
        expr = KEYS_OF.key(key)
        for name in KEYS:
            if KEYS[name].scope != "ros":
                assert not chunks_intersect(expr, KEYS_OF.key(name)), (key, name)


def test_everything_that_matters_is_published_for_observers() -> None:
    """Issue #15: captures, both maps, both plans, pose, classifications and detections
    travel as publications, not only as query replies."""
    seen = {p.key: p.types for p in roles()["observer"].ports if p.kind == "sub"}
    assert seen["images"] == (Image,)
    assert seen["phi_c_versions"] == (PhiCReply,) and seen["phi_f_sweeps"] == (PhiFReply,)
    assert seen["plan_events"] == (PlanEvent,) and seen["fine_plan_events"] == (FinePlanEvent,)
    assert seen["odometry"] == (RoverState,)
    assert seen["classifications"] == (Classification,) and seen["detections"] == (Detection,)


def test_no_key_is_published_by_two_roles() -> None:
    """One publisher per key: a message's source is its key (what the ACL relies on)."""
    by_key: dict[str, set[str]] = {}
    for name, port in ALL:
        if port.kind == "pub":
            by_key.setdefault(port.key, set()).add(name)
    assert {k: v for k, v in by_key.items() if len(v) > 1} == {}
