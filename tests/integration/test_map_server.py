"""The map server as its own process over a real router: updates, Phi_f, recovery after kill -9."""

from __future__ import annotations

import asyncio
import signal

import numpy as np
import pytest

from common.bus import Bus
from common.codec import pack
from common.geometry import PinholeIntrinsics, camera_rotation, rotation_z
from common.keys import RoverKeys
from common.messages import (
    CameraPose,
    DemReply,
    Detection,
    DetectionUpdate,
    Empty,
    ErrorReply,
    GroundImaged,
    Intrinsics,
    MapUpdateReply,
    PhiCReply,
    PhiCRequest,
    PhiFReply,
    PriorUpdate,
    Region,
    SweepRequest,
    decode,
)
from common.readiness import wait_ready
from common.requests import RemoteError
from tests.support.patience import patient

RID = "map1"
KEYS = RoverKeys(RID)


def _detection(x: float, y: float, image: str = "img-1") -> Detection:
    pose = CameraPose(
        position=np.array([50.0, 50.0, 1.5]),
        R_world_cam=np.eye(3),
        yaw=0.0,
        pitch=-0.4,
        body_heading=0.0,
    )
    return Detection(
        image_id=image,
        time_s=10.0,
        label="igneous",
        confidence=0.99,
        pixel=(64.0, 80.0),
        position=(x, y, 0.0),
        bearing_yaw=0.1,
        bearing_pitch=-0.5,
        pose=pose,
    )


def _serve_flat_dem(bus: Bus) -> None:
    """Answer the map server's DEM request in the simulator's place: flat ground."""

    async def dem(_: Empty) -> DemReply:
        return DemReply(heights=np.zeros((129, 129)), size_m=100.0)

    bus.serve(KEYS.dem, dem, Empty)


def _ground_imaged(image_id: str) -> GroundImaged:
    """An image from 1.05 m over (50, 50) m, looking along +x at -0.5 rad pitch."""
    intr = PinholeIntrinsics.from_fov(128, 128, 45.0)
    pose = CameraPose(
        position=np.array([50.0, 50.0, 1.05]),
        R_world_cam=camera_rotation(rotation_z(0.0), 0.0, -0.5),
        yaw=0.0,
        pitch=-0.5,
        body_heading=0.0,
    )
    return GroundImaged(
        image_id=image_id, time_s=3.0, pose=pose, intrinsics=Intrinsics(**intr.as_dict())
    )


async def _start(bus: Bus, start_service, *args: str):
    proc = start_service("services.map_server", *args, rover_id=RID)
    assert not await wait_ready(bus, KEYS, ["map_server"], 30), proc.log()
    return proc


async def _kill_and_restart(bus: Bus, proc, start_service, *args: str):
    """kill -9, wait until the router has dropped the dead process's token, start again."""
    proc.signal(signal.SIGKILL)
    proc.wait(timeout=patient(10))
    for _ in range(100):
        if not await bus.alive(KEYS.alive("map_server")):
            break
        await asyncio.sleep(0.1)
    else:
        raise AssertionError("the killed map server's liveliness token stayed")
    return await _start(bus, start_service, *args)


async def test_updates_recovery_and_bad_input(bus: Bus, start_service) -> None:
    _serve_flat_dem(bus)
    proc = await _start(bus, start_service)

    prior = PriorUpdate(
        prior_id="p1",
        regions=[
            Region(name="a", x_min=10, x_max=30, y_min=10, y_max=30),
            Region(name="b", x_min=60, x_max=80, y_min=60, y_max=90),
        ]
    )
    r1 = await bus.request(KEYS.map_update, prior, MapUpdateReply)
    r2 = await bus.request(
        KEYS.map_update, DetectionUpdate(detection=_detection(70, 40)), MapUpdateReply
    )
    r3 = await bus.request(
        KEYS.map_update, DetectionUpdate(detection=_detection(71, 40.5)), MapUpdateReply
    )
    assert (r1.version, r2.version) == (1, 2) and r2.applied
    assert not r3.applied and r3.version == 2  # the same rock again is clipped
    before = await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)
    assert before.phi[20, 20] > before.phi[50, 50] and before.phi[70, 40] > before.phi[50, 50]

    # malformed / out-of-range updates: error replies, nothing changes
    region = {"name": "z", "x_min": 30, "x_max": 10, "y_min": 0, "y_max": 5}
    bad = pack({"schema": "PriorUpdate", "v": 2, "body": {"prior_id": "p2", "regions": [region]}})
    replies = list(bus.session.get(KEYS.map_update, payload=bad, timeout=5))
    assert "x_min < x_max" in decode(replies[0].err.payload.to_bytes(), ErrorReply).reason
    with pytest.raises(RemoteError):
        await bus.request(
            KEYS.map_update, DetectionUpdate(detection=_detection(150, 40)), MapUpdateReply
        )
    replies = list(bus.session.get(KEYS.map_update, payload=pack({"junk": 1}), timeout=5))
    assert decode(replies[0].err.payload.to_bytes(), ErrorReply).code == "decode"
    same = await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)
    assert same.version == 2 and np.array_equal(same.phi, before.phi)

    # Phi_f for a sweep: zero-free, brighter below the horizon, frozen per sweep id
    sweep = SweepRequest(
        sweep_id="s1", camera_position=np.array([50.0, 50.0, 1.5]), R_world_body=np.eye(3)
    )
    phi_f = (await bus.request(KEYS.phi_f, sweep, PhiFReply)).phi
    assert phi_f.shape == (270, 180) and np.all(phi_f > 0)
    assert phi_f[:, 90 - 40].mean() > phi_f[:, 90 + 20].mean()

    # kill -9 and restart: same version, same detections, same map
    await _kill_and_restart(bus, proc, start_service)
    after = await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)
    assert after.version == before.version
    assert after.detections == before.detections
    assert np.array_equal(after.phi, before.phi)

    # In a sweep: a new rock raises Phi_f; the known rock at (70, 40) is clipped in both maps
    await bus.request(KEYS.phi_f, sweep.model_copy(update={"sweep_id": "s2"}), PhiFReply)
    new = DetectionUpdate(detection=_detection(30, 70, "img-2"), sweep_id="s2")
    far_bearing = _detection(70.5, 40, "img-3").model_copy(update={"bearing_yaw": 1.2})
    known = DetectionUpdate(detection=far_bearing, sweep_id="s2")  # not clipped by angle
    r4 = await bus.request(KEYS.map_update, new, MapUpdateReply)
    r5 = await bus.request(KEYS.map_update, known, MapUpdateReply)
    assert r4.applied and r4.fine_applied and "phi_f raised" in r4.detail
    assert not r5.applied and not r5.fine_applied and "phi_f clipped" in r5.detail


async def test_uplinked_prior_is_applied(bus: Bus, start_service) -> None:
    await _start(bus, start_service, "--set", "dem_wait_s=0")  # no simulator, no DEM
    prior = PriorUpdate(
        prior_id="up1", regions=[Region(name="a", x_min=0, x_max=20, y_min=0, y_max=20)]
    )
    bus.publish(KEYS.uplink_prior, prior)
    for _ in range(50):
        reply = await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)
        if reply.version:
            break

        await asyncio.sleep(0.1)
    assert reply.version == 1 and reply.phi[5, 5] > reply.phi[50, 50]


async def test_imaged_ground_loses_information_and_survives_a_restart(
    bus: Bus, start_service
) -> None:
    _serve_flat_dem(bus)
    proc = await _start(bus, start_service, "--set", "maps.miss_factor=0.5")
    msg = _ground_imaged("img-7")
    pose = msg.pose
    reply = await bus.request(KEYS.map_update, msg, MapUpdateReply)
    assert reply.applied and reply.version == 1 and "img-7" in reply.detail
    phi = (await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)).phi
    # the axis lands 1.9 m ahead: that cell lost half its share, ground behind did not
    assert phi[51, 50] == pytest.approx(0.5 * phi[20, 20])
    assert phi[48, 50] == pytest.approx(phi[20, 20])

    # a bad pose is an error reply; nothing changes
    bad = msg.model_copy(update={"pose": pose.model_copy(update={"R_world_cam": np.eye(2)})})
    with pytest.raises(RemoteError, match="R_world_cam"):
        await bus.request(KEYS.map_update, bad, MapUpdateReply)

    # journaled: a restarted map server has the same map
    await _kill_and_restart(bus, proc, start_service, "--set", "maps.miss_factor=0.5")
    after = await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)
    assert after.version == 1 and np.array_equal(after.phi, phi)


async def test_a_retry_after_a_restart_gets_the_journaled_answer(bus: Bus, start_service) -> None:
    """Killed after journaling an update but before its answer left: the client retries with
    the same request id, and the restarted map server answers from its journal instead of
    lowering Phi_c a second time (the bus's reply window died with the process)."""

    _serve_flat_dem(bus)
    args = ("--set", "maps.miss_factor=0.5")
    proc = await _start(bus, start_service, *args)
    msg = _ground_imaged("img-8")
    first = await bus.request(KEYS.map_update, msg, MapUpdateReply, request_id="m:7:3")
    assert first.applied and first.version == 1
    phi = (await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)).phi
    await _kill_and_restart(bus, proc, start_service, *args)
    again = await bus.request(KEYS.map_update, msg, MapUpdateReply, request_id="m:7:3")
    assert (again.version, again.applied) == (first.version, first.applied)
    assert again.detail.startswith(first.detail) and "before a restart" in again.detail
    after = await bus.request(KEYS.phi_c, PhiCRequest(), PhiCReply)
    assert after.version == 1 and np.array_equal(after.phi, phi)  # not lowered twice
    fresh = await bus.request(KEYS.map_update, msg, MapUpdateReply, request_id="m:7:4")
    assert fresh.applied and fresh.version == 2  # a new request is applied as ever


async def test_a_sweep_redone_after_a_restart_gets_its_first_phi_f(bus: Bus, start_service) -> None:
    """The executive redoes its step after a restart with the same request ids; the map server
    has meanwhile applied that step's later updates (a rock, an image). The redone sweep query
    is answered on the map as it was then, a detection redone from the journal raises that
    sweep as it did, and a new query gets the map as it is now."""
    _serve_flat_dem(bus)
    args = ("--set", "maps.miss_factor=0.5")
    proc = await _start(bus, start_service, *args)
    sweep = SweepRequest(
        sweep_id="s9", camera_position=np.array([50.0, 50.0, 1.05]), R_world_body=np.eye(3)
    )
    first = await bus.request(KEYS.phi_f, sweep, PhiFReply, request_id="x:s9:1")
    rock = DetectionUpdate(detection=_detection(53, 50, "img-9"), sweep_id="s9")
    raised = await bus.request(KEYS.map_update, rock, MapUpdateReply, request_id="x:s9:2")
    assert raised.applied and raised.fine_applied
    replan = await bus.request(KEYS.phi_f, sweep, PhiFReply, request_id="x:s9:3")
    assert not np.array_equal(replan.phi, first.phi)  # raised towards the rock
    await bus.request(KEYS.map_update, _ground_imaged("img-10"), MapUpdateReply,
                      request_id="x:s9:4")
    await _kill_and_restart(bus, proc, start_service, *args)

    again = await bus.request(KEYS.phi_f, sweep, PhiFReply, request_id="x:s9:1")
    assert np.array_equal(again.phi, first.phi) and again.phi_c_version == first.phi_c_version
    redone = await bus.request(KEYS.map_update, rock, MapUpdateReply, request_id="x:s9:2")
    assert "before a restart" in redone.detail and redone.fine_applied
    assert np.array_equal(
        (await bus.request(KEYS.phi_f, sweep, PhiFReply, request_id="x:s9:3")).phi, replan.phi
    )
    now = await bus.request(KEYS.phi_f, sweep.model_copy(update={"sweep_id": "s10"}), PhiFReply)
    assert now.phi_c_version == 2 + first.phi_c_version  # the rock and the image


async def test_a_dem_of_another_workspace_is_refused(bus: Bus, start_service) -> None:
    """The simulator's DEM covers 80 m, the map's grid 100 m ([common.workspace]): the map
    server says so and exits 1 (the launcher's restarts meet the same error), rather than put
    every ray and footprint on the wrong cells."""

    async def dem(_: Empty) -> DemReply:
        return DemReply(heights=np.zeros((129, 129)), size_m=80.0)

    bus.serve(KEYS.dem, dem, Empty)
    proc = start_service("services.map_server", "--set", "dem_wait_s=20", rover_id=RID)
    assert await asyncio.to_thread(proc.wait, patient(60)) == 1, proc.log()
    assert "DEM refused: the DEM covers 80 m but Phi_c's 100x100 grid covers 100 m" in proc.log()
