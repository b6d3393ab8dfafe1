"""Issue 13, "bad input costs nothing and changes nothing": one test per finding of the review.

Each runs the map server (and, for the uplink, the ground station and the link) as its own
process over the secured test router and reproduces what the review found on the code before
the intake work (e2ece1b): there an oversized prior was decoded and applied, a prior that
overflows Phi_c to NaN was applied and journaled, a repeated prior was applied twice (by a
retried request and by a ground station that sent it again), a prior that waited past its
deadline behind slower updates was applied late, and a NaN sweep request waited a minute for
the terrain model while the requests behind it waited too. What it costs to refuse is
measured by ``python -m deploy.bench intake``, not here.
"""

from __future__ import annotations

import asyncio
import math
import signal
from pathlib import Path

import numpy as np
import pytest

from common.bus import Bus
from common.codec import pack
from common.geometry import PinholeIntrinsics, camera_rotation, rotation_z
from common.journal import Journal
from common.keys import RoverKeys
from common.messages import (
    CameraPose,
    DemReply,
    Empty,
    ErrorReply,
    GroundImaged,
    Intrinsics,
    MapUpdateReply,
    OrbitalData,
    PhiCReply,
    PhiCRequest,
    PhiFReply,
    PriorUpdate,
    Region,
    SweepRequest,
    decode,
)
from common.readiness import wait_ready
from common.requests import RemoteError, RequestTimeout
from common.wiring import NODES
from tests.support.patience import patient

REGION = Region(name="a", x_min=10.0, x_max=30.0, y_min=10.0, y_max=30.0)


def _limit(service: str, key: str) -> int:
    return next(p.limit for p in NODES[service] if p.kind == "serve" and p.key == key)


def _journal(tmp_path: Path, rid: str) -> list[dict]:
    path = tmp_path / "state" / rid / "map_server" / "map.journal"
    return list(Journal(path).replay()) if path.exists() else []


def _priors(tmp_path: Path, rid: str) -> list[dict]:
    return [r for r in _journal(tmp_path, rid) if r.get("kind") == "prior"]


async def _map_server(bus: Bus, start_service, rid: str, *args: str):
    """The map server, up and reachable. Its liveliness token can be seen before the router
    routes queries to its queryable (one CI run's 31 requests right after the token got no
    reply at all), so an oversized probe is sent until it is answered ``too_large``: refused
    on the zenoh thread, before any decode, queue or state."""
    proc = start_service("services.map_server", *args, rover_id=rid)
    keys = RoverKeys(rid)
    missing = await wait_ready(bus, keys, ["map_server"], 60)
    assert not missing, proc.log()
    probe = b"\0" * (_limit("map_server", "map_update") + 1)
    for _ in range(100):
        if await _raw(bus, keys.map_update, probe, timeout=2.0) == ("err", "too_large"):
            return proc
        await asyncio.sleep(0.1)
    raise AssertionError(f"the map server's map_update is never answered\n{proc.log()}")


async def _raw(bus: Bus, key: str, payload: bytes, timeout: float = 10.0) -> tuple[str, str]:
    """("ok", "") or ("err", error code) of a raw query; ("none", "") if nothing came back."""

    def get() -> list:
        return list(bus.session.get(key, payload=payload, timeout=timeout))

    replies = await asyncio.to_thread(get)
    if not replies:
        return "none", ""
    if replies[0].ok is not None:
        return "ok", ""
    data = replies[0].err.payload.to_bytes()
    try:
        return "err", decode(data, ErrorReply).code
    except ValueError:
        return "err", data.decode(errors="replace")  # zenoh's own "Timeout"


async def _phi_c(bus: Bus, keys: RoverKeys) -> PhiCReply:
    return await bus.request(keys.phi_c, PhiCRequest(), PhiCReply, timeout=10.0)


async def _until(check, what: str, timeout: float = 30.0) -> None:
    for _ in range(int(timeout / 0.1)):
        if await check():
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _envelope(model: type, body: dict) -> bytes:
    return pack({"schema": model.SCHEMA, "v": model.VERSION, "body": body})


def _prior_body(prior_id: str, regions: list[Region], scale: float) -> dict:
    return {"prior_id": prior_id, "regions": [r.model_dump() for r in regions], "scale": scale}


async def test_an_oversized_prior_is_refused_before_it_is_read(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """A well-formed prior of 5000 regions (over the key's limit) gets ``too_large``, by
    request and by the uplink; neither reaches Phi_c or the journal."""
    rid = "intake-big"
    keys = RoverKeys(rid)
    proc = await _map_server(bus, start_service, rid, "--set", "dem_wait_s=0")
    payload = _envelope(PriorUpdate, _prior_body("big", [REGION] * 5000, 50.0))
    assert len(payload) > _limit("map_server", "map_update")
    assert await _raw(bus, keys.map_update, payload) == ("err", "too_large")

    bus.publish_raw(keys.uplink_prior, payload)  # dropped unread by the subscription ...
    marker = PriorUpdate(prior_id="after", regions=[REGION], scale=2.0)
    bus.publish(keys.uplink_prior, marker)  # ... and the map server hears them in order

    async def marker_applied() -> bool:
        return (await _phi_c(bus, keys)).version >= 1

    await _until(marker_applied, "the marker prior")
    assert (await _phi_c(bus, keys)).version == 1
    assert [r["prior_id"] for r in _priors(tmp_path, rid)] == ["after"]
    assert "rejected request" not in proc.log()  # never decoded, so never refused by decode


async def test_a_prior_that_would_make_phi_c_nan_is_refused_and_not_journaled(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """A NaN scale, and x1e308 over a doubled region (the factor overflows to inf and Phi_c
    to NaN once normalised, the review's case), are refused by request and by uplink; priors
    within the contract that would together underflow Phi_c to zero are refused once they
    would: Phi_c stays finite and positive, and the journal holds the applied priors only."""
    rid = "intake-nan"
    keys = RoverKeys(rid)
    await _map_server(bus, start_service, rid, "--set", "dem_wait_s=0")
    for prior_id, regions, scale in (("nan", [REGION], math.nan),
                                     ("overflow", [REGION, REGION], 1.0e308)):
        payload = _envelope(PriorUpdate, _prior_body(prior_id, regions, scale))
        kind, code = await _raw(bus, keys.map_update, payload)
        assert kind == "err" and code in ("decode", "invalid"), (prior_id, code)
        bus.publish_raw(keys.uplink_prior, payload)
    refused = applied = 0
    for i in range(12):  # x1e4 per region, 16 regions: x1e64 a prior, Phi_c outside -> 0
        prior = PriorUpdate(prior_id=f"steep-{i}", regions=[REGION] * 16, scale=1.0e4)
        try:
            reply = await bus.request(keys.map_update, prior, MapUpdateReply)
            applied += reply.applied
        except RemoteError as exc:
            assert exc.code == "invalid" and "non-positive" in exc.reason
            refused += 1
    assert applied and refused
    phi = (await _phi_c(bus, keys)).phi
    assert np.all(np.isfinite(phi)) and phi.min() > 0.0
    journaled = [r["prior_id"] for r in _priors(tmp_path, rid)]
    assert journaled == [f"steep-{i}" for i in range(applied)]


async def test_a_retried_prior_is_applied_once(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """The same request id again gets the first answer; the same prior in a new request is
    recognised by its prior id. Applied once, journaled once."""
    rid = "intake-dup"
    keys = RoverKeys(rid)
    await _map_server(bus, start_service, rid, "--set", "dem_wait_s=0")
    prior = PriorUpdate(prior_id="science-1", regions=[REGION], scale=50.0)
    first = await bus.request(keys.map_update, prior, MapUpdateReply, request_id="uplink-7")
    again = await bus.request(keys.map_update, prior, MapUpdateReply, request_id="uplink-7")
    other = await bus.request(keys.map_update, prior, MapUpdateReply)
    assert first.applied and (first.version, again) == (1, first)
    assert (other.version, other.applied) == (1, False)
    assert (await _phi_c(bus, keys)).version == 1
    assert len(_priors(tmp_path, rid)) == 1


async def test_a_prior_the_ground_station_sends_again_is_applied_once(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """Ground station -> link (12 min light time, the prior counts as sent 12 min before the
    mission) -> map server. A restarted ground station sends its prior again and the link
    takes it once; a copy that reaches the rover anyway (the same prior_id, as from a link
    that lost its receipts) is skipped by the map server."""
    rid = "intake-uplink"
    keys = RoverKeys(rid)

    async def orbital(_: Empty) -> OrbitalData:
        return OrbitalData(regions=[REGION], size_m=100.0)

    bus.serve(keys.orbital, orbital, Empty)
    await _map_server(bus, start_service, rid, "--set", "dem_wait_s=0")
    link = start_service("services.link", "--set", 'wait_for=["map_server"]',
                         rover_id=rid)
    ground = start_service("services.ground", rover_id=rid)

    async def logged(proc, text: str) -> bool:
        return text in proc.log()

    await _until(lambda: logged(link, "delivered PriorUpdate"), "the first uplink")
    await _until(lambda: _version_is(bus, keys, 1), "the prior on Phi_c")
    ground.signal(signal.SIGTERM)
    ground.wait(timeout=patient(10))
    again = start_service("services.ground", rover_id=rid)  # a restarted ground station
    await _until(lambda: logged(again, "sent again"), "the restarted ground station's resend")
    (first,) = _priors(tmp_path, rid)
    bus.publish(keys.uplink_prior, PriorUpdate(prior_id=first["prior_id"], regions=[REGION]))
    barrier = PriorUpdate(prior_id="barrier", regions=[REGION], scale=1.0)
    bus.publish(keys.uplink_prior, barrier)  # heard after the copy
    await _until(lambda: _version_is(bus, keys, 2), "the barrier prior")
    assert [r["prior_id"] for r in _priors(tmp_path, rid)] == [first["prior_id"], "barrier"]
    assert link.log().count("delivered PriorUpdate") == 1


async def _version_is(bus: Bus, keys: RoverKeys, version: int) -> bool:
    return (await _phi_c(bus, keys)).version >= version


def _imaged(i: int) -> GroundImaged:
    intr = PinholeIntrinsics.from_fov(1024, 1024, 45.0)
    pose = CameraPose(
        position=np.array([50.0, 50.0, 1.05]),
        R_world_cam=camera_rotation(rotation_z(0.1 * i), 0.0, -0.5),
        yaw=0.0, pitch=-0.5, body_heading=0.1 * i,
    )
    return GroundImaged(image_id=f"img-{i}", time_s=float(i), pose=pose,
                        intrinsics=Intrinsics(**intr.as_dict()))


async def test_a_prior_whose_deadline_passed_in_the_queue_is_not_applied(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """Thirty imaged-ground updates of 1024 x 1024 images queue up on the map server; a prior
    sent behind them with a 0.3 s deadline is dropped when its turn comes, not applied late."""
    rid = "intake-late"
    keys = RoverKeys(rid)

    async def dem(_: Empty) -> DemReply:
        return DemReply(heights=np.zeros((129, 129)), size_m=100.0)

    bus.serve(keys.dem, dem, Empty)
    proc = await _map_server(bus, start_service, rid)
    slow = [asyncio.ensure_future(bus.request(keys.map_update, _imaged(i), MapUpdateReply,
                                              timeout=120.0)) for i in range(30)]
    await asyncio.sleep(0)  # every query is on its way (Bus.request sends before it awaits)
    late = PriorUpdate(prior_id="late", regions=[REGION], scale=50.0)
    with pytest.raises((RequestTimeout, RemoteError)) as refused:
        await bus.request(keys.map_update, late, MapUpdateReply, timeout=0.3)
    if isinstance(refused.value, RemoteError):
        assert refused.value.code == "expired"
    replies = await asyncio.gather(*slow)
    assert all(r.version >= 1 for r in replies)

    async def dropped() -> bool:  # its turn may come just after the last imaged reply
        log = proc.log()  # past its deadline on arrival, or by the commit (check_deadline)
        return any(f"{what} on rover/intake-late/map/update" in log
                   for what in ("expired request", "expired"))

    await _until(dropped, "the late prior dropped", timeout=patient(10.0))
    assert _priors(tmp_path, rid) == []
    phi = (await _phi_c(bus, keys)).phi
    assert phi[20, 20] == pytest.approx(phi[80, 80])  # the region was never scaled


async def test_a_nan_sweep_request_is_answered_at_once_and_the_others_keep_theirs(
    bus: Bus, start_service
) -> None:
    """With no terrain model yet, a sweep request whose camera is at NaN is refused as it
    arrives (it does not wait for the DEM), and the valid requests queued with it are
    answered too: the sweep at once as unavailable, Phi_c as usual."""
    rid = "intake-sweep"
    keys = RoverKeys(rid)
    await _map_server(bus, start_service, rid, "--set", "dem_wait_s=0")
    nan = _envelope(SweepRequest, {"sweep_id": "s-nan",
                                   "camera_position": np.array([math.nan, 50.0, 1.5]),
                                   "R_world_body": np.eye(3)})
    valid = SweepRequest(sweep_id="s-1", camera_position=np.array([50.0, 50.0, 1.5]),
                         R_world_body=np.eye(3))
    nan_reply, valid_reply, phi_c = await asyncio.gather(
        _raw(bus, keys.phi_f, nan, timeout=5.0),
        bus.request(keys.phi_f, valid, PhiFReply, timeout=5.0),
        _phi_c(bus, keys),
        return_exceptions=True,
    )
    assert nan_reply == ("err", "decode")
    assert isinstance(valid_reply, RemoteError) and valid_reply.code == "unavailable"
    assert isinstance(phi_c, PhiCReply) and phi_c.version == 0


async def test_a_prior_with_long_region_names_is_applied_and_described_within_bounds(
    bus: Bus, start_service, tmp_path: Path
) -> None:
    """Found by the fuzzer (docs/fuzz/report.md): sixteen regions with 64-character names made
    the map server's description of the prior longer than a `Text` field, so the update was
    journaled and applied but answered `invalid`. The description is cut; the answer is ok."""
    rid = "intake-names"
    keys = RoverKeys(rid)
    await _map_server(bus, start_service, rid, "--set", "dem_wait_s=0")
    regions = [
        Region(name=f"{i:02d}" + "r" * 62, x_min=10.0, x_max=30.0, y_min=10.0, y_max=30.0)
        for i in range(16)
    ]
    prior = PriorUpdate(prior_id="long-names", regions=regions, scale=2.0)
    reply = await bus.request(keys.map_update, prior, MapUpdateReply, timeout=10.0)
    assert reply.applied and reply.version == 1
    assert len(reply.detail) <= 200 and reply.detail.startswith("prior long-names x2 in 00r")
    assert [r["prior_id"] for r in _priors(tmp_path, rid)] == ["long-names"]
