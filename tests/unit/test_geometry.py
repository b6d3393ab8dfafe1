"""Unit tests for common.geometry (conventions.md frames, pinhole and DEM)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import (
    DEM,
    PinholeIntrinsics,
    camera_direction,
    camera_rotation,
    pixel_centres,
    pixel_rays,
    project_points,
    quaternion_xyzw,
    rotation_y,
    rotation_z,
)

RNG_SEED = 7


def _random_poses(rng: np.random.Generator, n: int):
    for _ in range(n):
        yield (
            rng.uniform(-math.pi, math.pi),
            rng.uniform(-0.75 * math.pi, 0.75 * math.pi),
            rng.uniform(-0.5 * math.pi, 0.5 * math.pi),
        )


def test_intrinsics_from_fov_and_dict_round_trip():
    intr = PinholeIntrinsics.from_fov(640, 480, 60.0)
    assert intr.cx == 320.0 and intr.cy == 240.0
    assert intr.fx == intr.fy == pytest.approx(240.0 / math.tan(math.radians(30.0)))
    assert math.degrees(intr.vfov) == pytest.approx(60.0)
    assert PinholeIntrinsics.from_dict(intr.as_dict()) == intr
    with pytest.raises(ValueError):
        PinholeIntrinsics.from_fov(640, 480, 0.0)


def test_camera_direction_is_unit_and_vectorised():
    h = np.linspace(-3, 3, 7)[:, None]
    p = np.linspace(-1.5, 1.5, 5)[None, :]
    d = camera_direction(h, 0.3, p)
    assert d.shape == (7, 5, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0)
    np.testing.assert_allclose(camera_direction(0.0, 0.0, 0.0), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(camera_direction(0.0, math.pi / 2, 0.0), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(camera_direction(0.0, 0.0, -math.pi / 2), [0, 0, -1], atol=1e-15)


def test_camera_rotation_matches_direction_and_is_proper():
    rng = np.random.default_rng(RNG_SEED)
    for h, y, p in _random_poses(rng, 20):
        R = camera_rotation(rotation_z(h), y, p)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], camera_direction(h, y, p), atol=1e-12)
    # Level, untilted camera looking along +x: image x (right) is -y world, image y (down) is -z.
    R0 = camera_rotation(np.eye(3), 0.0, 0.0)
    np.testing.assert_allclose(R0, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-15)
    # Vectorised over yaw/pitch.
    Rs = camera_rotation(np.eye(3), np.array([0.0, 0.5]), np.array([-0.2, 0.1]))
    assert Rs.shape == (2, 3, 3)
    np.testing.assert_allclose(Rs[1], camera_rotation(np.eye(3), 0.5, 0.1))


def test_project_and_pixel_rays_round_trip():
    rng = np.random.default_rng(RNG_SEED)
    intr = PinholeIntrinsics.from_fov(320, 240, 55.0)
    for h, y, p in _random_poses(rng, 10):
        R = camera_rotation(rotation_z(h), y, p)
        c = rng.uniform(0, 100, 3)
        uv = rng.uniform([0, 0], [intr.width, intr.height], (50, 2))
        rays = pixel_rays(intr, R, uv)
        np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
        depth_along = rng.uniform(0.5, 50.0, 50)
        pts = c + rays * depth_along[:, None]
        uv2, depth = project_points(intr, R, c, pts)
        np.testing.assert_allclose(uv2, uv, atol=1e-8)
        assert np.all(depth > 0)
    # The principal point projects along the optical axis; points behind give NaN.
    R = camera_rotation(np.eye(3), 0.0, 0.0)
    np.testing.assert_allclose(pixel_rays(intr, R, [[intr.cx, intr.cy]])[0], [1, 0, 0])
    uv, depth = project_points(intr, R, np.zeros(3), [[-1.0, 0.0, 0.0]])
    assert depth[0] < 0 and np.all(np.isnan(uv))
    # Top-left pixel centre is at (0.5, 0.5); a world point to the left/up lands at u, v < c.
    assert tuple(pixel_centres(intr)[0]) == (0.5, 0.5)
    uv, _ = project_points(intr, R, np.zeros(3), [[10.0, 1.0, 1.0]])
    assert uv[0, 0] < intr.cx and uv[0, 1] < intr.cy


def test_dem_indexing_and_bilinear():
    n, size = 11, 100.0
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x, y = i * size / (n - 1), j * size / (n - 1)
    dem = DEM(0.1 * x + 0.02 * y + 3.0, size)  # a plane is reproduced exactly by bilinear
    np.testing.assert_allclose(dem.heights[3, 7], 0.1 * 30 + 0.02 * 70 + 3)
    rng = np.random.default_rng(RNG_SEED)
    px, py = rng.uniform(0, size, (2, 1000))
    np.testing.assert_allclose(dem.height_at(px, py), 0.1 * px + 0.02 * py + 3.0, atol=1e-12)
    # Clamped outside the square; scalar and 2-D inputs work.
    assert dem.height_at(-5.0, 50.0) == pytest.approx(dem.height_at(0.0, 50.0))
    assert dem.height_at(150.0, 150.0) == pytest.approx(0.1 * 100 + 0.02 * 100 + 3)
    assert dem.height_at(np.zeros((2, 3)), np.zeros((2, 3))).shape == (2, 3)
    np.testing.assert_array_equal(np.isnan(dem.height_at([np.nan, 1.0], 5.0)), [True, False])
    d = dem.as_arrays()
    assert DEM.from_arrays(d).height_at(12.3, 45.6) == pytest.approx(dem.height_at(12.3, 45.6))


def test_ray_intersect_flat_terrain_is_exact():
    z0, cam_h = 2.0, 1.5
    dem = DEM.flat(100.0, 101, z0)
    rng = np.random.default_rng(RNG_SEED)
    n = 2000
    origin = np.array([50.0, 50.0, z0 + cam_h])
    yaw = rng.uniform(-math.pi, math.pi, n)
    pitch = rng.uniform(-math.pi / 2, -math.radians(3.0), n)
    dirs = camera_direction(0.0, yaw, pitch)
    pts, hit = dem.ray_intersect(np.broadcast_to(origin, (n, 3)), dirs, max_range=40.0)
    t = cam_h / -dirs[:, 2]  # analytic intersection with z = z0
    expect_hit = t <= 40.0
    np.testing.assert_array_equal(hit, expect_hit)
    exact = origin + t[:, None] * dirs
    np.testing.assert_allclose(pts[hit], exact[hit], atol=1e-9)
    assert np.all(np.isnan(pts[~hit]))


@pytest.mark.parametrize("z0", [0.0, 2.0, -3.7])
def test_ray_intersect_flat_terrain_grid_of_angles_never_drops_a_hit(z0):
    # Regression: on a flat DEM the height band is a single value, so rounding at the band
    # exit must not turn hits into misses.
    dem = DEM.flat(100.0, 256, z0)
    yaw = np.radians(np.arange(-135, 135) + 0.5)
    pitch = np.radians(np.arange(-90, 0) + 0.5)
    Y, P = np.meshgrid(yaw, pitch, indexing="ij")
    dirs = camera_direction(0.3, Y, P).reshape(-1, 3)
    origin = np.array([[50.0, 50.0, z0 + 1.5]])
    pts, hit = dem.ray_intersect(origin, dirs, max_range=1000.0)
    t = 1.5 / -dirs[:, 2]
    inside = np.all((origin[:, :2] + t[:, None] * dirs[:, :2] >= 0), axis=1) & np.all(
        (origin[:, :2] + t[:, None] * dirs[:, :2] <= 100.0), axis=1
    )
    np.testing.assert_array_equal(hit, inside)
    np.testing.assert_allclose(pts[hit, 2], z0, atol=1e-9)


def test_ray_intersect_sloped_plane():
    n, size = 51, 100.0
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    x, y = i * size / (n - 1), j * size / (n - 1)
    a, b, c = 0.2, -0.1, 5.0
    dem = DEM(a * x + b * y + c, size)
    rng = np.random.default_rng(RNG_SEED)
    m = 1000
    o = np.column_stack([rng.uniform(20, 80, (m, 2)), np.zeros(m)])
    o[:, 2] = a * o[:, 0] + b * o[:, 1] + c + rng.uniform(0.5, 3.0, m)
    dirs = camera_direction(0.0, rng.uniform(-math.pi, math.pi, m), rng.uniform(-1.5, 0.3, m))
    pts, hit = dem.ray_intersect(o, dirs, max_range=60.0)
    # Analytic: n.(o + t d) = 0 with plane z - a x - b y - c = 0.
    nrm = np.array([-a, -b, 1.0])
    t = -(o @ nrm - c) / (dirs @ nrm)
    exit_t = np.full(m, np.inf)  # distance to the square's boundary in xy
    with np.errstate(divide="ignore"):
        for ax in (0, 1):
            tb = np.where(dirs[:, ax] > 0, (size - o[:, ax]) / dirs[:, ax], -o[:, ax] / dirs[:, ax])
            exit_t = np.minimum(exit_t, tb)
    expect = (t > 0) & (t <= 60.0) & (t <= exit_t)
    # Skip rays that graze the range or boundary limit within a millimetre.
    clear = (np.abs(t - 60.0) > 1e-3) & (np.abs(t - exit_t) > 1e-3)
    np.testing.assert_array_equal(hit[clear], expect[clear])
    exact = o + t[:, None] * dirs
    np.testing.assert_allclose(pts[hit], exact[hit], atol=1e-8)
    np.testing.assert_allclose(pts[hit, 2], dem.height_at(pts[hit, 0], pts[hit, 1]), atol=1e-8)


def test_ray_intersect_misses():
    dem = DEM.flat(100.0, 101, 0.0)
    o = np.array(
        [
            [50.0, 50.0, 1.5],  # above the horizon
            [50.0, 50.0, 1.5],  # horizontal
            [50.0, 50.0, 1.5],  # downward but beyond max_range
            [99.0, 50.0, 1.5],  # downward, leaves the square first
            [50.0, 50.0, -1.0],  # origin below ground
            [-1.0, 50.0, 1.5],  # origin outside the square
            [50.0, 50.0, 1.5],  # zero direction
            [50.0, 50.0, 1.5],  # NaN direction
        ]
    )
    d = np.array(
        [
            camera_direction(0, 0, 0.1),
            camera_direction(0, 0, 0.0),
            camera_direction(0, 0, -0.01),
            camera_direction(0, 0, -0.2),
            camera_direction(0, 0, -0.5),
            camera_direction(0, 0, -0.5),
            [0.0, 0.0, 0.0],
            [np.nan, 0.0, -1.0],
        ]
    )
    pts, hit = dem.ray_intersect(o, d, max_range=30.0)
    assert not hit.any()
    assert np.all(np.isnan(pts))


def test_ray_intersect_hill_occludes():
    # A ridge at x in [60, 62] m rises to 5 m; a shallow ray from x=50 hits its face, not the
    # plain behind it.
    n, size = 101, 100.0
    h = np.zeros((n, n))
    h[60:63, :] = 5.0
    dem = DEM(h, size)
    o = np.array([[50.0, 50.0, 1.5]])
    d = camera_direction(0.0, 0.0, -0.05)[None]
    pts, hit = dem.ray_intersect(o, d, max_range=80.0)
    assert hit[0]
    assert 59.0 <= pts[0, 0] <= 60.0 + 1e-9
    assert pts[0, 2] == pytest.approx(dem.height_at(pts[0, 0], pts[0, 1]), abs=1e-9)


def test_ray_intersect_hilly_terrain_matches_dense_march():
    rng = np.random.default_rng(RNG_SEED)
    n = 101
    g = np.linspace(0.0, 100.0, n)
    X, Y = np.meshgrid(g, g, indexing="ij")
    h = np.zeros((n, n))
    for _ in range(8):
        cx, cy = rng.uniform(0, 100, 2)
        s, amp = rng.uniform(4, 12), rng.uniform(-2, 4)
        h += amp * np.exp(-((X - cx) ** 2 + (Y - cy) ** 2) / (2 * s * s))
    dem = DEM(h, 100.0)
    m = 200
    o = np.column_stack([rng.uniform(20, 80, (m, 2)), np.zeros(m)])
    o[:, 2] = dem.height_at(o[:, 0], o[:, 1]) + rng.uniform(0.5, 3.0, m)
    d = camera_direction(0.0, rng.uniform(-3, 3, m), rng.uniform(-1.5, 0.2, m))
    pts, hit = dem.ray_intersect(o, d, max_range=40.0)
    # Reference: first sample below ground on a 5 mm grid along each ray.
    dt = 0.005
    ts = np.arange(0.0, 40.0, dt)
    P = o[:, None, :] + ts[None, :, None] * d[:, None, :]
    below = P[..., 2] <= dem.height_at(P[..., 0], P[..., 1])
    below &= (P[..., 0] >= 0) & (P[..., 0] <= 100) & (P[..., 1] >= 0) & (P[..., 1] <= 100)
    ref_hit = below.any(axis=1)
    np.testing.assert_array_equal(hit, ref_hit)
    t_ref = ts[below.argmax(axis=1)]
    t_got = np.einsum("ij,ij->i", pts - o, d)
    assert np.all(np.abs(t_got[hit] - t_ref[hit]) <= dt)
    np.testing.assert_allclose(pts[hit, 2], dem.height_at(pts[hit, 0], pts[hit, 1]), atol=1e-8)


def _rotation_of(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion (x, y, z, w), written out."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_quaternion_by_hand():
    assert quaternion_xyzw(np.eye(3)) == pytest.approx((0.0, 0.0, 0.0, 1.0))
    s = math.sqrt(0.5)  # 90 deg about z: (0, 0, sin 45, cos 45)
    assert quaternion_xyzw(rotation_z(math.pi / 2)) == pytest.approx((0.0, 0.0, s, s))
    # 180 deg about x: trace -1, the branch that divides by the x term
    assert quaternion_xyzw(np.diag([1.0, -1.0, -1.0])) == pytest.approx((1.0, 0.0, 0.0, 0.0))
    assert quaternion_xyzw(np.diag([-1.0, 1.0, -1.0])) == pytest.approx((0.0, 1.0, 0.0, 0.0))
    assert quaternion_xyzw(np.diag([-1.0, -1.0, 1.0])) == pytest.approx((0.0, 0.0, 1.0, 0.0))


def test_quaternion_round_trips_random_rotations():
    rng = np.random.default_rng(RNG_SEED)
    for heading, yaw, pitch in _random_poses(rng, 200):
        R = camera_rotation(rotation_z(heading) @ rotation_y(0.3 * pitch), yaw, pitch)
        q = np.array(quaternion_xyzw(R))
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert q[3] >= 0.0
        np.testing.assert_allclose(_rotation_of(q), R, atol=1e-12)
