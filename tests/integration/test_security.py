"""The secured bus refuses what the wiring table does not grant (docs/security.md).

For every forbidden action of the threat model, a client with no credentials, with another
role's credentials and with the observer's credentials tries it and is refused, while the
rightful role succeeds. A real simulator bridge process serves the sim keys; every other
party is a session of this process holding a real role certificate (never the test suite's
``tester`` role).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import shutil
import socket
from collections.abc import AsyncIterator, Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID

from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity, RouterSecurity
from common.keys import RoverKeys
from common.messages import (
    Ack,
    AdvanceReply,
    AdvanceRequest,
    CameraPose,
    ClockTick,
    Detection,
    DriveReply,
    DriveRequest,
    Empty,
    GroundTruth,
    Image,
    ImageTruth,
    LinkFrame,
    Message,
    MissionDone,
    PriorUpdate,
    Region,
    RoverState,
    encode,
)
from common.readiness import wait_ready
from common.requests import NoResponder, RemoteError, RequestTimeout
from common.router import Router
from common.security import (
    ANY_ROVER,
    SecurityError,
    acl_config,
    claims_of,
    ensure_pki,
    identity,
    identity_dir,
    role_grants,
)
from common.wiring import KEYS, NODES, chunks_intersect, roles, server_of
from tests.conftest import ServiceProcess, config_as
from tests.support.patience import patient

RID = "sec1"
K = RoverKeys(RID)
ROLES = sorted(roles())
WAIT = patient(20.0)
QUIET_S = 0.4  # how long "nothing arrives" is watched after the rightful message arrived


@pytest.fixture
def as_role(endpoint: str, pki: Path) -> Callable[[str], Any]:
    @contextlib.asynccontextmanager
    async def _open(role: str) -> AsyncIterator[Bus]:
        async with Bus(config_as(endpoint, pki, role)) as bus:
            yield bus

    return _open


@pytest.fixture(scope="module")
def sim(endpoint: str, pki: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """One real simulator bridge for the module (its own process, role sim_bridge)."""
    out = tmp_path_factory.mktemp("sec-sim")
    proc = ServiceProcess(
        "sim_bridge",
        ["--connect", endpoint, "--pki", str(pki), "--rover-id", RID,
         "--set", f'state_dir="{out / "state"}"'],
        out / "sim_bridge.log",
    )

    async def up() -> list[str]:
        async with Bus(config_as(endpoint, pki, "executive")) as bus:
            calls = ("pose", "drive", "point_camera", "capture", "advance")
            return await wait_ready(bus, K, ["sim_bridge"], 60, routes=calls)

    try:
        assert not asyncio.run(up()), proc.log()
        yield proc
    finally:
        proc.stop()


def _detection(image_id: str) -> Detection:
    pose = CameraPose(
        position=np.zeros(3), R_world_cam=np.eye(3), yaw=0.0, pitch=0.0, body_heading=0.0
    )
    return Detection(
        image_id=image_id,
        time_s=1.0,
        label="igneous",
        confidence=0.9,
        pixel=(64.0, 64.0),
        position=(50.0, 50.0, 0.0),
        bearing_yaw=0.0,
        bearing_pitch=0.0,
        pose=pose,
    )


def _done(reason: str) -> MissionDone:
    return MissionDone(
        time_s=5400.0,
        method="bl-eto",
        reason=reason,
        images=5,
        detections=5,
        coarse_replans=0,
        fine_replans=0,
        coarse_steps=1,
        planning_s=0.0,
    )


def _prior(scale: float) -> PriorUpdate:
    return PriorUpdate(
        prior_id=f"forged-{scale:g}",
        regions=[Region(name="forged", x_min=0, x_max=10, y_min=0, y_max=10)], scale=scale
    )


# ------------------------------------------------------------------------------------------
# no credentials


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def test_a_client_without_credentials_cannot_even_connect(endpoint: str, tmp_path) -> None:
    """No certificate: plain tcp to the TLS port never becomes a session (so none of the
    forbidden actions below can be tried); missing files are named before connecting."""
    plain = BusConfig(
        connect=[endpoint.replace("tls/", "tcp/")],
        connect_timeout_ms=1500,
        security=BusSecurity(mode="insecure"),
    )
    with pytest.raises(Exception, match="Unable to connect"):
        async with Bus(plain):
            pass
    missing = BusConfig(
        connect=[endpoint], connect_timeout_ms=1500, security=BusSecurity(pki_dir=str(tmp_path))
    )
    with pytest.raises(SecurityError, match="no certificate for role 'executive'"):
        async with Bus(missing, role="executive"):
            pass


async def test_credentials_from_another_ca_are_refused(endpoint: str, tmp_path) -> None:
    ensure_pki(tmp_path / "rogue")
    rogue = BusConfig(
        connect=[endpoint],
        connect_timeout_ms=1500,
        security=BusSecurity(pki_dir=str(tmp_path / "rogue")),
    )
    with pytest.raises(SecurityError, match="not trusted"):
        async with Bus(rogue, role="executive"):
            pass


async def test_a_router_posing_with_a_role_key_is_refused(pki: Path, tmp_path: Path) -> None:
    """Only the router's certificate is a server certificate: an attacker holding the
    observer's key (the one handed to people and tools) who starts a router with it is
    refused by every client of the deployment, before any data flows."""
    rogue = tmp_path / "rogue-router"
    shutil.copy(pki / "ca.pem", (rogue.mkdir(), rogue / "ca.pem")[1])
    shutil.copytree(identity_dir(pki, "observer", ANY_ROVER), identity_dir(rogue, "router"))
    listen = [f"tls/127.0.0.1:{_free_port()}"]
    with Router(listen, security=RouterSecurity(pki_dir=str(rogue))) as r:
        where = next(loc for loc in r.locators if loc.startswith("tls/127.0.0.1:"))
        with pytest.raises(SecurityError, match="not trusted: unsuitable certificate purpose"):
            async with Bus(config_as(where, pki, "sim_bridge")):
                pass


def test_only_the_router_holds_a_server_certificate(pki: Path) -> None:
    def usages(role: str) -> set[str]:
        home = identity_dir(pki, role, ANY_ROVER)
        cert = x509.load_pem_x509_certificate((home / "cert.pem").read_bytes())
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        return {u.dotted_string for u in eku}

    server, client = ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH
    assert usages("router") == {server.dotted_string}
    for role in roles():
        assert usages(role) == {client.dotted_string}, role


async def test_a_role_without_a_certificate_of_its_own_is_refused(endpoint, pki) -> None:
    with pytest.raises(SecurityError, match="no certificate for role 'intruder'"):
        async with Bus(config_as(endpoint, pki, "intruder")):
            pass


# ------------------------------------------------------------------------------------------
# commands: drive and advance belong to the executive


@pytest.mark.parametrize("caller", ["perception", "evaluator", "ground", "observer", "ros_bridge"])
@pytest.mark.parametrize(
    ("key", "request_msg"),
    [
        ("drive", DriveRequest(x=60.0, y=60.0, timeout_s=30.0)),
        ("advance", AdvanceRequest(seconds=60)),
    ],
)
async def test_only_the_executive_commands_the_rover(
    sim, as_role, caller: str, key: str, request_msg: Message
) -> None:
    reply_type = DriveReply if key == "drive" else AdvanceReply
    async with as_role("executive") as executive, as_role(caller) as other:
        before = await executive.request(K.pose, Empty(), RoverState)
        with pytest.raises((NoResponder, RequestTimeout)):
            await other.request(K.key(key), request_msg, reply_type, timeout=2.0)
        after = await executive.request(K.pose, Empty(), RoverState)
        assert (after.time_s, after.x, after.y) == (before.time_s, before.x, before.y)
        # the rightful role is obeyed
        reply = await executive.request(K.advance, AdvanceRequest(seconds=1.0), AdvanceReply)
        assert reply.time_s == pytest.approx(before.time_s + 1.0)


# ------------------------------------------------------------------------------------------
# publications: only the owner's messages reach a subscriber


async def _only_rightful(
    receiver: Bus,
    key: str,
    forgers: list[Bus],
    rightful: Bus,
    forged: Message,
    genuine: Message,
    same: Callable[[Message, Message], bool],
) -> None:
    """Forgers publish before and after the rightful publisher; the subscriber hears the
    genuine message twice and never a forged one."""
    inbox = receiver.subscribe(key)
    assert await rightful.wait_matching(key)  # the rightful publisher sees the subscriber
    heard: list[Message] = []

    async def listen() -> None:
        async for _k, msg in inbox:
            heard.append(msg)

    task = asyncio.ensure_future(listen())
    try:
        for _ in range(2):
            for f in forgers:
                f.publish(key, forged)
            rightful.publish(key, genuine)
        deadline = asyncio.get_running_loop().time() + WAIT
        while sum(same(m, genuine) for m in heard) < 2:
            assert asyncio.get_running_loop().time() < deadline, heard
            await asyncio.sleep(0.02)
        await asyncio.sleep(QUIET_S)
    finally:
        task.cancel()
        inbox.close()
    assert not [m for m in heard if same(m, forged)], f"forged message delivered on {key}"


FORGERS = {
    "detections": ["executive", "map_server", "sim_bridge", "observer"],
    "clock": ["perception", "executive", "evaluator", "observer"],
    "mission_done": ["perception", "map_server", "ground", "observer"],
}


async def test_only_perception_publishes_detections(as_role) -> None:
    async with contextlib.AsyncExitStack() as stack:
        evaluator = await stack.enter_async_context(as_role("evaluator"))
        perception = await stack.enter_async_context(as_role("perception"))
        forgers = [await stack.enter_async_context(as_role(r)) for r in FORGERS["detections"]]
        await _only_rightful(
            evaluator,
            K.detections,
            forgers,
            perception,
            _detection("forged"),
            _detection("genuine"),
            lambda a, b: a.image_id == b.image_id,
        )


async def test_only_the_simulator_publishes_the_clock(as_role) -> None:
    async with contextlib.AsyncExitStack() as stack:
        follower = await stack.enter_async_context(as_role("map_server"))
        sim = await stack.enter_async_context(as_role("sim_bridge"))
        forgers = [await stack.enter_async_context(as_role(r)) for r in FORGERS["clock"]]
        await _only_rightful(
            follower,
            K.clock,
            forgers,
            sim,
            ClockTick(mission_time_s=1e8),
            ClockTick(mission_time_s=12.0),
            lambda a, b: a.mission_time_s == b.mission_time_s,
        )


async def test_only_the_executive_ends_the_mission(as_role) -> None:
    async with contextlib.AsyncExitStack() as stack:
        evaluator = await stack.enter_async_context(as_role("evaluator"))
        executive = await stack.enter_async_context(as_role("executive"))
        forgers = [await stack.enter_async_context(as_role(r)) for r in FORGERS["mission_done"]]
        await _only_rightful(
            evaluator,
            K.mission_done,
            forgers,
            executive,
            _done("forged"),
            _done("genuine"),
            lambda a, b: a.reason == b.reason,
        )


async def test_only_the_ground_uplinks_and_only_the_link_delivers(as_role) -> None:
    frame = LinkFrame(sent_s=-720.0, payload=encode(_prior(50.0)))
    forged = LinkFrame(sent_s=-720.0, payload=encode(_prior(1e4)))

    def same(a: Message, b: Message) -> bool:
        return isinstance(a, LinkFrame) and isinstance(b, LinkFrame) and a.payload == b.payload

    async with contextlib.AsyncExitStack() as stack:
        link = await stack.enter_async_context(as_role("link"))
        ground = await stack.enter_async_context(as_role("ground"))
        map_server = await stack.enter_async_context(as_role("map_server"))
        forgers = [
            await stack.enter_async_context(as_role(r))
            for r in ("executive", "map_server", "perception", "observer")
        ]
        await _only_rightful(link, K.ground_prior, forgers, ground, forged, frame, same)
        # on board: only the link hands the prior to the map server
        board_forgers = [b for b in [ground, *forgers] if b is not map_server]
        await _only_rightful(
            map_server,
            K.uplink_prior,
            board_forgers,
            link,
            _prior(1e4),
            _prior(50.0),
            lambda a, b: a.scale == b.scale,
        )


# ------------------------------------------------------------------------------------------
# no impersonation: only the simulator answers its keys


@pytest.mark.parametrize("impostor", ["perception", "map_server", "executive", "observer"])
async def test_nobody_answers_in_the_simulators_place(as_role, impostor: str) -> None:
    keys = RoverKeys("sec2")  # no real simulator on this rover
    asked: list[Message] = []

    async def fake_drive(req: DriveRequest) -> Message:
        asked.append(req)
        return Ack(detail="forged")

    async with as_role(impostor) as rogue, as_role("executive") as executive:
        rogue.serve(keys.drive, fake_drive, DriveRequest)
        await asyncio.sleep(0.3)
        with pytest.raises((NoResponder, RequestTimeout)):
            await executive.request(keys.drive, DriveRequest(x=1, y=1), Ack, timeout=2.0)
        assert asked == []  # the query never reached the impostor
    async with as_role("sim_bridge") as real, as_role("executive") as executive:
        real.serve(keys.drive, fake_drive, DriveRequest)
        await asyncio.sleep(0.3)
        assert (await executive.request(keys.drive, DriveRequest(x=1, y=1), Ack)).detail


# ------------------------------------------------------------------------------------------
# ground truth is the evaluator's alone


@pytest.mark.parametrize("reader", ["executive", "perception", "map_server", "observer"])
async def test_only_the_evaluator_reads_ground_truth(sim, as_role, reader: str) -> None:
    async with as_role(reader) as other, as_role("evaluator") as evaluator, as_role(
        "executive"
    ) as executive:
        with pytest.raises((NoResponder, RequestTimeout, RemoteError)):
            await other.request(K.truth, Empty(), GroundTruth, timeout=2.0)
        truth = await evaluator.request(K.truth, Empty(), GroundTruth)
        assert len(truth.rocks) > 0
        theirs = other.subscribe(K.image_truth, ImageTruth)
        ours = evaluator.subscribe(K.image_truth, ImageTruth)
        await asyncio.sleep(0.3)
        image = await executive.request(K.capture, Empty(), Image)
        _k, label = await asyncio.wait_for(ours.__anext__(), WAIT)
        assert label.image_id == image.image_id
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(theirs.__anext__(), QUIET_S)


async def test_the_observer_reads_state_but_commands_nothing(sim, as_role) -> None:
    async with as_role("observer") as observer:
        pose = await observer.request(K.pose, Empty(), RoverState)  # read-only: allowed
        assert pose.time_s >= 0.0
        with pytest.raises((NoResponder, RequestTimeout)):
            await observer.request(K.capture, Empty(), Image, timeout=2.0)


# ------------------------------------------------------------------------------------------
# the generated rules


def _granted(config: dict[str, Any], role: str) -> set[tuple[str, str, str]]:
    policy = next((p for p in config["policies"] if p["subjects"] == [role]), None)
    if policy is None:
        return set()
    rules = {r["id"]: r for r in config["rules"]}
    return {
        (flow, message, expr)
        for rid in policy["rules"]
        for flow in rules[rid]["flows"]
        for message in rules[rid]["messages"]
        for expr in rules[rid]["key_exprs"]
    }


def test_rules_cover_every_declared_port_and_nothing_else() -> None:
    config = acl_config([RID])
    assert config["default_permission"] == "deny" and config["enabled"]
    assert all(r["permission"] == "allow" for r in config["rules"])
    assert {s["id"]: s["cert_common_names"] for s in config["subjects"]} == {
        f"{r}.{RID}": [f"{r}.{RID}"] for r in ROLES
    }
    for name, role in roles().items():
        granted = _granted(config, identity(name, RID))
        assert granted == set(role_grants(role, K)), name
        for port in role.ports:  # every port is granted ...
            key = K.alive_all if port.kind == "watch" else K.key(port.key)
            assert any(expr == key for _f, _m, expr in granted), (name, port)
        allowed_keys = {K.alive_all if p.kind == "watch" else K.key(p.key) for p in role.ports}
        allowed_keys |= {K.alive(name), K.health(name), K.all, K.ground_root + "/**"}
        allowed_keys |= {claims_of(K.alive(name))} if role.token else set()  # its claim
        allowed_keys |= {claims_of(K.alive(server_of(p.key))) for p in role.ports
                         if p.kind == "call"}  # who holds what it calls
        if any(p.kind == "watch" for p in role.ports):
            allowed_keys.add(claims_of(K.alive_all))
        published = [K.key(p.key) for p in role.ports if p.kind == "pub"]
        published += [K.health(name)] if role.token else []
        for flow, message, expr in granted:  # ... and nothing else
            if (flow, message) == ("egress", "declare_subscriber"):
                # a publisher hears of the subscriptions that match what it publishes
                assert any(chunks_intersect(expr, k) for k in published), (name, expr)
            else:
                assert expr in allowed_keys, (name, flow, message, expr)


def test_each_key_has_one_writer() -> None:
    """Puts on a key only from its publisher, replies only from its server: no role can
    speak in another's place."""
    config = acl_config([RID])
    writers: dict[tuple[str, str], set[str]] = {}
    for name in ROLES:
        for flow, message, expr in _granted(config, identity(name, RID)):
            if flow == "ingress" and message in ("put", "reply", "declare_queryable"):
                writers.setdefault((message, expr), set()).add(name)
    for (message, expr), who in writers.items():
        assert len(who) == 1, f"{message} on {expr} granted to {sorted(who)}"
    served = {K.key(p.key): n for n, ps in NODES.items() for p in ps if p.kind == "serve"}
    for expr, server in served.items():
        assert writers[("reply", expr)] == {server}
    truth = {K.key(name) for name, spec in KEYS.items() if spec.sealed}
    for name in ROLES:
        grants = _granted(config, identity(name, RID))
        receives = {e for f, m, e in grants if f == "egress" and m in ("put", "reply")}
        if receives & truth:
            assert name == "evaluator", f"{name} receives ground truth"


def test_the_generated_table_is_valid_json5_for_zenoh() -> None:
    text = json.dumps({"access_control": acl_config([RID, "r2"])})
    assert "rover/r2/sim/drive" in text and "rover/sec1/truth/rocks" in text
