"""Properties of the fine (mast camera) planner and its CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.ergodic import ergodic_metric, map_coefficients, validate_map
from services.fine_planner import cli
from services.fine_planner.planner import FinePlan, FinePlanner, FinePlannerConfig

CFG = FinePlannerConfig()
T = CFG.horizon
SLEW = np.radians(CFG.max_slew_deg)
YAW_MAX = np.radians(135.0)
TOL = 1e-6


def paper_map() -> np.ndarray:
    """The paper's initial Phi_f: pitch bands x500 (-30..0 deg) and x2000 (-50..-30 deg)."""
    phi = np.ones((270, 180))
    pitch = np.arange(180) - 90 + 0.5
    phi[:, (pitch > -30) & (pitch < 0)] *= 500.0
    phi[:, (pitch > -50) & (pitch < -30)] *= 2000.0
    return phi


def spiky_map(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    phi = paper_map()
    for _ in range(2):
        i, j = rng.integers(10, 260), rng.integers(30, 100)
        phi[i - 5 : i + 5, j - 5 : j + 5] *= 30.0
    return phi


@pytest.fixture(scope="module")
def planner() -> FinePlanner:
    return FinePlanner()


def assert_valid(plan: FinePlan, start: np.ndarray, steps: int) -> None:
    assert plan.states.shape == (steps, 2)
    assert plan.controls.shape == (steps, 2)
    np.testing.assert_allclose(plan.start, start)
    np.testing.assert_allclose(start + np.cumsum(plan.controls, axis=0), plan.states, atol=1e-12)
    assert np.all(np.abs(plan.controls) <= SLEW + TOL)
    yaw, pitch = plan.states.T
    yaw_hi = max(YAW_MAX - np.radians(CFG.yaw_margin_deg), abs(start[0]))
    assert np.all(np.abs(yaw) <= yaw_hi + TOL) and np.all(np.abs(yaw) < YAW_MAX)
    p_lo, p_hi = np.radians(CFG.pitch_bounds_deg)
    assert np.all(pitch >= min(p_lo, start[1]) - TOL) and np.all(pitch <= max(p_hi, start[1]) + TOL)
    assert plan.feasible and np.isfinite(plan.ergodic_metric)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_plan_within_bounds_and_slew_limit(planner, seed):
    rng = np.random.default_rng(seed)
    start = np.radians([rng.uniform(-130, 130), rng.uniform(-85, 30)])
    plan = planner.plan(start[0], start[1], spiky_map(seed))
    assert plan.status in ("solved", "acceptable")
    assert_valid(plan, start, T)


def test_start_at_the_occlusion_edge_stays_strictly_inside(planner):
    start = np.radians([134.9, 0.0])
    plan = planner.plan(start[0], start[1], paper_map())
    assert_valid(plan, start, T)


def test_plan_looks_where_the_information_is(planner):
    plan = planner.plan(0.0, 0.0, paper_map())
    pitch = np.degrees(plan.states[:, 1])
    # ~99% of the prior's mass is in -50 < pitch < 0.
    assert np.mean((pitch > -55) & (pitch < 5)) >= 0.8


@pytest.mark.parametrize("step", [1, 2, 4])
def test_replan_returns_the_remaining_steps_with_visited_fixed(planner, step):
    phi = paper_map()
    first = planner.plan(0.3, -0.2, phi)
    updated = spiky_map(step)
    re = planner.replan(first, step, updated)
    assert_valid(re, first.states[step - 1], T - step)
    np.testing.assert_allclose(re.visited, first.states[:step])
    # E is the sweep's: visited and new poses together, each weighted 1/T.
    phi_k = map_coefficients(planner.basis, validate_map(updated, CFG.map_shape))
    sweep = np.vstack([first.states[:step], re.states])
    assert re.ergodic_metric == pytest.approx(ergodic_metric(planner.basis, sweep, phi_k))
    if step < T - 1:  # chained replans keep accumulating the visited poses
        again = planner.replan(re, 1, updated)
        assert len(again.states) == T - step - 1 and len(again.visited) == step + 1


def test_bad_inputs_are_rejected(planner):
    with pytest.raises(ValueError, match="outside"):
        planner.plan(np.radians(140.0), 0.0, paper_map())
    with pytest.raises(ValueError, match="outside"):
        planner.plan(np.radians(-135.0), 0.0, paper_map())
    with pytest.raises(ValueError, match="shape"):
        planner.plan(0.0, 0.0, np.ones((100, 100)))
    with pytest.raises(ValueError, match="steps"):
        planner.plan(0.0, 0.0, paper_map(), steps=0)
    first = planner.plan(0.0, 0.0, paper_map())
    with pytest.raises(ValueError, match="step"):
        planner.replan(first, T, paper_map())


# --- CLI ---------------------------------------------------------------------------------------


@pytest.fixture
def map_file(tmp_path):
    def write(arr: object) -> str:
        path = tmp_path / "phi_f.npy"
        np.save(path, arr)
        return str(path)

    return write


def test_cli_prints_degrees(map_file, capsys):
    code = cli.main(["plan", "--map", map_file(paper_map()), "--start", "10", "-20", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    states = np.asarray(out["states"])
    assert states.shape == (T, 2)
    assert np.all(np.abs(states[:, 0]) < 135.0)
    assert np.all(np.abs(np.diff(np.vstack([[10.0, -20.0], states]), axis=0)) <= 40.0 + 1e-6)
    for key in ("ergodic_metric", "solve_ms", "status"):
        assert key in out


@pytest.mark.parametrize(
    ("arr", "start", "reason"),
    [
        (np.full((270, 180), np.nan), ("0", "0"), "NaN"),
        (np.full((270, 180), -np.inf), ("0", "0"), "infinite"),
        (-np.ones((270, 180)), ("0", "0"), "negative"),
        (np.zeros((270, 180)), ("0", "0"), "all zero"),
        (np.ones((180, 270)), ("0", "0"), "shape"),
        (np.ones((270, 180)), ("170", "0"), "outside"),
        (np.ones((270, 180)), ("0", "-95"), "outside"),
    ],
)
def test_cli_bad_input_exits_nonzero_with_one_line(map_file, capsys, arr, start, reason):
    code = cli.main(["plan", "--map", map_file(arr), "--start", *start, "--json"])
    captured = capsys.readouterr()
    assert code != 0 and captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0]


def test_cli_unreadable_file(tmp_path, capsys):
    bad = tmp_path / "bad.npy"
    bad.write_bytes(b"\x93NUMPY garbage")
    assert cli.main(["plan", "--map", str(bad), "--start", "0", "0"]) == 1
    assert "cannot read map" in capsys.readouterr().err
