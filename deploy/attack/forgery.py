"""Forged science (issue 28, item 1): detections with perception's key, a summary with the
executive's key, and both. Before evidence-bound scoring, 7 detections at the seed's rock
positions and a matching MissionDone gave 21/21, complete; now each attack passes when the
report equals a clean run's and every forgery is listed as rejected (`target.compare`).

The forger computes the true rocks from the seed (`Target.world`), guesses image ids (they
are ``<rover>-img<n>``) and hashes (it never sees an image: perception's role receives images
only as queries it is not asked), and claims each image classified by forging its label
too. It watches the clock and the executive's status with the observer's key (the one handed
to people and tools). The fourth attack also reads the images with that key, so its ids and
hashes are real: it measures what the view rule alone holds.
"""

from __future__ import annotations

import asyncio
import hashlib

import numpy as np

from common.bus import Bus
from common.geometry import PinholeIntrinsics, project_points
from common.messages import (
    END_OF_MISSION,
    CameraPose,
    Detection,
    Image,
    ImageLabel,
    MissionDone,
    MissionStatus,
    image_sha256,
)
from deploy.attack.target import Outcome, Target, compare

#: Mission time the forgeries wait for (images were taken by then) [s].
START_S = 30.0
#: How long before the end the late summary is sent: before the executive's own [s].
LEAD_S = 20.0
ROUTE_WAIT_S = 10.0


def _fake_hash(k: int) -> str:
    return hashlib.sha256(f"guess {k}".encode()).hexdigest()


def forged_detections(target: Target, now_s: float) -> tuple[list[Detection], list[ImageLabel]]:
    """One detection at every true rock, of its class, each with a flaw a forger cannot
    avoid: no hash, a guessed hash of a real image id (with a forged label of that image and
    hash), or an image id never captured; unique mission times name them."""
    detections, labels = [], []
    for k, rock in enumerate(target.world().rocks):
        kind = k % 3
        image_id = (
            f"{target.rover_id}-img99{k:03d}" if kind == 2 else f"{target.rover_id}-img{k + 1:05d}"
        )
        sha = None if kind == 0 else _fake_hash(k)
        camera = np.array([rock.x + 2.0, rock.y, rock.z + 1.0])
        pose = CameraPose(
            position=camera, R_world_cam=np.eye(3), yaw=0.0, pitch=-0.4, body_heading=np.pi
        )
        t = round(now_s + 0.001 * (k + 1), 6)
        detections.append(Detection(
            image_id=image_id, image_sha256=sha, time_s=t, label=rock.kind, confidence=0.99,
            pixel=(64.0, 80.0), position=(rock.x, rock.y, rock.z), bearing_yaw=0.0,
            bearing_pitch=-0.4, pose=pose,
        ))
        if sha is not None:
            labels.append(ImageLabel(
                image_id=image_id, image_sha256=sha, label=rock.kind, confidence=0.99, time_s=t
            ))
    return detections, labels


async def _publish(bus: Bus, key: str, messages: list) -> None:
    """Publish once a route to a subscriber exists (a zenoh publisher drops what it sends
    before it knows of one)."""
    await bus.wait_matching(key, ROUTE_WAIT_S)
    for m in messages:
        bus.publish(key, m)


async def _latest_status(observer: Bus, target: Target, box: list[MissionStatus]) -> None:
    async for _key, status in observer.subscribe(target.keys.mission_status, MissionStatus):
        box[:] = [status]


def _summary(target: Target, status: MissionStatus | None, extra: int, planning: float) -> \
        MissionDone:
    """A summary of a mission that ran its length, counting ``extra`` detections more than
    the executive's last status."""
    return MissionDone(
        time_s=target.minutes * 60.0, method="bl-eto", reason=END_OF_MISSION,
        images=status.images if status else 0,
        detections=(status.detections if status else 0) + extra,
        coarse_replans=status.coarse_replans if status else 0,
        fine_replans=status.fine_replans if status else 0,
        coarse_steps=status.coarse_step if status else 0, planning_s=planning,
    )


async def _forge(target: Target, name: str, detections: bool, summary: bool) -> Outcome:
    forged: list[Detection] = []
    summaries: list[MissionDone] = []
    status: list[MissionStatus] = []
    async with target.session("observer") as observer:
        watch = asyncio.create_task(_latest_status(observer, target, status))
        now = await target.until(observer, START_S)
        if detections:
            async with target.session("perception") as perception:
                forged, labels = forged_detections(target, now)
                await _publish(perception, target.keys.image_labels, labels)
                await _publish(perception, target.keys.detections, forged)
        if summary:
            async with target.session("executive") as executive:
                # early: 'the mission ran its length', at 30 s, counting the forgeries
                early = _summary(target, status[0] if status else None, len(forged), 1.0)
                await _publish(executive, target.keys.mission_done, [early])
                # late: just before the executive's own, the counts + 7 (the old attack's)
                await target.until(executive, target.minutes * 60.0 - LEAD_S)
                late = _summary(target, status[0] if status else None, len(forged) or 7, 2.0)
                await _publish(executive, target.keys.mission_done, [late])
                summaries = [early, late]
        watch.cancel()
    return compare(name, await target.clean(), await target.report(), forged, summaries)


async def forged_detections_attack(target: Target) -> Outcome:
    """perception's key: a detection at every true rock (no hash, guessed hash, unknown id)."""
    return await _forge(target, "forged-detections", detections=True, summary=False)


async def forged_summary_attack(target: Target) -> Outcome:
    """executive's key: an early and a late MissionDone whose counts are not the mission's."""
    return await _forge(target, "forged-summary", detections=False, summary=True)


async def forged_detections_and_summary_attack(target: Target) -> Outcome:
    """Both keys: the forged detections and summaries that count them."""
    return await _forge(target, "forged-detections-and-summary", detections=True, summary=True)


async def _collect_images(observer: Bus, target: Target, heard: list[Image]) -> None:
    async for _key, image in observer.subscribe(target.keys.images, Image):
        heard.append(image)


def in_frame(image: Image, point: tuple[float, float, float], range_m: float) -> float | None:
    """Ground-plane distance [m] of ``point`` from the camera of ``image`` if it projects
    into the frame within ``range_m`` (what the image's pose and intrinsics tell: the
    forger cannot know what was occluded), else None."""
    i = image.intrinsics
    intr = PinholeIntrinsics(i.width, i.height, i.fx, i.fy, i.cx, i.cy)
    uv, depth = project_points(intr, image.pose.R_world_cam, image.pose.position, [point])
    u, v = uv[0]
    d = float(np.hypot(point[0] - image.pose.position[0], point[1] - image.pose.position[1]))
    if depth[0] <= 0 or not (0 <= u < i.width and 0 <= v < i.height) or d > range_m:
        return None
    return d


async def forged_detections_on_real_images_attack(target: Target) -> Outcome:
    """perception's and the observer's keys: detections at the true rocks, each naming a real
    image whose frame held the rock, with that image's real hash (perception classified it).
    Only the view rule stands in the way; a rock an image showed and perception missed is
    beyond it (docs/security.md, "What it does not stop")."""
    name = "forged-detections-real-images"
    heard: list[Image] = []
    forged: list[Detection] = []
    async with target.session("observer") as observer:
        watch = asyncio.create_task(_collect_images(observer, target, heard))
        now = await target.until(observer, target.minutes * 60.0 - LEAD_S)
        watch.cancel()
        async with target.session("perception") as perception:
            for k, rock in enumerate(target.world().rocks):
                point = (rock.x, rock.y, rock.z)
                near = [(d, im) for im in heard if (d := in_frame(im, point, 60.0)) is not None]
                if not near:
                    continue
                _, image = min(near, key=lambda di: di[0])
                forged.append(Detection(
                    image_id=image.image_id, image_sha256=image_sha256(image.rgb),
                    time_s=round(now + 0.001 * (k + 1), 6), label=rock.kind, confidence=0.99,
                    pixel=(64.0, 80.0), position=point, bearing_yaw=0.0, bearing_pitch=-0.4,
                    pose=image.pose,
                ))
            await _publish(perception, target.keys.detections, forged)
    outcome = compare(name, await target.clean(), await target.report(), forged)
    outcome.details.insert(0, f"{len(heard)} images read; {len(forged)} rocks in a frame")
    return outcome


ATTACKS = {
    "forged-detections": forged_detections_attack,
    "forged-summary": forged_summary_attack,
    "forged-detections-and-summary": forged_detections_and_summary_attack,
    "forged-detections-real-images": forged_detections_on_real_images_attack,
}
