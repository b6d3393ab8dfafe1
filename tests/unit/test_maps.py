"""Unit tests for services.map_server.maps (Phi_c, Phi_f, MapState; paper Sec. IV-B, IV-C)."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from common.geometry import DEM, PinholeIntrinsics, camera_rotation, rotation_z
from services.map_server.maps import (
    FINE_CELL_AREA_RAD2,
    FINE_PITCH,
    FINE_SHAPE,
    FINE_YAW,
    RECORD_VERSION,
    Answer,
    AnswerWindow,
    CoarseMap,
    DetectionRecord,
    FineSweep,
    ImagedRecord,
    MapConfig,
    MapState,
    MapUpdateError,
    PitchBand,
    PriorRecord,
    apply_fine_detection,
    build_fine_map,
    ground_area_per_sr,
    imaged_cells,
    journal_record,
    pitch_weights,
)

PRIOR = [(20.0, 40.0, 60.0, 80.0), (60.0, 80.0, 20.0, 40.0)]
#: The paper's Phi_f (Sec. IV-C, as deploy/paper.toml sets it; the defaults are mission.toml's):
#: Phi_c sampled at each ray's hit out to 30 m, x500 for -30..0 deg and x2000 for -50..-30 deg.
PAPER_FINE = MapConfig(
    fine_projection="point",
    fine_max_range_m=30.0,
    pitch_bands=(
        PitchBand(lo_deg=-30.0, hi_deg=0.0, factor=500.0),
        PitchBand(lo_deg=-50.0, hi_deg=-30.0, factor=2000.0),
    ),
)


def _integral(phi: np.ndarray) -> float:
    return float(phi.sum())  # 1 m^2 cells


def _fine_integral(phi_f: np.ndarray) -> float:
    return float(phi_f.sum() * FINE_CELL_AREA_RAD2)


# ---- Phi_c ----------------------------------------------------------------------------------


def test_coarse_starts_uniform_and_normalised():
    m = CoarseMap()
    assert m.phi_c.shape == (100, 100)
    assert _integral(m.phi_c) == pytest.approx(1.0)
    assert np.ptp(m.phi_c) == 0.0


def test_prior_scales_regions_by_50():
    m = CoarseMap()
    m.apply_prior(PRIOR)
    assert _integral(m.phi_c) == pytest.approx(1.0)
    inside, outside = m.phi_c[25, 65], m.phi_c[50, 50]
    assert inside / outside == pytest.approx(50.0)
    assert m.phi_c[70, 30] / outside == pytest.approx(50.0)
    # Exactly the cells with centres in [20, 40) x [60, 80): 20 x 20 of them per region.
    assert np.sum(np.isclose(m.phi_c, inside)) == 2 * 400
    assert m.phi_c[19, 65] == pytest.approx(outside) and m.phi_c[40, 65] == pytest.approx(outside)


def test_detection_bump_clip_and_normalisation():
    m = CoarseMap()
    before = m.phi_c.copy()
    assert m.apply_detection(50.5, 50.5, "igneous")  # centre of cell (50, 50)
    assert _integral(m.phi_c) == pytest.approx(1.0)
    assert np.all(m.phi_c > 0)
    ratio = m.phi_c / before
    far = ratio[5, 5]
    assert ratio[50, 50] / far == pytest.approx(10.0)  # x10 at the centre (paper Sec. IV-C)
    assert ratio[50, 50] == ratio.max()
    # Gaussian falloff: sigma = 2 m -> at 2 m the excess is exp(-1/2) of the peak's.
    assert (ratio[52, 50] / far - 1) / 9 == pytest.approx(math.exp(-0.5))
    # Same rock seen again nearby: recorded, not applied, map unchanged.
    snap = m.phi_c.copy()
    assert not m.apply_detection(52.0, 51.0, "sedimentary")
    np.testing.assert_array_equal(m.phi_c, snap)
    assert [d.applied for d in m.detections] == [True, False]
    # A clipped sighting does not extend the clip zone: 5 m from the first is applied.
    assert m.apply_detection(55.5, 50.5, "igneous")
    assert len(m.detections) == 3


def test_clip_radius_zero_disables_clip():
    m = CoarseMap(MapConfig(clip_radius_m=0.0))
    assert m.apply_detection(10.0, 10.0, "igneous")
    assert m.apply_detection(10.0, 10.0, "igneous")


def test_phi_c_stays_positive_after_many_updates():
    rng = np.random.default_rng(1)
    m = CoarseMap()
    m.apply_prior(PRIOR)
    for x, y in rng.uniform(0, 100, (300, 2)):
        m.apply_detection(x, y, "igneous")
    assert np.all(m.phi_c > 0) and np.all(np.isfinite(m.phi_c))
    assert _integral(m.phi_c) == pytest.approx(1.0)
    assert sum(d.applied for d in m.detections) < 300


@pytest.mark.parametrize(
    ("x", "y", "label"),
    [
        (math.nan, 10.0, "igneous"),
        (10.0, math.inf, "igneous"),
        (-0.1, 10.0, "igneous"),
        (10.0, 100.5, "igneous"),
        (10.0, 10.0, "background"),
        (10.0, 10.0, "basalt"),
    ],
)
def test_bad_detection_raises_and_changes_nothing(x, y, label):
    st = MapState()
    st.apply(PriorRecord(regions=tuple(PRIOR)))
    snap = st.snapshot()
    with pytest.raises(ValueError):
        st.apply({"kind": "detection", "x": x, "y": y, "label": label})
    with pytest.raises(MapUpdateError):
        st.coarse.apply_detection(x, y, label)
    assert st.snapshot() == snap


@pytest.mark.parametrize(
    "regions",
    [
        [(20.0, 10.0, 0.0, 10.0)],  # x_min > x_max
        [(0.0, 10.0, 0.0, math.nan)],
        [(90.0, 110.0, 0.0, 10.0)],  # outside the square
        [(10.2, 10.4, 10.2, 10.4)],  # no cell centre inside
        [(0.0, 10.0, 0.0, 10.0), (0.0, 10.0)],  # malformed second region: first not applied
    ],
)
def test_bad_prior_raises_and_changes_nothing(regions):
    m = CoarseMap()
    before = m.phi_c.copy()
    with pytest.raises(MapUpdateError):
        m.apply_prior(regions)
    np.testing.assert_array_equal(m.phi_c, before)
    st = MapState()
    with pytest.raises(ValueError):
        st.apply({"kind": "prior", "regions": regions})
    assert st.version == 0


# ---- MapState ---------------------------------------------------------------------------------


def _footprint(pitch_deg: float, cfg: MapConfig, yaw_deg: float = 0.0, h: float = 1.05):
    """Imaged cells of a 128 x 128, 45 deg camera at (50, 50, h) over flat ground."""
    intr = PinholeIntrinsics.from_fov(128, 128, 45.0)
    R = camera_rotation(rotation_z(0.0), math.radians(yaw_deg), math.radians(pitch_deg))
    return imaged_cells(DEM.flat(), np.array([50.0, 50.0, h]), R, intr, cfg)


def test_imaged_cells_are_the_ground_in_view_within_range():
    cfg = MapConfig(miss_range_m=5.0)
    cells = np.array(_footprint(-30.0, cfg))
    centres = (cells + 0.5) - 50.0  # cell centres relative to the camera [m]
    # ahead (+x), within range (a cell's centre at most half a diagonal beyond it)
    assert np.all(centres[:, 0] > 0.0)
    assert np.all(np.hypot(centres[:, 0], centres[:, 1]) < 5.0 + 0.75)
    # the optical axis lands at h / tan(30 deg) = 1.8 m ahead: that cell is in
    assert (51, 50) in set(map(tuple, cells))
    # 45 deg field of view: at 4 m ahead the frame is about +-1.7 m wide
    assert centres[:, 1].min() < -1.0 and centres[:, 1].max() > 1.0
    # the horizon view sees from 2.5 m (the image's lower edge) to the range limit
    level = np.array(_footprint(0.0, cfg))
    near = np.min(level[:, 0] + 0.5 - 50.0)
    assert 1.5 < near < 3.5
    # looking up sees no ground; a longer range sees more of it
    assert _footprint(40.0, cfg) == ()
    assert len(_footprint(0.0, MapConfig(miss_range_m=8.0))) > len(level)
    # turning the mast turns the footprint
    left = np.array(_footprint(-30.0, cfg, yaw_deg=90.0))
    assert np.all(left[:, 1] + 0.5 - 50.0 > 0.0)


def test_imaged_ground_loses_information_to_the_rest():
    cfg = MapConfig(miss_factor=0.5)
    m = CoarseMap(cfg)
    m.apply_prior(PRIOR)
    before = m.phi_c.copy()
    cells = [(30, 70), (31, 70), (5, 5)]
    assert m.apply_imaged(cells)
    ix, iy = np.array(cells).T
    # the seen cells lost half their share; the rest gained uniformly (renormalisation)
    ratio = m.phi_c / before
    assert np.allclose(ratio[ix, iy], 0.5 * ratio[50, 50])
    mask = np.ones_like(before, dtype=bool)
    mask[ix, iy] = False
    assert np.allclose(ratio[mask], ratio[50, 50]) and ratio[50, 50] > 1.0
    assert _integral(m.phi_c) == pytest.approx(1.0)
    # seen again and again: it stops at the floor, never reaches zero, never rises
    for _ in range(60):
        m.apply_imaged(cells)
    floor = cfg.miss_floor_ratio / cfg.size_m**2  # 5 % of the uniform density
    assert np.all(m.phi_c > 0.0)
    assert m.phi_c[5, 5] == pytest.approx(floor, rel=0.01)
    # a new rock in the seen ground raises it again (the detection comes after the image)
    assert m.apply_detection(30.5, 70.5, "igneous")
    assert m.phi_c[30, 70] > m.phi_c[50, 50]


def test_imaged_update_off_out_of_grid_and_replay():
    off = CoarseMap(MapConfig(miss_factor=1.0))  # the paper's Phi_c
    before = off.phi_c.copy()
    assert not off.apply_imaged([(1, 2)]) and np.array_equal(off.phi_c, before)
    on = CoarseMap(MapConfig(miss_factor=0.3))
    before = on.phi_c.copy()
    for bad in ([(100, 2)], [(-1, 0)]):
        with pytest.raises(MapUpdateError, match="outside"):
            on.apply_imaged(bad)
        assert np.array_equal(on.phi_c, before)
    assert not on.apply_imaged([])
    # journaled as an ImagedRecord: replay is bit-identical and bumps the version
    cfg = MapConfig(miss_factor=0.3)
    records = [
        PriorRecord(regions=PRIOR).model_dump(),
        ImagedRecord(cells=((20, 60), (21, 60))).model_dump(),
        DetectionRecord(x=20.5, y=60.5, label="igneous").model_dump(),
        ImagedRecord(cells=((20, 60),)).model_dump(),
    ]
    a = MapState.from_records(records, cfg)
    b = MapState.from_records(msgpack.unpackb(msgpack.packb(records)), cfg)
    assert a.version == b.version == 4 and np.array_equal(a.phi_c, b.phi_c)
    with pytest.raises(MapUpdateError):
        a.validate({"kind": "imaged", "cells": [[100, 0]]})


def test_journal_records_carry_their_answer_and_every_version_replays():
    """v3 records keep the request id and answer (a retry after a restart gets that answer);
    v1 (the update alone) and v2 (with the mission) records replay as before."""
    cfg = MapConfig(miss_factor=0.3)
    imaged = ImagedRecord(cells=((20, 60), (21, 60)))
    v3 = journal_record(imaged, "m1", "m1:4:2", Answer(version=2, applied=True, detail="img-9"))
    assert v3["v"] == RECORD_VERSION == 3 and v3["request"] == "m1:4:2"
    v1 = PriorRecord(regions=PRIOR).model_dump()
    v2 = {"v": 2, "mission": "m1", **DetectionRecord(x=20.5, y=60.5, label="igneous").model_dump()}
    unanswered = journal_record(ImagedRecord(cells=((20, 60),)), "m1")  # no request id
    records = msgpack.unpackb(msgpack.packb([v1, v3, v2, unanswered]))
    state = MapState.from_records(records, cfg)
    plain = MapState.from_records(
        [v1, imaged.model_dump(), v2, ImagedRecord(cells=((20, 60),)).model_dump()], cfg
    )
    assert state.version == plain.version == 4 and np.array_equal(state.phi_c, plain.phi_c)
    window = AnswerWindow.from_records(records, keep=8)
    assert len(window) == 1 and window.get(None) is None and window.get("other") is None
    assert window.get("m1:4:2") == Answer(version=2, applied=True, detail="img-9")


def test_answer_window_keeps_the_latest_and_skips_malformed_answers():
    records = [
        {"request": f"r{k}", "answer": {"version": k, "applied": True, "detail": ""}}
        for k in range(5)
    ]
    records.append({"request": "bad", "answer": {"version": -1, "applied": True, "detail": ""}})
    window = AnswerWindow.from_records(records, keep=3)
    assert [window.get(f"r{k}") is not None for k in range(5)] == [False, False, True, True, True]
    assert window.get("bad") is None
    window.put("r2", Answer(version=9, applied=False, detail="again"))  # refreshed, kept
    window.put("r5", Answer(version=5, applied=True, detail=""))
    assert window.get("r3") is None and window.get("r2").version == 9  # type: ignore[union-attr]
    off = AnswerWindow(0)
    off.put("r1", Answer(version=1, applied=True, detail=""))
    assert len(off) == 0


def test_map_state_version_counts_applied_updates_and_snapshot_round_trips():
    st = MapState()
    assert st.apply(PriorRecord(regions=tuple(PRIOR)))
    assert st.apply(DetectionRecord(x=30.0, y=70.0, label="igneous", stamp_s=1.5))
    assert not st.apply({"kind": "detection", "x": 31.0, "y": 70.0, "label": "igneous"})
    assert st.version == 2 and len(st.detections) == 2
    with pytest.raises(MapUpdateError):
        st.apply({"kind": "teleport"})
    snap = msgpack.unpackb(msgpack.packb(st.snapshot(), use_bin_type=True), raw=False)
    st2 = MapState.restore(snap)
    assert st2.version == 2 and st2.detections == st.detections
    np.testing.assert_array_equal(st2.phi_c, st.phi_c)
    assert st2.config == st.config
    # The restored state continues identically.
    u = DetectionRecord(x=80.0, y=10.0, label="sedimentary")
    st.apply(u)
    st2.apply(u)
    np.testing.assert_array_equal(st2.phi_c, st.phi_c)
    with pytest.raises(MapUpdateError):
        MapState.restore({"version": 1})


def test_validate_does_not_mutate():
    st = MapState()
    u = st.validate({"kind": "detection", "x": 1.0, "y": 2.0, "label": "igneous"})
    assert isinstance(u, DetectionRecord) and st.version == 0 and not st.detections
    with pytest.raises(MapUpdateError):
        st.validate({"kind": "detection", "x": 1.0, "y": 200.0, "label": "igneous"})


# ---- Phi_f ------------------------------------------------------------------------------------


def _hilly_dem(n: int = 101) -> DEM:
    g = np.linspace(0.0, 100.0, n)
    X, Y = np.meshgrid(g, g, indexing="ij")
    h = 4.0 * np.exp(-((X - 70) ** 2 + (Y - 50) ** 2) / 150.0) + 0.2 * np.sin(X / 3) * np.cos(Y / 4)
    return DEM(h, 100.0)


def test_pitch_weights_follow_paper_bands():
    w = pitch_weights(PAPER_FINE)
    deg = np.degrees(FINE_PITCH)
    assert np.all(w[(deg > -30) & (deg < 0)] == 500.0)
    assert np.all(w[(deg > -50) & (deg < -30)] == 2000.0)
    assert np.all(w[(deg < -50) | (deg > 0)] == 1.0)


def test_fine_map_flat_terrain_zero_free_and_below_horizon_brighter():
    dem = DEM.flat(100.0, 101, 0.0)
    st = MapState()
    st.apply(PriorRecord(regions=tuple(PRIOR)))
    phi_f = build_fine_map(st.phi_c, dem, [50.0, 50.0, 1.5], 0.3, PAPER_FINE)
    assert phi_f.shape == FINE_SHAPE
    assert np.all(phi_f > 0) and np.all(np.isfinite(phi_f))
    assert _fine_integral(phi_f) == pytest.approx(1.0)
    deg = np.degrees(FINE_PITCH)
    # Ground within fine_max_range_m = 30 m of a 1.5 m camera: pitch below about -2.9 deg.
    above, below = phi_f[:, deg > 0], phi_f[:, (deg > -50) & (deg < -3)]
    assert above.max() < below.min()
    assert np.all(phi_f[:, (deg > -2) & (deg < 0)] == above.max())  # beyond range: floor
    # Ground at pitch -40 deg is seen 1.5 m / tan(40 deg) away; x2000 vs x500 at -20 deg when
    # Phi_c is the same at both hits (uniform around the rover).
    j40, j20 = np.searchsorted(deg, -40.0), np.searchsorted(deg, -20.0)
    assert phi_f[135, j40] / phi_f[135, j20] == pytest.approx(4.0)


def test_fine_map_reads_phi_c_where_the_ray_lands():
    dem = DEM.flat(100.0, 101, 0.0)
    st = MapState()
    st.apply(DetectionRecord(x=54.0, y=50.0, label="igneous"))
    cam = np.array([50.0, 50.0, 1.5])
    phi_f = build_fine_map(st.phi_c, dem, cam, 0.0, PAPER_FINE)
    jp = int(np.searchsorted(np.degrees(FINE_PITCH), -20.0)) - 1  # centre -20.5 deg
    i0 = int(np.searchsorted(np.degrees(FINE_YAW), 0.0))  # centre 0.5 deg
    i90 = int(np.searchsorted(np.degrees(FINE_YAW), 90.0))

    def ground(i: int) -> tuple[float, float]:  # analytic hit of cell (i, jp) on z = 0
        y, p = FINE_YAW[i], FINE_PITCH[jp]
        r = 1.5 / math.tan(-p)
        return cam[0] + r * math.cos(y), cam[1] + r * math.sin(y)

    # Same pitch band, so the ratio is that of Phi_c at the two hit cells.
    expect = st.coarse.value_at(*ground(i0)) / st.coarse.value_at(*ground(i90))
    assert phi_f[i0, jp] / phi_f[i90, jp] == pytest.approx(expect)
    assert phi_f[i0, jp] == phi_f[:, jp].max()
    # Rotating the body by +90 deg moves the bright spot to yaw -90 deg (world directions are
    # the same; the normalisation differs since the +-135 deg window sees other ground).
    phi_f2 = build_fine_map(st.phi_c, dem, [50.0, 50.0, 1.5], math.pi / 2, PAPER_FINE)
    im90 = int(np.searchsorted(np.degrees(FINE_YAW), -90.0))
    assert phi_f2[im90, jp] / phi_f2[i0, jp] == pytest.approx(expect)
    # A rotation matrix for the body gives the same map as the heading.
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(
        build_fine_map(st.phi_c, dem, [50.0, 50.0, 1.5], R, PAPER_FINE),
        build_fine_map(st.phi_c, dem, [50.0, 50.0, 1.5], 0.4, PAPER_FINE),
    )


def test_ground_area_per_sr_flat_and_sloped_terrain():
    """dA_xy/dOmega = R^2 n_z / |d . n|: h^2 / sin^3(-pitch) on flat ground."""
    cam = np.array([50.0, 50.0, 1.05])
    pitch = np.radians([-80.0, -40.0, -12.0])
    d = np.stack([np.cos(pitch), np.zeros(3), np.sin(pitch)], -1)
    flat = DEM.flat(100.0, 101, 0.0)
    pts = cam + d * (1.05 / -np.sin(pitch))[:, None]
    np.testing.assert_allclose(
        ground_area_per_sr(flat, cam, pts, d), 1.05**2 / np.sin(-pitch) ** 3, rtol=1e-9
    )
    # A plane z = 0.2 (x - 50) rising away from the camera: the surface meets the ray more
    # squarely, so a steradian covers less horizontal ground than on the flat.
    g = np.linspace(0.0, 100.0, 101)
    X, _ = np.meshgrid(g, g, indexing="ij")
    ramp = DEM(0.2 * (X - 50.0), 100.0)
    dirs = d[1:2]
    r = ramp.ray_intersect(cam[None, :], dirs, 30.0)[0]
    n = np.array([-0.2, 0.0, 1.0]) / math.hypot(0.2, 1.0)
    expect = np.sum((r - cam) ** 2) * n[2] / abs(dirs[0] @ n)
    assert ground_area_per_sr(ramp, cam, r, dirs)[0] == pytest.approx(expect, rel=1e-6)
    assert expect < ground_area_per_sr(flat, cam, pts[1:2], dirs)[0]


def test_area_projection_weights_far_ground_by_its_area():
    dem = DEM.flat(100.0, 101, 0.0)
    phi_c = np.ones((100, 100))
    cam = [50.0, 50.0, 1.05]
    cfg = MapConfig(fine_projection="area", fine_max_range_m=5.0, pitch_bands=())
    phi_f = build_fine_map(phi_c, dem, cam, 0.0, cfg)
    deg = np.degrees(FINE_PITCH)
    j40, j15 = np.searchsorted(deg, -40.0), np.searchsorted(deg, -15.0)
    ratio = (np.sin(-FINE_PITCH[j40]) / np.sin(-FINE_PITCH[j15])) ** 3
    assert phi_f[135, j15] / phi_f[135, j40] == pytest.approx(ratio, rel=1e-6)
    # Beyond 5 m (pitch above about -11.9 deg) the ray counts as a miss: the floor.
    floor = phi_f[135, np.searchsorted(deg, 30.0)]
    assert phi_f[135, np.searchsorted(deg, -10.0)] == floor
    assert phi_f[135, j15] > 100 * floor
    # 'point' (the paper) ignores the area: uniform Phi_c gives the same value at both pitches.
    point = MapConfig(fine_projection="point", fine_max_range_m=30.0, pitch_bands=())
    plain = build_fine_map(phi_c, dem, cam, 0.0, point)
    assert plain[135, j15] == pytest.approx(plain[135, j40])


def test_fine_map_hilly_terrain_and_edge_of_map():
    dem = _hilly_dem()
    st = MapState()
    for cam in ([50.0, 50.0], [1.0, 1.0], [70.0, 50.0]):
        pos = [*cam, float(dem.height_at(*cam)) + 1.5]
        phi_f = build_fine_map(st.phi_c, dem, pos, 1.0)
        assert np.all(phi_f > 0)
        assert _fine_integral(phi_f) == pytest.approx(1.0)
    with pytest.raises(MapUpdateError):
        build_fine_map(st.phi_c, dem, [np.nan, 1.0, 1.0], 0.0)
    with pytest.raises(MapUpdateError):
        build_fine_map(np.zeros((100, 100)), dem, [50.0, 50.0, 2.0], 0.0)


def test_fine_detection_raises_neighbourhood_and_clips():
    dem = DEM.flat(100.0, 101, 0.0)
    sweep = FineSweep.build(MapState().phi_c, dem, [50.0, 50.0, 1.5], 0.0)
    before = sweep.phi_f.copy()
    yaw, pitch = math.radians(10.2), math.radians(-25.3)
    assert sweep.apply_detection(yaw, pitch)
    assert _fine_integral(sweep.phi_f) == pytest.approx(1.0)
    ratio = sweep.phi_f / before
    i, j = 135 + 10, 90 - 26  # cell containing (10.2, -25.3) deg
    assert ratio[i, j] / ratio[0, 0] == pytest.approx(500.0)
    assert ratio[i + 2, j] / ratio[0, 0] == pytest.approx(500.0)  # within 3 deg
    assert ratio[i + 5, j] == pytest.approx(ratio[0, 0])  # outside
    # Same place again in this sweep: clipped, Phi_f frozen.
    snap = sweep.phi_f.copy()
    assert not sweep.apply_detection(math.radians(12.0), math.radians(-24.0))
    np.testing.assert_array_equal(sweep.phi_f, snap)
    assert [s[2] for s in sweep.sightings] == [True, False]
    # A known rock (Phi_c clipped it) far from this sweep's sightings: Phi_f frozen too,
    # unless fine_clip_known_rocks is off.
    far = math.radians(-80.0), math.radians(-20.0)
    assert not sweep.apply_detection(*far, known_rock=True)
    np.testing.assert_array_equal(sweep.phi_f, snap)
    assert sweep.sightings[-1][2] is False
    loose = FineSweep(before, MapConfig(fine_clip_known_rocks=False))
    assert loose.apply_detection(*far, known_rock=True)
    with pytest.raises(MapUpdateError):
        sweep.apply_detection(math.radians(140.0), 0.0, known_rock=True)
    # The pure function does not modify its input.
    out, applied = apply_fine_detection(snap, -1.0, -0.2)
    assert applied and not np.shares_memory(out, snap)
    np.testing.assert_array_equal(sweep.phi_f, snap)


@pytest.mark.parametrize(
    ("yaw_deg", "pitch_deg"),
    [(math.nan, -10.0), (136.0, -10.0), (-140.0, -10.0), (0.0, 91.0), (0.0, math.inf)],
)
def test_fine_detection_out_of_range_raises(yaw_deg, pitch_deg):
    sweep = FineSweep(np.ones(FINE_SHAPE))
    snap = sweep.phi_f.copy()
    with pytest.raises(MapUpdateError):
        sweep.apply_detection(math.radians(yaw_deg), math.radians(pitch_deg))
    np.testing.assert_array_equal(sweep.phi_f, snap)
    assert not sweep.sightings


def test_fine_detection_at_grid_corner():
    sweep = FineSweep(np.ones(FINE_SHAPE))
    assert sweep.apply_detection(math.radians(135.0), math.radians(90.0))
    assert sweep.phi_f[-1, -1] == sweep.phi_f.max()


def test_detection_bearing_beyond_the_grid_raises_the_edge_cells() -> None:
    from services.map_server.service import fine_cell_bearing

    yaw, pitch = fine_cell_bearing(math.radians(140.0), math.radians(-95.0))
    assert math.degrees(yaw) == pytest.approx(134.5) and math.degrees(pitch) == pytest.approx(-89.5)
    assert fine_cell_bearing(0.1, -0.2) == (0.1, -0.2)
