"""The perception service as its own process over a real router.

A rock image rendered by the simulator (test world seed, never trained on) is classified
correctly and its detection lands near the rock; bad input gets error replies naming the
problem while the service keeps running; weights with mismatching metadata are refused.
The DEM is served by an in-test responder on the test's own bus.
"""

from __future__ import annotations

import asyncio
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from common.bus import Bus
from common.keys import RoverKeys
from common.messages import (
    CameraPose,
    Classification,
    DemReply,
    Detection,
    Empty,
    Image,
    ImageLabel,
    Intrinsics,
)
from common.readiness import wait_ready
from common.requests import RemoteError
from services.perception.registry import WEIGHTS_DIR
from tests.support.patience import patient

pytestmark = pytest.mark.skipif(
    not (WEIGHTS_DIR / "rockseg.json").exists(), reason="no committed weights"
)
WORLD_SEED = 1004  # a test seed (>= 1000): never seen in training


def _image(cap, image_id: str) -> Image:
    intr = cap.intrinsics
    return Image(
        image_id=image_id,
        time_s=cap.time_s,
        rgb=cap.rgb,
        pose=CameraPose(
            position=np.asarray(cap.camera_position, float),
            R_world_cam=np.asarray(cap.R_world_cam, float),
            yaw=cap.yaw,
            pitch=cap.pitch,
            body_heading=cap.rover.heading,
            R_world_body=np.asarray(cap.rover.R_world_body, float),
        ),
        intrinsics=Intrinsics(
            width=intr.width, height=intr.height, fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy
        ),
    )


@pytest.fixture(scope="module")
def scene():
    """One Simulation for the module: a close view of the largest igneous and sedimentary rock."""
    from sim_bridge.simulation import Simulation
    from sim_bridge.world import World, WorldConfig

    world = World.generate(WorldConfig(seed=WORLD_SEED))
    views = {}
    with Simulation(world) as sim:
        for kind in ("igneous", "sedimentary"):
            rock = max((r for r in world.rocks if r.kind == kind), key=lambda r: r.size_m)
            sx = -3.0 if rock.x > 50 else 3.0
            sim.place_rover(rock.x + sx, rock.y, 0.0 if sx < 0 else math.pi)
            sim.set_camera(*sim.look_at_angles(rock.x, rock.y, rock.z))
            views[kind] = (rock, sim.capture())
        dem = sim.dem()
    return {"views": views, "heights": np.asarray(dem.heights), "size_m": dem.size_m}


async def _start(bus: Bus, start_service, scene, rover_id: str, *args: str):
    keys = RoverKeys(rover_id)

    async def dem(_: Empty) -> DemReply:
        return DemReply(heights=scene["heights"], size_m=scene["size_m"])

    bus.serve(keys.dem, dem, Empty)
    proc = start_service("services.perception", *args, rover_id=rover_id)
    assert not await wait_ready(bus, keys, ["perception"], 60), proc.log()
    return keys, proc


async def test_classifies_rendered_rocks_and_publishes_detections(bus: Bus, start_service, scene):
    keys, proc = await _start(bus, start_service, scene, "pc1")
    sub = bus.subscribe(keys.detections, Detection)
    labels = bus.subscribe(keys.image_labels, ImageLabel)
    for kind, (rock, cap) in scene["views"].items():
        reply = await bus.request(keys.classify, _image(cap, f"img-{kind}"), Classification)
        assert reply.label == kind, (reply.probabilities, proc.log())
        assert reply.confidence >= 0.6 and sum(reply.probabilities) == pytest.approx(1.0)
        assert reply.inference_ms > 0.0  # measured; how fast is a benchmark's question
        det = reply.detection
        assert det is not None and det.label == kind and det.image_id == f"img-{kind}"
        assert det.position is not None
        ground = np.array([rock.x, rock.y])
        assert np.hypot(*(np.array(det.position[:2]) - ground)) < 1.0  # rock 3 m away
        # the bearing points at the rock: mast yaw/pitch of the capture within a few degrees
        assert abs(det.bearing_yaw - cap.yaw) < math.radians(8)
        _, published = await asyncio.wait_for(sub.__anext__(), patient(5.0))
        assert published.image_id == det.image_id and published.position == det.position
        _, label = await asyncio.wait_for(labels.__anext__(), patient(5.0))
        assert (label.image_id, label.label) == (det.image_id, kind)
    assert "DEM 129x129" in proc.log()


async def test_bad_input_gets_error_replies_and_the_service_survives(
    bus: Bus, start_service, scene
):
    keys, proc = await _start(bus, start_service, scene, "pc2")
    _, cap = scene["views"]["igneous"]
    good = _image(cap, "good")

    def variant(**rgb_or_pose) -> Image:
        msg = good.model_copy(deep=True)
        for k, v in rgb_or_pose.items():
            if k == "R_world_cam":
                msg.pose.R_world_cam = v
            else:
                setattr(msg, k, v)
        return msg

    # refused by the contract itself (common/messages/), before perception sees them
    cases = [
        (variant(rgb=good.rgb.astype(np.float32)), "dtype"),
        (variant(rgb=np.zeros((128, 128, 4), np.uint8)), "shape"),
        (variant(rgb=good.rgb[:64]), "intrinsics say 128x128"),
        (variant(rgb=np.zeros((0, 0, 3), np.uint8)), "0x0 px"),
        (variant(R_world_cam=2.0 * good.pose.R_world_cam), "not a rotation"),
        (variant(R_world_cam=good.pose.R_world_cam @ np.diag([1.0, 1.0, -1.0])), "det R < 0"),
    ]
    for msg, match in cases:
        with pytest.raises(RemoteError, match=match) as err:
            await bus.request(keys.classify, msg, Classification)
        assert err.value.code == "decode"
    no_pose = Image.model_construct(**{**dict(good), "pose": None})
    with pytest.raises(RemoteError, match="pose") as err:
        await bus.request(keys.classify, no_pose, Classification)
    assert err.value.code == "decode"
    assert proc.proc.poll() is None
    reply = await bus.request(keys.classify, good, Classification)
    assert reply.label == "igneous"


def test_mismatching_weights_are_refused(start_service, tmp_path: Path):
    bad = tmp_path / "weights"
    shutil.copytree(WEIGHTS_DIR, bad)
    meta = json.loads((bad / "rockseg.json").read_text())
    meta["architecture_hash"] = "0000000000000000"
    (bad / "rockseg.json").write_text(json.dumps(meta))
    proc = start_service("services.perception", "--set", f'weights_dir="{bad}"', rover_id="pc3")
    assert proc.wait(timeout=patient(60)) == 2, proc.log()
    assert "refusing weights" in proc.log() and "architecture hash" in proc.log()
