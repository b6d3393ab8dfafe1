"""The live ROS 2 view as a ROS 2 machine on rmw_zenoh would see it.

A real bridge process (``python -m services.ros_bridge``, role ``ros_bridge``) on the shared
secured router; our messages published by the roles that own them (sim_bridge, map_server,
perception, executive); and, in this process, a raw Zenoh session holding the ``ros_viewer``
role (what a ROS 2 machine's rmw_zenoh_cpp session would be given), doing what rmw_zenoh does:
a liveliness query of ``@ros2_lv/<domain>/**`` and subscribers on the data keys. It must find
the node and publisher tokens in rmw_zenoh's grammar, samples on the keys those tokens name,
rmw_zenoh's attachment on each, and CDR that rosbags decodes to what we published; and nothing
of the bus's own keys.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from common.bus import Bus
from common.keys import RoverKeys
from common.messages import (
    CameraPose,
    ClockTick,
    Detection,
    DriveReply,
    DriveRequest,
    MissionStatus,
    PhiCReply,
    PlanEvent,
    RoverState,
)
from common.requests import NoResponder, RequestTimeout
from services.ros_bridge.rmw_zenoh import (
    NODE,
    PUBLISHER,
    Attachment,
    gid_of,
    parse_token,
    topic_key,
)
from tests.conftest import config_as
from tests.support.patience import patient

RID = "rb1"
K = RoverKeys(RID)
DOMAIN = 7
WAIT = patient(20.0)
STORE = get_typestore(Stores.ROS2_JAZZY)
_STATE = RoverState(time_s=1.0, x=10.0, y=20.0, z=1.0, heading=0.0,
                    camera_position=np.array([10.3, 20.0, 2.0]))


@pytest.fixture
async def viewer(endpoint: str, pki: Path) -> AsyncIterator[Bus]:
    async with Bus(config_as(endpoint, pki, "ros_viewer")) as bus:
        yield bus


async def _until(what: str, ready: Any, timeout: float = WAIT) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


async def test_a_ros2_machine_sees_the_rover(start_service, endpoint, pki, viewer) -> None:
    bridge = start_service("services.ros_bridge", "--set", f"domain_id={DOMAIN}",
                           "--set", "latch_period_s=0.3", rover_id=RID)
    assert viewer.session is not None
    heard: list[tuple[str, bytes, bytes | None]] = []
    own: list[str] = []

    def on_ros(sample: Any) -> None:  # zenoh thread
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        heard.append((str(sample.key_expr), sample.payload.to_bytes(), att))

    subs = [viewer.session.declare_subscriber(f"{DOMAIN}/rover/{RID}/**", on_ros),
            viewer.session.declare_subscriber(K.odometry, lambda s: own.append("odometry"))]

    # the graph, as rmw_zenoh's context reads it at start: a liveliness query
    tokens: list[str] = []

    async def graph() -> bool:
        tokens[:] = await viewer.alive(f"@ros2_lv/{DOMAIN}/**", timeout=1.0)
        return any(parse_token(t).kind == PUBLISHER for t in tokens)

    deadline = time.monotonic() + WAIT
    while not await graph():
        assert bridge.proc.poll() is None, bridge.log()
        assert time.monotonic() < deadline, f"no ROS graph: {tokens}\n{bridge.log()}"
        await asyncio.sleep(0.2)
    parsed = [parse_token(t) for t in tokens]
    (node,) = [t for t in parsed if t.kind == NODE]
    assert (node.domain, node.namespace, node.node, node.enclave) == (
        DOMAIN, f"/rover/{RID}", "bl_eto_bridge", "/")
    publishers = {t.topic: t for t in parsed if t.kind == PUBLISHER}
    assert all(t.zid == node.zid and t.node_id == node.entity_id for t in publishers.values())
    want = {"tf", "tf_static", "odom", "camera/image/compressed", "camera/camera_info",
            "map/phi_c", "plan/coarse", "markers/detections", "rosout"}
    assert {f"/rover/{RID}/{w}" for w in want} <= set(publishers)
    key_of = {topic_key(DOMAIN, t.topic, t.type_name, t.type_hash): t
              for t in publishers.values()}
    token_of = {topic_key(DOMAIN, t.topic, t.type_name, t.type_hash): key
                for key, t in zip(tokens, parsed, strict=True) if t.kind == PUBLISHER}

    # our messages, from the roles that own them
    R = np.eye(3)
    state = RoverState(time_s=5.0, x=41.0, y=52.0, z=1.1, heading=0.0, R_world_body=R,
                       camera_position=np.array([41.3, 52.0, 2.1]))
    pose = CameraPose(position=np.zeros(3), R_world_cam=R, yaw=0.0, pitch=0.0, body_heading=0.0)
    detection = Detection(image_id="rb1-img00001", time_s=5.0, label="sedimentary",
                          confidence=0.8, pixel=(60.0, 70.0), position=(44.0, 50.0, 0.4),
                          bearing_yaw=0.0, bearing_pitch=-0.3, pose=pose)
    phi = np.ones((100, 100))
    phi[3, 4] = 2.0
    sent = [
        ("sim_bridge", K.clock, ClockTick(mission_time_s=6.0)),
        ("sim_bridge", K.odometry, state),
        ("map_server", K.phi_c_versions, PhiCReply(version=2, phi=phi)),
        ("perception", K.detections, detection),
        ("executive", K.plan_events, PlanEvent(time_s=6.0, states=np.array(
            [[41.0, 52.0, 0.0], [43.0, 52.0, 0.0]]), ergodic_metric=0.3, reason="initial")),
        ("executive", K.mission_status, MissionStatus(time_s=6.0, method="bl-eto",
                                                      phase="planning")),
    ]
    for role in ("sim_bridge", "map_server", "perception", "executive"):
        async with Bus(config_as(endpoint, pki, role)) as bus:
            mine = [(key, msg) for r, key, msg in sent if r == role]
            for key, _msg in mine:
                assert await bus.wait_matching(key, WAIT), f"bridge not subscribed to {key}"
            for key, msg in mine:
                bus.publish(key, msg)

    def topics() -> set[str]:
        return {key_of[k].topic for k, _p, _a in list(heard) if k in key_of}

    want_heard = {f"/rover/{RID}/{w}" for w in ("odom", "tf", "map/phi_c", "plan/coarse",
                                                "markers/detections", "mission/status")}
    await _until("the samples", lambda: want_heard <= topics()
                 and sum(k.split("/")[3] == "tf_static" for k, _p, _a in list(heard)) >= 2)

    # every sample: on a key a token names, rmw_zenoh's attachment, CDR rosbags decodes
    now = time.time_ns()
    seqs: dict[str, list[int]] = {}
    decoded: dict[str, Any] = {}
    for key, payload, att in list(heard):
        assert key in key_of, key
        assert att is not None, key
        a = Attachment.unpack(att)
        assert a.gid == gid_of(token_of[key])  # the publisher's GID, from its token
        assert abs(now - a.source_timestamp_ns) < 60e9  # wall time [ns since the epoch]
        seqs.setdefault(key, []).append(a.sequence_number)
        decoded[key_of[key].topic] = STORE.deserialize_cdr(payload, key_of[key].type_name)
    for key, numbers in seqs.items():
        assert numbers == list(range(numbers[0], numbers[0] + len(numbers))), key
        assert numbers[0] >= 1

    odom = decoded[f"/rover/{RID}/odom"]
    p = odom.pose.pose.position
    assert (p.x, p.y, p.z, odom.header.stamp.sec) == (41.0, 52.0, 1.1, 5)
    grid = decoded[f"/rover/{RID}/map/phi_c"]
    assert np.asarray(grid.data).reshape(100, 100)[4, 3] == 100 and grid.header.stamp.sec == 6
    plan = decoded[f"/rover/{RID}/plan/coarse"]
    assert [q.pose.position.x for q in plan.poses] == [41.0, 43.0]
    sphere = decoded[f"/rover/{RID}/markers/detections"].markers[1]
    assert (sphere.pose.position.x, sphere.pose.position.y) == (44.0, 50.0)
    assert '"phase": "planning"' in decoded[f"/rover/{RID}/mission/status"].data

    # the viewer's rights reach the ROS 2 keys only, never the bus's own
    assert own == []
    for sub in subs:
        sub.undeclare()
    assert bridge.proc.poll() is None, bridge.log()


async def test_the_bridges_role_commands_nothing(endpoint, pki, bus) -> None:
    """Under the role ``ros_bridge`` a session can neither drive the rover nor speak on the
    bus's own keys; the rightful roles can (the test process serves and listens as
    ``tester``)."""
    got: list[str] = []
    sub = bus.subscribe(K.odometry, RoverState)

    async def drive(req: DriveRequest) -> DriveReply:
        got.append("drive")
        return DriveReply(state=_STATE, reached=True, distance_m=0.0, elapsed_s=0.0)

    bus.serve(K.drive, drive, DriveRequest)
    request = DriveRequest(x=1.0, y=1.0, timeout_s=5.0)
    async with Bus(config_as(endpoint, pki, "ros_bridge")) as intruder:
        with pytest.raises((NoResponder, RequestTimeout)):
            await intruder.request(K.drive, request, DriveReply, timeout=1.0)
        intruder.publish(K.odometry, _STATE.model_copy(update={"x": 99.0}))
    async with Bus(config_as(endpoint, pki, "executive")) as executive:
        assert await executive.wait_queryable(K.drive, WAIT)
        reply = await executive.request(K.drive, request, DriveReply, timeout=WAIT)
        assert reply.reached and got == ["drive"]
    async with Bus(config_as(endpoint, pki, "sim_bridge")) as sim:
        assert await sim.wait_matching(K.odometry, WAIT)
        sim.publish(K.odometry, _STATE)
    _key, first = await asyncio.wait_for(sub.__anext__(), WAIT)
    assert first.x == _STATE.x  # the bridge's forged state never arrived before it
