"""Properties of the coarse (rover body) planner and its CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from services.coarse_planner import cli
from services.coarse_planner.planner import (
    CoarsePlan,
    CoarsePlanner,
    CoarsePlannerConfig,
    unicycle_rollout,
)

CFG = CoarsePlannerConfig()
L = 100.0
#: Tolerances: the NLP solves to 1e-4 of the workspace (1 cm), see planner._FEAS_TOL.
TOL_M = 0.011


def two_region_map() -> np.ndarray:
    """The paper's prior: uniform with two regions scaled by 50 (Sec. IV-B)."""
    phi = np.ones((100, 100))
    phi[15:35, 55:80] *= 50.0
    phi[60:85, 15:40] *= 50.0
    return phi


def in_regions(states: np.ndarray) -> float:
    x, y = states[1:, 0], states[1:, 1]
    a = (x >= 15) & (x < 35) & (y >= 55) & (y < 80)
    b = (x >= 60) & (x < 85) & (y >= 15) & (y < 40)
    return float(np.mean(a | b))


def spiky_map(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ii, jj = np.meshgrid(np.arange(100) + 0.5, np.arange(100) + 0.5, indexing="ij")
    phi = two_region_map()
    for _ in range(3):
        c = rng.uniform(10, 90, 2)
        phi += 100 * np.exp(-((ii - c[0]) ** 2 + (jj - c[1]) ** 2) / 18.0)
    return phi


@pytest.fixture(scope="module")
def planner() -> CoarsePlanner:
    return CoarsePlanner()


def assert_valid(plan: CoarsePlan, start: np.ndarray, cfg: CoarsePlannerConfig = CFG) -> None:
    T = cfg.horizon
    assert plan.states.shape == (T + 1, 3)
    assert plan.controls.shape == (T, 2)
    np.testing.assert_allclose(plan.states[0], start, atol=1e-9)
    # Dynamics: the states are the unicycle rollout of the controls.
    np.testing.assert_allclose(unicycle_rollout(start, plan.controls), plan.states, atol=TOL_M)
    speed, turn = plan.controls.T
    assert np.all(speed >= -1e-6) and np.all(speed <= cfg.max_step_m + 1e-6)
    assert np.all(np.abs(turn) <= cfg.max_turn_rad + 1e-6)
    steps = np.linalg.norm(np.diff(plan.states[:, :2], axis=0), axis=1)
    assert np.all(steps <= cfg.max_step_m + TOL_M)
    lo = np.minimum(cfg.margin_m, start[:2]) - TOL_M
    hi = np.maximum(L - cfg.margin_m, start[:2]) + TOL_M
    assert np.all(plan.states[1:, :2] >= lo) and np.all(plan.states[1:, :2] <= hi)
    assert plan.feasible
    assert np.isfinite(plan.ergodic_metric) and plan.ergodic_metric >= 0
    assert plan.cost >= plan.ergodic_metric


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_plan_respects_dynamics_bounds_and_step_limit(planner, seed):
    rng = np.random.default_rng(seed)
    start = np.array([rng.uniform(5, 95), rng.uniform(5, 95), rng.uniform(-np.pi, np.pi)])
    plan = planner.plan(spiky_map(seed), start)
    assert plan.status in ("solved", "acceptable")
    assert not plan.warm_started
    assert_valid(plan, start)


def test_start_inside_margin_heading_out_stays_feasible(planner):
    start = np.array([0.3, 50.0, np.pi])  # at the west edge, facing west
    plan = planner.plan(two_region_map(), start)
    assert_valid(plan, start)
    assert np.all(plan.states[:, :2] >= -TOL_M) and np.all(plan.states[:, :2] <= L + TOL_M)


def test_two_region_plan_spends_more_time_in_the_regions_than_uniform_plan(planner):
    for start in (np.array([50.0, 50.0, 0.0]), np.array([80.0, 70.0, 2.5])):
        informed = planner.plan(two_region_map(), start)
        uniform = planner.plan(np.ones((100, 100)), start)
        # The regions hold 85% of the prior's mass and 10% of the area.
        assert in_regions(informed.states) > in_regions(uniform.states) + 0.2
        assert in_regions(informed.states) > 0.5


def test_warm_start_needs_fewer_iterations_than_cold(planner):
    cold_planner = CoarsePlanner()
    warm_iters, cold_iters = 0, 0
    for seed, start in enumerate([(50.0, 50.0, 0.0), (20.0, 30.0, 1.0), (70.0, 80.0, -2.0)]):
        phi = spiky_map(seed)
        first = planner.plan(phi, start)
        warm = planner.replan(phi, first.states[1], steps_executed=1)
        cold = cold_planner.plan(phi, first.states[1])
        assert warm.warm_started
        assert_valid(warm, first.states[1])
        warm_iters += warm.iterations
        cold_iters += cold.iterations
    assert warm_iters < cold_iters


def test_replan_shifts_by_steps_executed_and_falls_back_to_cold(planner):
    phi = two_region_map()
    first = planner.plan(phi, (30.0, 30.0, 0.5))
    warm = planner.replan(phi, first.states[3], steps_executed=3)
    assert warm.warm_started
    assert_valid(warm, first.states[3])
    # Nothing of the previous plan left: cold.
    cold = planner.replan(phi, warm.states[-1], steps_executed=CFG.horizon)
    assert not cold.warm_started
    planner.reset()
    assert not planner.replan(phi, cold.states[1]).warm_started


def test_iteration_limit_reports_status_with_a_feasible_plan():
    cfg = CoarsePlannerConfig(max_iter=1, horizon=12)
    plan = CoarsePlanner(cfg).plan(two_region_map(), (40.0, 40.0, 0.0))
    assert plan.status == "max_iter"
    assert_valid(plan, np.array([40.0, 40.0, 0.0]), cfg)


@pytest.mark.parametrize("start", [(-1.0, 50.0, 0.0), (50.0, 100.5, 0.0), (np.nan, 1.0, 0.0)])
def test_start_outside_workspace_is_rejected(planner, start):
    with pytest.raises(ValueError, match="start"):
        planner.plan(two_region_map(), start)


def test_bad_map_is_rejected(planner):
    with pytest.raises(ValueError, match="shape"):
        planner.plan(np.ones((270, 180)), (50.0, 50.0, 0.0))


# --- CLI ---------------------------------------------------------------------------------------


@pytest.fixture
def map_file(tmp_path):
    def write(arr: object, name: str = "map.npy") -> str:
        path = tmp_path / name
        np.save(path, arr)
        return str(path)

    return write


def test_cli_prints_one_json_object(map_file, capsys):
    path = map_file(two_region_map())
    assert cli.main(["plan", "--map", path, "--start", "50", "50", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert np.asarray(out["states"]).shape == (CFG.horizon + 1, 3)
    assert np.asarray(out["controls"]).shape == (CFG.horizon, 2)
    assert out["states"][0] == [50.0, 50.0, 0.0]
    for key in ("ergodic_metric", "solve_ms_cold", "solve_ms_warm", "iterations", "status"):
        assert key in out


@pytest.mark.parametrize(
    ("arr", "start", "reason"),
    [
        (np.full((100, 100), np.nan), ("50", "50", "0"), "NaN"),
        (np.full((100, 100), np.inf), ("50", "50", "0"), "infinite"),
        (-np.ones((100, 100)), ("50", "50", "0"), "negative"),
        (np.zeros((100, 100)), ("50", "50", "0"), "all zero"),
        (np.ones((50, 100)), ("50", "50", "0"), "shape"),
        (np.ones((100, 100)), ("150", "50", "0"), "outside the workspace"),
    ],
)
def test_cli_bad_input_exits_nonzero_with_one_line(map_file, capsys, arr, start, reason):
    code = cli.main(["plan", "--map", map_file(arr), "--start", *start, "--json"])
    captured = capsys.readouterr()
    assert code != 0
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0]


def test_cli_unreadable_or_missing_file(tmp_path, capsys):
    garbage = tmp_path / "garbage.npy"
    garbage.write_text("not a numpy file")
    for path in (str(garbage), str(tmp_path / "missing.npy")):
        assert cli.main(["plan", "--map", path, "--start", "1", "1", "0"]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "cannot read map" in err[0]


def test_cli_usage_error_and_module_entry_point(tmp_path):
    assert cli.main(["plan", "--start", "1", "2"]) == 2  # argparse usage error
    run = subprocess.run(
        [sys.executable, "-m", "services.coarse_planner", "plan", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0 and "--start X Y HEADING" in run.stdout


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_minimum_step_keeps_every_step_moving(seed):
    cfg = CoarsePlannerConfig(min_step_m=3.0)
    planner = CoarsePlanner(cfg)
    rng = np.random.default_rng(seed)
    start = np.array([*rng.uniform(10, 90, 2), rng.uniform(-np.pi, np.pi)])
    plan = planner.plan(two_region_map(), start)
    assert plan.feasible and plan.status in ("solved", "acceptable")
    steps = np.hypot(*np.diff(plan.states[:, :2], axis=0).T)
    assert steps.min() >= 3.0 - 1e-3 and steps.max() <= cfg.max_step_m + 1e-3


def test_memory_sends_the_plan_where_the_rover_has_not_been():
    """Past positions stay in c_k: on a uniform map, after a past in the west half, the plan
    spends its time in the east; memory_steps = 0 (the paper) ignores the past."""
    rng = np.random.default_rng(3)
    past = np.column_stack([rng.uniform(0, 50, 150), rng.uniform(0, 100, 150)])
    start = np.array([50.0, 50.0, 0.0])
    flat = np.ones((100, 100))
    plain = CoarsePlanner(CoarsePlannerConfig(min_step_m=3.0)).plan(flat, start, visited=past)
    memory = CoarsePlanner(CoarsePlannerConfig(min_step_m=3.0, memory_steps=150))
    plan = memory.plan(flat, start, visited=past)
    assert_valid(plan, start, memory.config)
    assert np.mean(plan.states[1:, 0] > 50.0) > 0.8
    assert np.mean(plan.states[1:, 0] > 50.0) > np.mean(plain.states[1:, 0] > 50.0) + 0.2
    # Only the last memory_steps positions count: an old past in the east is forgotten.
    east = np.column_stack([rng.uniform(50, 100, 150), rng.uniform(0, 100, 150)])
    again = memory.plan(flat, start, visited=np.vstack([east, past]))
    np.testing.assert_allclose(again.states, plan.states, atol=1e-6)
    with pytest.raises(ValueError, match="visited"):
        memory.plan(flat, start, visited=np.ones((3, 3)))


def test_a_footprint_plan_minimises_the_blurred_metric_of_the_whole_track() -> None:
    """footprint_m > 0 with memory: the plan's cost is ((n + T) / T)^2 x E_G of the whole track
    (past and plan) plus the control cost, E_G = sum_k Lambda_k (G_k c_k - phi_k)^2, computed
    here directly from the coefficients (planner docstring); its ergodic_metric stays the
    paper's E of the plan alone. Its plan differs from the point plan's on the same problem."""
    from common.ergodic import coefficient_metric, footprint_gain, map_coefficients
    from common.ergodic import trajectory_coefficients as coeffs

    rng = np.random.default_rng(4)
    past = np.column_stack([rng.uniform(0, 50, 60), rng.uniform(0, 100, 60)])
    start = np.array([50.0, 50.0, 0.0])
    phi = two_region_map()
    cfg = CoarsePlannerConfig(min_step_m=3.0, memory_steps=60, footprint_m=5.0)
    planner = CoarsePlanner(cfg)
    plan = planner.plan(phi, start, visited=past)
    assert plan.feasible and plan.status in ("solved", "acceptable")
    basis, s = planner.basis, 1.0 / L  # the planner's unit box
    track = np.vstack([past, plan.states[1:, :2]]) * s
    gain = footprint_gain(basis, cfg.footprint_m * s)
    p = phi / phi.sum()
    e_g = float(np.sum(basis.lambda_k * (gain * coeffs(basis, track) - map_coefficients(basis, p))
                       ** 2))
    n, T = len(past), cfg.horizon
    r_v, r_w = cfg.control_weight
    control = float(np.sum(r_v * plan.controls[:, 0] ** 2 + r_w * plan.controls[:, 1] ** 2))
    assert plan.cost == pytest.approx(((n + T) / T) ** 2 * e_g + control, rel=1e-6)
    paper_e = coefficient_metric(basis, coeffs(basis, plan.states[1:, :2] * s),
                                 map_coefficients(basis, p))
    assert plan.ergodic_metric == pytest.approx(paper_e, rel=1e-9)
    point = CoarsePlanner(CoarsePlannerConfig(min_step_m=3.0, memory_steps=60))
    other = point.plan(phi, start, visited=past)
    assert np.abs(other.states[:, :2] - plan.states[:, :2]).max() > 1.0


def test_a_fleet_plan_minimises_the_metric_of_every_rover_s_points() -> None:
    """Issue 32: with ``others`` (another rover's track and plan), the plan's cost is
    ((m + T) / T)^2 x E of the concatenation of the others' points and this plan, plus the
    control cost: the fleet's combined time average, by hand from the coefficients."""
    from common.ergodic import ergodic_metric, map_coefficients

    rng = np.random.default_rng(5)
    other = np.column_stack([rng.uniform(50, 100, 80), rng.uniform(0, 100, 80)])
    start = np.array([50.0, 50.0, 0.0])
    phi = two_region_map()
    cfg = CoarsePlannerConfig(min_step_m=3.0)
    planner = CoarsePlanner(cfg)
    plan = planner.plan(phi, start, others=other)
    assert plan.feasible
    basis, s = planner.basis, 1.0 / L
    fleet = np.vstack([other, plan.states[1:, :2]]) * s
    e = ergodic_metric(basis, fleet, map_coefficients(basis, phi / phi.sum()))
    m, T = len(other), cfg.horizon
    r_v, r_w = cfg.control_weight
    control = float(np.sum(r_v * plan.controls[:, 0] ** 2 + r_w * plan.controls[:, 1] ** 2))
    assert plan.cost == pytest.approx(((m + T) / T) ** 2 * e + control, rel=1e-6)
    with pytest.raises(ValueError, match="others"):
        planner.plan(phi, start, others=np.ones((2, 3)))


def test_a_rover_plans_away_from_ground_another_rover_covers() -> None:
    """Issue 32: on a uniform map, with another rover's track and plan in the east half, a
    rover's plan goes west; planning alone it does not prefer the west. memory_steps = 0 (the
    paper): the others are kept whatever this rover's own memory."""
    rng = np.random.default_rng(6)
    east = np.column_stack([rng.uniform(50, 100, 150), rng.uniform(0, 100, 150)])
    start = np.array([50.0, 50.0, np.pi / 2])
    flat = np.ones((100, 100))
    planner = CoarsePlanner(CoarsePlannerConfig(min_step_m=3.0))
    alone = planner.plan(flat, start)
    fleet = planner.plan(flat, start, others=east)
    west = np.mean(fleet.states[1:, 0] < 50.0)
    assert west > 0.8
    assert west > np.mean(alone.states[1:, 0] < 50.0) + 0.2


def test_a_restored_warm_start_plans_as_the_planner_that_made_it(planner, tmp_path):
    """Issue #14: the warm start is the planner's only state; checkpointed and read back by a
    fresh planner it gives the same replan, bit for bit, as the planner that kept it (and a
    fresh planner without it plans otherwise: the state matters)."""
    from common.durable import Checkpoint

    phi = spiky_map(4)
    first = planner.plan(phi, (40.0, 60.0, 0.3))
    ck = Checkpoint(tmp_path / "planner.checkpoint", "m")
    ck.save({"warm_start": planner.warm_start()})
    kept = planner.replan(phi, first.states[2], steps_executed=2)
    fresh = CoarsePlanner()
    fresh.restore_warm_start(ck.load()["warm_start"])
    again = fresh.replan(phi, first.states[2], steps_executed=2)
    assert again.warm_started and kept.warm_started
    assert np.array_equal(again.states, kept.states) and again.iterations == kept.iterations
    cold = CoarsePlanner().replan(phi, first.states[2], steps_executed=2)
    assert not cold.warm_started and not np.array_equal(cold.states, kept.states)
    fresh.restore_warm_start(None)
    assert not fresh.replan(phi, first.states[2], steps_executed=2).warm_started
