"""The executive's schedule (Algorithm 1) against an in-memory fake rover with a fake clock."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import get_args

import numpy as np
import pytest
from pydantic import ValidationError

from common.ipopt import solve_status
from common.messages import FinePlanReply, MissionDone, MissionStatus, PlannerStatus
from common.service import ServiceConfig, load_config
from common.time_model import TimeModel
from services.executive.methods import METHODS
from services.executive.methods.random import random_targets, reflect
from services.executive.rover import RoverError, ServiceGone
from services.executive.schedule import Mission, MissionConfig
from services.executive.service import ExecutiveConfig
from tests.support import schedule_trace
from tests.support.fake_rover import FakeRover

TRACES = Path(__file__).parent / "data" / "schedule_traces.json"

PLAN_STEPS = 4  # body waypoints per coarse plan of the fake planner (FakeRover's default)


async def fly(rover: FakeRover, **config) -> tuple[Mission, object]:
    mission = Mission(rover, MissionConfig(**config), TimeModel())
    done = await mission.run()
    return mission, done


# --------------------------------------------------------------------------------------------
# bl-eto


async def test_sweeps_without_detections_take_five_images_and_one_fine_plan() -> None:
    rover = FakeRover(steps=3)
    _, done = await fly(rover)
    assert rover.images_per_step() == [5, 5, 5]
    assert [c[1:3] for c in rover.calls if c[0] == "fine_plan"] == [(5, None)] * 3
    assert done.fine_replans == 0 and done.coarse_replans == 0
    assert done.images == 15 and done.coarse_steps == 3
    # Algorithm 1 order: plan the body, then per step: Phi_f, fine plan, 5 x image, drive;
    # every classified image is reported to the map server as imaged ground
    kinds = [k for k in rover.kinds() if k != "advance"]
    one_image = ["point", "capture", "classify", "imaged"]
    assert kinds[:3] == ["pose", "phi_c", "coarse_plan"]
    assert kinds[3 : 3 + 23] == ["phi_f", "fine_plan", *one_image * 5, "drive"]
    # each sweep has its own id
    assert len({c[1] for c in rover.calls if c[0] == "phi_f"}) == 3


async def test_detection_replans_camera_for_remaining_steps_then_body() -> None:
    rover = FakeRover(rocks={2}, steps=2)
    _, done = await fly(rover)
    # the image with the rock is reported as imaged ground too, before its detection update
    kinds = rover.kinds()
    k = kinds.index("update")
    assert kinds[k - 2 : k] == ["classify", "imaged"]
    fine = [c[1:3] for c in rover.calls if c[0] == "fine_plan"]
    # T=5; rock at camera step s=2 -> T - s - 1 = 2 steps left, 3 poses visited so far
    assert fine[:2] == [(5, None), (2, 3)]
    assert rover.images_per_step() == [5, 5]
    assert done.fine_replans == 1 and done.detections == 1
    # Phi_f of the same sweep fetched again after the detection, then the update carried its id
    sweeps = [c[1] for c in rover.calls if c[0] == "phi_f"]
    assert sweeps[0] == sweeps[1] != sweeps[2]
    assert [c[1] for c in rover.calls if c[0] == "update"] == [sweeps[0]]
    # the body is replanned after the sweep, before the drive, from the current pose
    kinds = rover.kinds()
    first_drive = kinds.index("drive")
    assert kinds[:first_drive].count("coarse_plan") == 2
    assert kinds[first_drive - 1] == "advance"  # the replan's charge
    assert done.coarse_replans == 1
    assert [p.reason for p in rover.plans] == ["initial", "detection"]
    # charges: 2 coarse plans x 6 s and 3 fine plans x 3 s (TimeModel defaults)
    charges = Counter(c[2] for c in rover.calls if c[0] == "advance")
    assert charges == {"coarse plan": 2, "fine plan": 3}
    # MissionDone counts every charged plan, not only the replans (2 x 6 + 3 x 3 s)
    assert done.planning_s == pytest.approx(2 * 6.0 + 3 * 3.0)


async def test_detection_at_last_camera_step_replans_only_the_body() -> None:
    rover = FakeRover(rocks={4}, steps=1)
    _, done = await fly(rover)
    assert done.fine_replans == 0 and done.coarse_replans == 1
    assert rover.images_per_step() == [5]


async def test_detection_clipped_in_phi_c_only_replans_camera_but_not_body() -> None:
    rover = FakeRover(rocks={0}, steps=1, applied=False, fine_applied=True)
    _, done = await fly(rover)
    assert done.fine_replans == 1 and done.coarse_replans == 0
    assert rover.images_per_step() == [5]


async def test_known_rock_clipped_in_both_maps_replans_nothing() -> None:
    rover = FakeRover(rocks={0}, steps=1, applied=False)
    _, done = await fly(rover)
    assert done.fine_replans == 0 and done.coarse_replans == 0
    assert done.detections == 1 and rover.images_per_step() == [5]


async def test_warm_start_counts_steps_of_the_previous_plan() -> None:
    rover = FakeRover(rocks={5 * 6}, steps=8)  # rock in the 7th sweep
    await fly(rover)
    plans = [c for c in rover.calls if c[0] == "coarse_plan"]
    # initial, exhausted after PLAN_STEPS steps, detection after 2 more steps
    assert [c[2] for c in plans] == [0, PLAN_STEPS, 2]
    assert [p.reason for p in rover.plans] == ["initial", "exhausted", "detection"]
    assert plans[1][1][0] == pytest.approx(50.0 + PLAN_STEPS)  # replanned from the pose


async def test_coarse_plans_get_the_body_track_so_far() -> None:
    rover = FakeRover(rocks={5 * 6}, steps=8)
    await fly(rover)
    # positions at every coarse step so far, the current one included (oldest first); none
    # before the first step
    tracks = [c[3] for c in rover.calls if c[0] == "coarse_plan"]
    assert [len(t) for t in tracks] == [0, 1 + PLAN_STEPS, 3 + PLAN_STEPS]
    last = tracks[-1]
    assert last.shape[1] == 2 and tuple(last[0]) == (50.0, 50.0)
    np.testing.assert_allclose(np.diff(last[:, 0]), 1.0)  # the fake plan's 1 m steps


# --------------------------------------------------------------------------------------------
# baselines


async def test_fixed_camera_one_image_per_step_no_fine_planning() -> None:
    rover = FakeRover(rocks={1}, steps=4)
    _, done = await fly(rover, method="fixed", fixed_pitch_deg=-25.0)
    assert rover.images_per_step() == [1, 1, 1, 1]
    assert "phi_f" not in rover.kinds() and "fine_plan" not in rover.kinds()
    points = [c[1:] for c in rover.calls if c[0] == "point"]
    assert points == [(0.0, pytest.approx(math.radians(-25.0)))]  # pointed once, then stays
    assert done.fine_replans == 0 and done.coarse_replans == 1  # body replan after detection
    assert [c[1] for c in rover.calls if c[0] == "update"] == [None]


async def test_random_camera_five_images_reproducible_within_bounds() -> None:
    rover = FakeRover(steps=3)
    _, done = await fly(rover, method="random", seed=7)
    assert rover.images_per_step() == [5, 5, 5]
    assert "phi_f" not in rover.kinds() and "fine_plan" not in rover.kinds()
    assert done.fine_replans == 0
    points = np.array([c[1:] for c in rover.calls if c[0] == "point"])
    assert np.all(np.abs(points[:, 0]) < math.radians(135.0))
    assert np.all(np.abs(points[:, 1]) <= math.radians(90.0))
    again = FakeRover(steps=3)
    await fly(again, method="random", seed=7)
    assert np.array_equal(points, np.array([c[1:] for c in again.calls if c[0] == "point"]))
    other = FakeRover(steps=3)
    await fly(other, method="random", seed=8)
    assert not np.allclose(points, np.array([c[1:] for c in other.calls if c[0] == "point"]))
    # seeded by (seed, step): steps differ from each other
    assert not np.allclose(points[:5], points[5:10])


def test_random_targets_respect_configured_pitch_bounds() -> None:
    config = MissionConfig(method="random", random_pitch_min_deg=-60, random_pitch_max_deg=-10)
    for step in range(10):
        t = np.degrees(random_targets(config, step))
        assert t.shape == (5, 2)
        assert np.all((t[:, 1] >= -60) & (t[:, 1] <= -10)) and np.all(np.abs(t[:, 0]) < 135)


PAPER_RANDOM = {"method": "random", "random_pitch_min_deg": -90.0, "random_pitch_max_deg": 90.0}


@pytest.mark.parametrize("mode", ["uniform", "sphere", "walk"])
def test_random_camera_modes_take_T_poses_inside_the_non_occluded_range(mode: str) -> None:
    config = MissionConfig(**PAPER_RANDOM, random_camera=mode, images_per_sweep=4, seed=2)
    start = (0.0, 0.0)
    poses = []
    for step in range(500):
        t = random_targets(config, step, start)
        assert t.shape == (4, 2)
        start = tuple(t[-1])
        poses.append(t)
    deg = np.degrees(np.concatenate(poses))
    assert np.all(np.abs(deg[:, 0]) < 135.0) and np.all(np.abs(deg[:, 1]) <= 90.0)
    # the whole range is used: some poses look at the sky, some straight down, some far aside
    assert deg[:, 1].max() > 60.0 and deg[:, 1].min() < -60.0 and np.abs(deg[:, 0]).max() > 120
    np.testing.assert_array_equal(np.concatenate(poses)[:4], random_targets(config, 0))


def test_sphere_draws_equal_solid_angle_where_uniform_overdraws_the_poles() -> None:
    """Steeper than 60 deg is 1 - sin 60 = 13.4 % of the sphere, 1/3 of the pitch range."""
    steep = {}
    for mode in ("sphere", "uniform"):
        config = MissionConfig(**PAPER_RANDOM, random_camera=mode, seed=5)
        pitch = np.concatenate([random_targets(config, k)[:, 1] for k in range(2000)])
        steep[mode] = float(np.mean(np.abs(pitch) > math.radians(60.0)))
    assert steep["sphere"] == pytest.approx(1.0 - math.sin(math.radians(60.0)), abs=0.015)
    assert steep["uniform"] == pytest.approx(1.0 / 3.0, abs=0.015)


def test_random_walk_slews_at_most_its_step_from_the_camera_pose() -> None:
    config = MissionConfig(**PAPER_RANDOM, random_camera="walk", random_walk_step_deg=20.0)
    start = (math.radians(130.0), math.radians(-85.0))  # next to two bounds: reflected
    t = np.degrees(random_targets(config, 3, start))
    path = np.vstack([np.degrees(start), t])
    assert np.all(np.abs(np.diff(path, axis=0)) <= 20.0 + 1e-9)
    assert np.all(np.abs(t[:, 0]) < 135.0) and np.all(t[:, 1] >= -90.0)
    assert not np.allclose(t, np.degrees(random_targets(config, 3, (0.0, 0.0))))


def test_reflect_folds_into_the_interval() -> None:
    assert reflect(5.0, 0.0, 10.0) == 5.0
    assert reflect(12.0, 0.0, 10.0) == 8.0 and reflect(-3.0, 0.0, 10.0) == 3.0
    assert reflect(27.0, 0.0, 10.0) == 7.0  # 27 -> past 20 -> 7


@pytest.mark.parametrize("mode", ["uniform", "sphere", "walk"])
async def test_random_camera_step_costs_its_images_and_its_drive_only(mode: str) -> None:
    """Paper accounting (slews free, 1.5 s per image): a random step is 5 x 1.5 s + the drive;
    with slews charged it costs more."""
    paper_time = TimeModel(charge_slews=False, coarse_plan_s=0.0)
    durations = {}
    for time_model in (paper_time, TimeModel()):
        rover = FakeRover(steps=4, time_model=time_model)
        config = MissionConfig(**PAPER_RANDOM, random_camera=mode)
        await Mission(rover, config, time_model).run()
        assert rover.images_per_step() == [5, 5, 5, 5]
        drives = [t for c, t in zip(rover.calls, rover.call_times, strict=True) if c[0] == "drive"]
        durations[time_model.charge_slews] = np.diff(drives)  # drive start to drive start
    drive_s = 1.0 / 0.3  # the fake plan's 1 m steps
    np.testing.assert_allclose(durations[False], 5 * 1.5 + drive_s)
    assert np.all(durations[True] > 5 * 1.5 + drive_s + 1.0)


# --------------------------------------------------------------------------------------------
# time


async def test_stops_at_the_mission_end_time() -> None:
    rover = FakeRover()
    _, done = await fly(rover, minutes=2.1)  # the end falls inside an image
    end_s = 126.0
    assert done.reason == "end of mission" and done.time_s >= end_s
    # no new camera step, plan or drive starts at or after the end (an image in progress ends)
    starts = {"point", "phi_f", "fine_plan", "coarse_plan", "drive"}
    late = [c for c, t in zip(rover.calls, rover.call_times, strict=True) if t >= end_s]
    assert late and not [c for c in late if c[0] in starts]
    assert rover.statuses[-1].phase == "done"
    assert len([s for s in rover.statuses if s.phase == "exploring"]) == done.coarse_steps
    drives = [c for c in rover.calls if c[0] == "drive"]
    assert all(c[3] <= end_s for c in drives)  # drive budget capped to the time left
    # what was under way at the end: at most a drive (1 m), a coarse and a fine plan charge
    assert rover.t < end_s + 1.0 / 0.3 + 6.0 + 3.0


async def test_start_delay_advances_the_parked_rover() -> None:
    rover = FakeRover(steps=1)
    await fly(rover, start_delay_s=600.0)
    assert rover.calls[0] == ("advance", 600.0, "start delay")


async def test_stalled_clock_stops_the_mission() -> None:
    rover = FakeRover(failing={"drive": -1, "point": -1, "advance": -1})
    _, done = await fly(rover, max_stalled_steps=3)
    assert "stalled" in done.reason and done.coarse_steps == 3


async def test_a_rover_tipped_over_ends_the_mission_with_the_reason() -> None:
    """Nothing can help a rover on its side: the mission ends at once, reported as such (a
    protocol mission drove on for 78 minutes of steps that could not move it)."""
    rover = FakeRover(flip_at=3)
    _, done = await fly(rover, method="fixed")
    assert "tipped over" in done.reason and done.coarse_steps == 2  # its 3rd step not done
    assert rover.kinds().count("drive") == 3  # nothing more was tried


async def test_steps_since_the_last_plan_stay_within_the_request_bound() -> None:
    """Coarse plans failing for longer than the message allows: the warm start count sent is
    clamped (it crashed the executive with a ValidationError after 1001 steps)."""
    from common.messages import MAX_HORIZON

    rover = FakeRover(fail_calls={"coarse_plan": range(2, 10_000)}, steps=MAX_HORIZON + 20)
    _, done = await fly(rover, method="fixed", minutes=100_000.0)
    sent = [c[2] for c in rover.calls if c[0] == "coarse_plan"]
    assert max(sent) == MAX_HORIZON and done.coarse_steps == MAX_HORIZON + 20


# --------------------------------------------------------------------------------------------
# failures


async def test_coarse_planner_failure_falls_back_to_straight_step() -> None:
    rover = FakeRover(failing={"coarse_plan": -1}, steps=2)
    _, done = await fly(rover)
    assert [p.reason for p in rover.plans] == ["failed-fallback"] * 2
    assert rover.kinds().count("coarse_plan") == 4  # one retry each time
    drives = [c for c in rover.calls if c[0] == "drive"]
    assert drives[0][1:3] == (pytest.approx(52.0), pytest.approx(50.0))  # 2 m ahead
    assert done.coarse_steps == 2


async def test_coarse_replan_failure_keeps_the_rest_of_the_previous_plan() -> None:
    rover = FakeRover(rocks={0}, steps=2)

    async def planner_dies_after_first(phi, start, steps, visited=None):
        if rover.kinds().count("coarse_plan") >= 1:
            rover.calls.append(("coarse_plan", start, steps))
            raise RoverError("coarse_plan", "solver crashed")
        return await FakeRover.coarse_plan(rover, phi, start, steps)

    rover.coarse_plan = planner_dies_after_first  # type: ignore[method-assign]
    _, done = await fly(rover)
    assert [p.reason for p in rover.plans] == ["initial", "failed-fallback"]
    assert len(rover.plans[1].states) == PLAN_STEPS + 1  # nothing driven yet
    drives = [c[1] for c in rover.calls if c[0] == "drive"]
    assert drives == [pytest.approx(51.0), pytest.approx(52.0)]
    assert done.coarse_replans == 0


async def test_capture_failure_is_retried_once_then_skipped() -> None:
    rover = FakeRover(failing={"capture": 1}, steps=1)
    _, done = await fly(rover)
    assert done.images == 5 and rover.kinds().count("capture") == 6
    rover = FakeRover(failing={"capture": -1}, steps=2)
    mission, done = await fly(rover)
    assert done.images == 0 and done.coarse_steps == 2
    assert mission.count.skipped_images == 10 and rover.kinds().count("capture") == 20


async def test_classify_failure_counts_the_image_and_moves_on() -> None:
    rover = FakeRover(rocks={0, 1, 2, 3, 4}, failing={"classify": -1}, steps=1)
    mission, done = await fly(rover)
    assert done.images == 5 and done.detections == 0
    assert mission.count.unclassified_images == 5


async def test_imaged_report_failure_leaves_the_detection_and_moves_on() -> None:
    rover = FakeRover(rocks={1}, failing={"imaged": -1}, steps=2)
    mission, done = await fly(rover)
    assert done.images == 10 and done.detections == 1
    assert mission.count.imaged_applied == 0 and rover.kinds().count("update") == 1
    ok = FakeRover(rocks={1}, steps=2)
    mission, _ = await fly(ok)
    assert mission.count.imaged_applied == 10


async def test_fine_planner_failure_images_a_fan() -> None:
    rover = FakeRover(failing={"fine_plan": -1}, steps=1)
    mission, done = await fly(rover)
    assert done.images == 5 and mission.count.fallbacks >= 1
    yaws = [c[1] for c in rover.calls if c[0] == "point"]
    assert yaws == pytest.approx(np.radians(np.linspace(-90, 90, 5)))


async def test_service_gone_stops_the_mission_with_reason() -> None:
    rover = FakeRover(steps=5)

    async def gone():
        raise ServiceGone("capture", "sim_bridge", "not alive for 30 s")

    rover.capture = gone  # type: ignore[method-assign]
    _, done = await fly(rover)
    assert done.reason.startswith("service sim_bridge gone")
    assert rover.statuses[-1].phase == "done"


async def test_degraded_planner_status_still_adopts_the_plan() -> None:
    rover = FakeRover(steps=1)

    async def max_iter(phi, start, steps, visited=None):
        reply = await FakeRover.coarse_plan(rover, phi, start, steps)
        return reply.model_copy(update={"status": "failed"})

    rover.coarse_plan = max_iter  # type: ignore[method-assign]
    mission, _ = await fly(rover)
    assert [p.reason for p in rover.plans] == ["initial"] and mission.count.fallbacks == 0


def test_every_camera_method_has_a_module_and_a_name_on_the_wire() -> None:
    assert set(METHODS) == {"bl-eto", "bl-eto+", "fixed", "random", "nbv", "sweep"}
    for message in (MissionStatus, MissionDone):  # the wire's method names are the registry's
        assert set(get_args(message.model_fields["method"].annotation)) == set(METHODS)
    for name, method in METHODS.items():
        assert method.name == name and method.__module__.startswith("services.executive.methods.")


def test_planner_status_on_the_wire_is_what_the_planners_return() -> None:
    ipopt = (
        "Solve_Succeeded",
        "Solved_To_Acceptable_Level",
        "Maximum_Iterations_Exceeded",
        "Infeasible_Problem_Detected",
    )
    statuses = {solve_status({"return_status": s}) for s in ipopt}
    assert statuses == set(get_args(PlannerStatus))
    with pytest.raises(ValidationError):  # IPOPT's own words are not a status
        FinePlanReply(
            states=np.zeros((5, 2)), ergodic_metric=0.1, status="Solve_Succeeded", solve_ms=1.0
        )


def test_paper_config_is_the_papers_random_camera_and_time_accounting() -> None:
    deploy = Path(__file__).resolve().parents[2] / "deploy"
    paper = load_config(ExecutiveConfig, "executive", deploy / "paper.toml")
    assert paper.random_camera == "sphere"
    # the paper's non-occluded camera space: the sphere less the rover body's own occlusion,
    # whose floor python -m deploy.occlusion measures at -64 deg (docs/design.md)
    assert (paper.random_yaw_limit_deg, paper.random_pitch_min_deg, paper.random_pitch_max_deg) == (
        135.0,
        -64.0,
        90.0,
    )
    tm = paper.time_model
    assert not tm.charge_slews and tm.capture_classify_s == 1.5 and tm.coarse_plan_s == 0.0
    assert paper.fixed_pitch_deg == 0.0  # the paper's default orientation (0, 0)
    mission = load_config(ExecutiveConfig, "executive", deploy / "mission.toml")
    assert mission.random_camera == "uniform" and mission.time_model.charge_slews
    assert (mission.random_pitch_min_deg, mission.random_pitch_max_deg) == (-80.0, 20.0)


def test_executive_config_defaults_and_overrides() -> None:
    config = load_config(
        ExecutiveConfig,
        "executive",
        None,
        ['method="random"', "workspace.minutes=30", "timeouts.drive=60.0", "seed=3"],
    )
    assert config.method == "random" and config.end_s == 1800.0 and config.seed == 3
    assert config.timeouts.drive == 60.0 and config.images_per_sweep == 5
    assert config.fixed_pitch_deg == 0.0 and config.time_model.coarse_plan_s == 6.0
    own = set(ExecutiveConfig.model_fields) - set(ServiceConfig.model_fields)
    for name in own:
        assert ExecutiveConfig.model_fields[name].description, f"{name} has no description"
    with pytest.raises(ValueError):
        load_config(ExecutiveConfig, "executive", None, ['method="greedy"'])


# --------------------------------------------------------------------------------------------
# behaviour held fixed


@pytest.mark.parametrize("scenario", sorted(schedule_trace.SCENARIOS))
def test_call_trace_matches_the_recorded_schedule(scenario: str) -> None:
    """Every call (operation, mission time, arguments), plan event, status and the summary of
    a scripted mission per method are those recorded from the schedule before its refactor
    (tests/support/schedule_trace.py)."""
    expected = json.loads(TRACES.read_text())[scenario]
    got = schedule_trace.trace(scenario)
    for key in ("calls", "plans", "statuses"):
        for i, (a, b) in enumerate(zip(got[key], expected[key], strict=False)):
            assert a == b, f"{key}[{i}]"
        assert len(got[key]) == len(expected[key]), key
    # MissionDone v2 added planning_s since the recording: the sum of the recorded plan
    # charges, less the advance calls the scenario fails
    failed = schedule_trace.SCENARIOS[scenario][1].get("fail_calls", {}).get("advance", set())
    advances = [c for c in expected["calls"] if c[0] == "advance"]
    charged = [c[2] for i, c in enumerate(advances) if c[3].endswith(" plan") and i not in failed]
    done = dict(got["done"])
    assert charged and done.pop("planning_s") == pytest.approx(sum(charged))
    assert done == expected["done"]


# --------------------------------------------------------------------------------------------
# resuming (issue #14)


@pytest.mark.parametrize(
    "method, body",
    [
        ("bl-eto", {}),
        ("random", {}),
        ("fixed", {}),
        # the spiral body's place on its route (replanned every 3 steps) is checkpointed too:
        # resumed far enough along that the route's start is out of the search window
        ("fixed", {"body": "spiral", "spiral_horizon": 3, "at": "s9"}),
    ],
)
async def test_a_mission_resumed_at_a_step_goes_on_as_if_it_never_stopped(
    method: str, body: dict, tmp_path: Path
) -> None:
    """The progress handed over at a coarse step's start, checkpointed and read back, resumes
    a mission on a rover in the same state (here: a copy of the fake taken at that moment) to
    the same end: the same calls after that step's start and the same MissionDone."""
    import copy

    from common.durable import Checkpoint
    from common.messages import encode

    rover = FakeRover(rocks={2, 9, 14}, plan_steps=48, plan_step_m=1.5)
    saved: dict[str, tuple[dict, FakeRover]] = {}

    def keep(progress: dict) -> None:
        saved[progress["step"]] = (copy.deepcopy(progress), copy.deepcopy(rover))

    body = dict(body)
    at_step = body.pop("at", "s3")
    config = MissionConfig(method=method, minutes=4, **body)
    done = await Mission(rover, config, TimeModel(), on_boundary=keep).run()
    assert list(saved) == [f"s{k}" for k in range(len(saved))]  # every step's start
    assert done.coarse_steps <= len(saved) <= done.coarse_steps + 1  # + a last cut short
    progress, at = saved[at_step]
    ck = Checkpoint(tmp_path / "m.checkpoint", "m")
    ck.save(progress)
    n = len(at.calls)
    again = await Mission(at, config, TimeModel(), resume=ck.load()).run()
    assert encode(again) == encode(done)
    assert repr(at.calls[n:]) == repr(rover.calls[n:]) and len(at.calls) == len(rover.calls)
    assert at.steps_begun[-1][0] == "end" and (at_step, progress["time_s"]) in at.steps_begun
