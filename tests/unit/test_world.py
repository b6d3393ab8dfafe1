"""World generation, textures, rover URDF and the labelling rule (no physics stepping)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_bridge import textures
from sim_bridge.labels import MIN_VISIBLE_PIXELS, label_from_segmentation, visible_pixels
from sim_bridge.world import World, WorldConfig, convex_hull

SEEDS = (0, 1, 7)


@pytest.fixture(scope="module")
def worlds() -> dict[int, World]:
    return {s: World.generate(WorldConfig(seed=s)) for s in SEEDS}


def test_same_seed_same_world(worlds):
    again = World.generate(WorldConfig(seed=1))
    assert again.to_json() == worlds[1].to_json()
    assert np.array_equal(again.heights, worlds[1].heights)
    for r in again.rocks:
        m0, m1 = again.rock_mesh(r.id), worlds[1].rock_mesh(r.id)
        assert np.array_equal(m0.vertices, m1.vertices)
        assert np.array_equal(m0.faces, m1.faces)


def test_different_seed_different_world(worlds):
    assert worlds[0].to_json() != worlds[1].to_json()
    assert not np.allclose(worlds[0].heights, worlds[1].heights)


def test_to_json_content(worlds):
    w = worlds[0]
    d = json.loads(w.to_json())
    assert d["terrain"]["size_m"] == 100.0
    assert d["terrain"]["samples"] == w.config.terrain_samples
    assert d["terrain"]["resolution_m"] == pytest.approx(100.0 / (w.config.terrain_samples - 1))
    assert len(d["rocks"]) == 21
    assert {"x", "y", "type", "size_m"} <= set(d["rocks"][0])
    assert [r["name"] for r in d["regions"]] == ["region_a", "region_b"]


@pytest.mark.parametrize("seed", SEEDS)
def test_terrain_non_uniform_and_drivable(worlds, seed):
    w = worlds[seed]
    h = w.heights
    assert h.shape == (w.config.terrain_samples,) * 2
    assert np.ptp(h) > 1.0  # hills, not a plane
    gx, gy = np.gradient(h, w.resolution_m)
    max_slope = math.degrees(math.atan(float(np.hypot(gx, gy).max())))
    assert max_slope <= w.config.max_slope_deg + 1e-6


@pytest.mark.parametrize("seed", SEEDS)
def test_rocks_inside_square_apart_and_clear_of_start(worlds, seed):
    w = worlds[seed]
    cfg = w.config
    assert len(w.rocks) == cfg.n_rocks
    assert [r.id for r in w.rocks] == list(range(cfg.n_rocks))
    kinds = [r.kind for r in w.rocks]
    assert kinds.count("igneous") == math.floor(cfg.n_rocks * cfg.igneous_share + 0.5)
    assert set(kinds) == {"igneous", "sedimentary"}
    sizes = np.array([r.size_m for r in w.rocks])
    lo, hi = cfg.rock_size_m
    assert np.all((sizes >= lo - 1e-9) & (sizes <= hi + 1e-9))
    assert len(set(r.texture_seed for r in w.rocks)) == len(w.rocks)
    for r in w.rocks:
        assert cfg.rock_margin_m <= r.x <= cfg.size_m - cfg.rock_margin_m
        assert cfg.rock_margin_m <= r.y <= cfg.size_m - cfg.rock_margin_m
        d_start = math.hypot(r.x - w.start_pose.x, r.y - w.start_pose.y)
        assert d_start >= cfg.start_clearance_m + r.size_m / 2 - 1e-9
    for a in w.rocks:
        for b in w.rocks:
            if a.id < b.id:
                gap = math.hypot(a.x - b.x, a.y - b.y) - (a.size_m + b.size_m) / 2
                assert gap >= cfg.rock_gap_m - 1e-9, (a.id, b.id)
    # roi_share of the rocks lie in the regions of interest (more may by chance).
    n_roi = sum(any(g.contains(r.x, r.y) for g in w.regions) for r in w.rocks)
    assert n_roi >= math.floor(cfg.n_rocks * cfg.roi_share + 0.5)


@pytest.mark.parametrize("seed", SEEDS)
def test_rocks_rest_on_terrain(worlds, seed):
    w = worlds[seed]
    dem = w.dem()
    for r in w.rocks:
        v = w.rock_mesh(r.id).vertices + np.array([r.x, r.y, r.z])
        gap = v[:, 2] - dem.height_at(v[:, 0], v[:, 1])
        assert gap.min() <= 0.0  # touching / embedded, not floating
        assert gap.max() >= 0.5 * r.height_m  # most of the rock sticks out
        assert r.z > dem.height_at(r.x, r.y)  # centre above ground
        assert 0.3 * r.size_m <= r.height_m <= r.size_m


def test_regions_are_two_disjoint_squares_inside(worlds):
    for w in worlds.values():
        a, b = w.regions
        for g in (a, b):
            assert 0 <= g.x_min < g.x_max <= w.size_m and 0 <= g.y_min < g.y_max <= w.size_m
        disjoint = a.x_max < b.x_min or b.x_max < a.x_min or a.y_max < b.y_min or b.y_max < a.y_min
        assert disjoint


def test_config_rejects_bad_ranges():
    with pytest.raises(ValueError):
        WorldConfig(rock_size_m=(1.0, 0.5))
    with pytest.raises(ValueError):
        WorldConfig(start_x_m=150.0)
    with pytest.raises(ValueError):
        WorldConfig(unknown_field=1)


def test_convex_hull_is_closed_convex_and_outward():
    rng = np.random.default_rng(3)
    for _ in range(10):
        pts = rng.normal(size=(40, 3)) * [1.0, 0.7, 0.4]
        faces = convex_hull(pts)
        used = np.unique(faces)
        n_edges = len(faces) * 3 // 2
        assert len(used) - n_edges + len(faces) == 2  # Euler: closed genus-0 surface
        tri = pts[faces]
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        offsets = np.einsum("ij,ij->i", normals, tri[:, 0])
        # Every point is on or behind every face plane; the centroid strictly behind.
        assert np.all(pts @ normals.T - offsets <= 1e-9)
        assert np.all(pts.mean(0) @ normals.T - offsets < 0)


def test_textures_deterministic_and_classes_look_different():
    assert np.array_equal(textures.igneous_texture(5), textures.igneous_texture(5))
    assert not np.array_equal(textures.igneous_texture(5), textures.igneous_texture(6))
    reg = textures.regolith_texture(1, size=256)
    # Tileable: the wrap-around step is no larger than a typical neighbour step.
    wrap = np.abs(reg[0].astype(int) - reg[-1].astype(int)).mean()
    step = np.abs(np.diff(reg.astype(int), axis=0)).mean()
    assert wrap < 3 * step
    ign = [textures.igneous_texture(s, 128).mean() for s in range(8)]
    sed = [textures.sedimentary_texture(s, 128).mean() for s in range(8)]
    assert max(ign) < min(sed)  # igneous dark, sedimentary light
    # Sedimentary layering: rows (v) vary much more than columns (u).
    sed_img = textures.sedimentary_texture(3, 128).astype(float).mean(-1)
    assert sed_img.mean(1).std() > 2 * sed_img.mean(0).std()


def test_label_rule():
    kinds = {0: "igneous", 1: "sedimentary", 2: "igneous"}
    seg = np.full((128, 128), -1, dtype=np.int32)
    assert label_from_segmentation(seg, kinds) == ("background", None, 0)
    flat = seg.reshape(-1)  # a view
    flat[: MIN_VISIBLE_PIXELS - 1] = 0  # one pixel short of the threshold
    assert label_from_segmentation(seg, kinds) == ("background", None, 0)
    flat[1000:1400] = 1  # 400 px sedimentary
    flat[5000 : 5000 + MIN_VISIBLE_PIXELS] = 2  # exactly at the threshold
    assert visible_pixels(seg) == {0: MIN_VISIBLE_PIXELS - 1, 1: 400, 2: MIN_VISIBLE_PIXELS}
    assert label_from_segmentation(seg, kinds) == ("sedimentary", 1, 400)
    flat[1000:1400] = -1
    assert label_from_segmentation(seg, kinds) == ("igneous", 2, MIN_VISIBLE_PIXELS)
    flat[0] = 9
    with pytest.raises(ValueError, match="without a kind"):
        label_from_segmentation(seg, kinds)
