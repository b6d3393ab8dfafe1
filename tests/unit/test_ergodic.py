"""Properties of the ergodic core (common/ergodic.py, paper Eq. 3)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.ergodic import (
    Basis,
    ErgodicHessianCallback,
    ergodic_metric,
    ergodic_metric_casadi,
    ergodic_metric_gradient,
    ergodic_metric_hessian,
    footprint_gain,
    map_coefficients,
    trajectory_coefficients,
    trajectory_coefficients_casadi,
    validate_map,
    validate_points,
    with_footprint,
)

# Boxes as the planners use them: coarse in metres, fine in radians with an offset origin.
BOXES = [
    ((100.0, 100.0), (0.0, 0.0)),
    ((np.radians(270.0), np.radians(180.0)), (np.radians(-135.0), np.radians(-90.0))),
    ((3.0, 7.5), (-1.0, 2.0)),
]

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True)


def random_map(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A positive map with a few bumps."""
    ii, jj = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    phi = np.ones(shape)
    for _ in range(3):
        c = rng.uniform(0, 1, 2) * shape
        phi += 20 * np.exp(-((ii - c[0]) ** 2 + (jj - c[1]) ** 2) / (2 * (0.1 * shape[0]) ** 2))
    return phi


def random_points(rng: np.random.Generator, basis: Basis, n: int) -> np.ndarray:
    return basis.lower + rng.uniform(0, 1, (n, 2)) * basis.lengths


def sample_from_map(rng: np.random.Generator, basis: Basis, p: np.ndarray, n: int) -> np.ndarray:
    """n points drawn from the piecewise-constant density of the probability grid p."""
    cells = rng.choice(p.size, size=n, p=p.ravel())
    i, j = np.unravel_index(cells, p.shape)
    u = (np.column_stack([i, j]) + rng.uniform(0, 1, (n, 2))) / p.shape
    return basis.lower + u * basis.lengths


@pytest.mark.parametrize(("lengths", "lower"), BOXES)
@pytest.mark.parametrize("shape", [(100, 100), (270, 180), (23, 41)])
def test_uniform_map_has_only_the_constant_mode(lengths, lower, shape):
    basis = Basis.for_box(lengths, 10, lower=lower)
    phi_k = map_coefficients(basis, validate_map(np.full(shape, 3.7), shape))
    assert phi_k[0, 0] == pytest.approx(1.0)
    rest = phi_k.copy()
    rest[0, 0] = 0.0
    assert np.abs(rest).max() < 1e-12


@pytest.mark.parametrize(("lengths", "lower"), BOXES)
def test_h_k_normalises_and_basis_is_orthogonal(lengths, lower):
    basis = Basis.for_box(lengths, (6, 5), lower=lower)
    # Midpoint rule on a fine grid: 1/|W| int F_k F_j dw = delta_kj.
    n = 400
    w_0 = lower[0] + (np.arange(n) + 0.5) * lengths[0] / n
    w_1 = lower[1] + (np.arange(n) + 0.5) * lengths[1] / n
    grid = np.stack(np.meshgrid(w_0, w_1, indexing="ij"), -1).reshape(-1, 2)
    f = basis.basis_functions(grid).reshape(len(grid), -1)  # (N, K_0 K_1)
    gram = f.T @ f / len(grid)
    np.testing.assert_allclose(gram, np.eye(gram.shape[0]), atol=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_metric_nearly_zero_for_long_trajectory_sampled_from_map(seed):
    rng = np.random.default_rng(seed)
    basis = Basis.for_box((100.0, 100.0), 10)
    p = validate_map(random_map(rng, (100, 100)), (100, 100))
    phi_k = map_coefficients(basis, p)
    sampled = ergodic_metric(basis, sample_from_map(rng, basis, p, 200_000), phi_k)
    uniform = ergodic_metric(basis, random_points(rng, basis, 200_000), phi_k)
    assert sampled < 1e-4
    assert sampled < 1e-2 * uniform


@pytest.mark.parametrize("seed", [0, 1])
def test_metric_is_unit_free(seed):
    """Same trajectory and map in metres or on the unit box: same E (h_k normalised per area)."""
    rng = np.random.default_rng(seed)
    p = validate_map(random_map(rng, (100, 100)), (100, 100))
    pts = rng.uniform(0, 100, (48, 2))
    b_m = Basis.for_box((100.0, 100.0), 10)
    b_1 = Basis.for_box((1.0, 1.0), 10)
    e_m = ergodic_metric(b_m, pts, map_coefficients(b_m, p))
    e_1 = ergodic_metric(b_1, pts / 100.0, map_coefficients(b_1, p))
    assert e_m == pytest.approx(e_1, rel=1e-12)


@SETTINGS
@given(seed=st.integers(0, 10_000), box=st.sampled_from(BOXES), n=st.integers(1, 12))
def test_gradient_and_hessian_match_finite_differences(seed, box, n):
    rng = np.random.default_rng(seed)
    basis = Basis.for_box(box[0], (7, 6), lower=box[1])
    phi_k = map_coefficients(basis, validate_map(random_map(rng, (30, 20)), (30, 20)))
    pts = random_points(rng, basis, n)
    weight, c_offset = 1.0 / (n + 2), rng.normal(0, 0.1, phi_k.shape)
    energy, grad = ergodic_metric_gradient(basis, pts, phi_k, weight, c_offset)
    hess = ergodic_metric_hessian(basis, pts, phi_k, weight, c_offset)
    assert energy == pytest.approx(ergodic_metric(basis, pts, phi_k, weight, c_offset))
    eps = 1e-6 * basis.lengths.max()
    grad_fd = np.zeros_like(pts)
    hess_fd = np.zeros((2 * n, 2 * n))
    for t in range(n):
        for i in range(2):
            d = np.zeros_like(pts)
            d[t, i] = eps
            e_p = ergodic_metric(basis, pts + d, phi_k, weight, c_offset)
            e_m = ergodic_metric(basis, pts - d, phi_k, weight, c_offset)
            grad_fd[t, i] = (e_p - e_m) / (2 * eps)
            g_p = ergodic_metric_gradient(basis, pts + d, phi_k, weight, c_offset)[1]
            g_m = ergodic_metric_gradient(basis, pts - d, phi_k, weight, c_offset)[1]
            hess_fd[:, 2 * t + i] = ((g_p - g_m) / (2 * eps)).ravel()
    scale_g = max(np.abs(grad).max(), 1e-12)
    scale_h = max(np.abs(hess).max(), 1e-12)
    assert np.abs(grad - grad_fd).max() < 1e-6 * scale_g + 1e-10
    assert np.abs(hess - hess_fd).max() < 1e-5 * scale_h + 1e-9
    np.testing.assert_allclose(hess, hess.T, atol=1e-14 * scale_h)


@SETTINGS
@given(seed=st.integers(0, 10_000), box=st.sampled_from(BOXES), n=st.integers(1, 20))
def test_casadi_metric_equals_numpy(seed, box, n):
    rng = np.random.default_rng(seed)
    basis = Basis.for_box(box[0], (8, 5), lower=box[1])
    phi_k = map_coefficients(basis, validate_map(random_map(rng, (40, 30)), (40, 30)))
    pts = random_points(rng, basis, n)
    weight, c_offset = 1.0 / (n + 3), rng.normal(0, 0.1, phi_k.shape)
    w_0, w_1 = ca.SX.sym("w_0", n), ca.SX.sym("w_1", n)
    phi = ca.SX.sym("phi", *phi_k.shape)
    f = ca.Function(
        "f",
        [w_0, w_1, phi],
        [
            ergodic_metric_casadi(basis, w_0, w_1, phi, weight, ca.DM(c_offset)),
            trajectory_coefficients_casadi(basis, w_0, w_1),
        ],
    )
    energy, c_k = f(pts[:, 0], pts[:, 1], phi_k)
    assert float(energy) == pytest.approx(
        ergodic_metric(basis, pts, phi_k, weight, c_offset), rel=1e-10, abs=1e-14
    )
    np.testing.assert_allclose(np.asarray(c_k), trajectory_coefficients(basis, pts), atol=1e-12)


def test_hessian_callback_scatters_upper_triangle():
    rng = np.random.default_rng(3)
    basis = Basis.for_box((1.0, 1.0), 6)
    phi_k = map_coefficients(basis, validate_map(random_map(rng, (20, 20)), (20, 20)))
    n, n_x = 7, 25
    index = rng.permutation(n_x)[: 2 * n].reshape(n, 2)
    cb = ErgodicHessianCallback("h", basis, index, n_x)
    pts = rng.uniform(0, 1, (n, 2))
    got = np.asarray(ca.DM(cb(ca.DM(pts[:, 0]), ca.DM(pts[:, 1]), ca.DM(phi_k))).full())
    hess = ergodic_metric_hessian(basis, pts, phi_k)
    want = np.zeros((n_x, n_x))
    idx = index.ravel()
    want[np.ix_(idx, idx)] = hess
    np.testing.assert_allclose(got, np.triu(want), atol=1e-14)


@pytest.mark.parametrize(
    ("arr", "reason"),
    [
        (np.full((4, 5), np.nan), "NaN"),
        (np.where(np.eye(4, 5) > 0, np.inf, 1.0), "infinite"),
        (-np.ones((4, 5)), "negative"),
        (np.zeros((4, 5)), "all zero"),
        (np.ones((5, 4)), "shape"),
        (np.ones((4, 5, 1)), "shape"),
        (np.array([["a"] * 5] * 4), "numeric"),
    ],
)
def test_validate_map_rejects_bad_maps(arr, reason):
    with pytest.raises(ValueError, match=reason):
        validate_map(arr, (4, 5))


def test_validate_map_normalises():
    arr = np.arange(20.0).reshape(4, 5)
    p = validate_map(arr, (4, 5))
    assert p.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(p * arr.sum(), arr)


def test_validate_points_accepts_none_and_empty_rejects_bad_shapes() -> None:
    assert validate_points(None).shape == (0, 2)
    assert validate_points([]).shape == (0, 2)
    np.testing.assert_array_equal(validate_points([[1, 2], [3, 4]]), [[1.0, 2.0], [3.0, 4.0]])
    for bad in (np.ones((3, 3)), np.ones(4), [[0.0, np.nan]]):
        with pytest.raises(ValueError, match="visited must be finite"):
            validate_points(bad)


@pytest.mark.parametrize("radius", [0.0, 2.0, 5.0, 9.0])
def test_footprint_gain_is_the_gaussian_blur_of_the_trajectory(radius: float) -> None:
    """G_k c_k equals c_k of the trajectory with every point spread over the footprint's
    Gaussian (std radius / 2), by Gauss-Hermite quadrature per axis (exact for cosines to
    the quadrature's order); radius 0 is the point trajectory (Eq. 3)."""
    basis = Basis.for_box((100.0, 100.0), 10)
    rng = np.random.default_rng(1)
    points = rng.uniform(0.0, 100.0, (30, 2))
    nodes, weights = np.polynomial.hermite_e.hermegauss(40)  # E[f(z)], z ~ N(0, 1)
    weights = weights / weights.sum()
    sigma = radius / 2.0
    dx, dy = np.meshgrid(nodes * sigma, nodes * sigma, indexing="ij")
    spread = (points[:, None, :] + np.stack([dx.ravel(), dy.ravel()], axis=1)[None]).reshape(-1, 2)
    w = np.outer(weights, weights).ravel()
    blurred = sum(  # c_k of the spread points, each weighted by its quadrature weight
        wi * trajectory_coefficients(basis, spread[i :: len(w)], weight=1.0 / len(points))
        for i, wi in enumerate(w)
    )
    gain = footprint_gain(basis, radius)
    np.testing.assert_allclose(gain * trajectory_coefficients(basis, points), blurred, atol=1e-10)
    assert np.all(gain > 0) and np.all(gain <= 1.0)
    assert (radius == 0.0) == bool(np.all(gain == 1.0))
    wide, _ = with_footprint(basis, radius)
    np.testing.assert_allclose(wide.lambda_k, basis.lambda_k * gain**2)
    with pytest.raises(ValueError, match="radius"):
        footprint_gain(basis, -1.0)
