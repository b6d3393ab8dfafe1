"""Information maps of BL-ETO: coarse Phi_c over the ground, fine Phi_f over camera angles.

Paper: "Bi-Level Image-Guided Ergodic Exploration with Applications to Planetary Rovers",
Sec. III-C (bi-level split, "freeze" of the camera's map during a sweep) and Sec. IV-C (Phi_f:
270x180 yaw-pitch grid, visibility prior x500 / x2000 in pitch bands, detections x500). Phi_c
itself (Sec. III-B, IV-B: its grid, density and updates) is `common.coarse_map`, shared with
the evaluator; here are the map server's records, journal and state around it, and Phi_f.

Grids follow docs/conventions.md: ``phi_f[i, j]`` covers yaw in [-135 + i, -134 + i) deg and
pitch in [-90 + j, -89 + j) deg; it is a density [1/rad^2] over (yaw, pitch) (chosen here, the
paper only asks for integral 1): sum(phi_f) * (pi/180)^2 = 1, strictly positive everywhere.

Pure logic: no bus, no asyncio. Errors are :class:`MapUpdateError` (a ``ValueError``); an
update that raises leaves every map unchanged.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator, model_validator

from common.coarse_map import (  # Phi_c, shared with the evaluator
    CoarseConfig,
    CoarseMap,
    Detection,
    MapUpdateError,
    Region,
    checked_phi_c,
    sample_grid,
)
from common.coverage import Grid, View
from common.geometry import DEM, PinholeIntrinsics, pixel_rays, rotation_z
from common.mast import (  # the fine map's grid (conventions.md "Grids"), re-exported here
    FINE_CELL_AREA_RAD2,
    FINE_PITCH,
    FINE_SHAPE,
    FINE_YAW,
    PITCH_MAX_DEG,
    PITCH_MIN_DEG,
    YAW_MAX_DEG,
    YAW_MIN_DEG,
)
from common.requests import ReplyCache
from common.workspace import WorkspaceMismatch

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


class PitchBand(BaseModel):
    """Visibility prior of Phi_f: cells whose centre pitch lies in (lo_deg, hi_deg) get x factor."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    lo_deg: float = Field(description="Lower pitch bound, exclusive [deg]")
    hi_deg: float = Field(description="Upper pitch bound, exclusive [deg]")
    factor: float = Field(gt=0.0, description="Multiplier for cells in the band [-]")

    @model_validator(mode="after")
    def _ordered(self) -> PitchBand:
        if not self.lo_deg < self.hi_deg:
            raise ValueError(f"pitch band needs lo_deg < hi_deg, got {self.lo_deg}, {self.hi_deg}")
        return self


class MapConfig(CoarseConfig):
    """Parameters of Phi_c and Phi_f (paper Sec. IV-B, IV-C).

    The defaults are what the default mission runs (deploy/mission.toml's ``[map_server.maps]``;
    tests/unit/test_config_defaults.py holds them equal): Phi_f by this camera's geometry
    (``fine_projection = "area"``, out to 5 m, no pitch bands) and imaged ground lowered
    (``miss_factor = 0.5``). The paper's values where they differ are deploy/paper.toml's.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    fine_detection_scale: float = Field(
        500.0, ge=1.0, description="Phi_f multiplier around a fine detection [-] (paper: 500)"
    )
    fine_detection_radius_deg: float = Field(
        3.0,
        ge=0.0,
        description="Radius of the disc of Phi_f cells scaled by a fine detection [deg]",
    )
    fine_clip_radius_deg: float = Field(
        5.0,
        ge=0.0,
        description="A fine detection this close to one applied in the sweep is skipped [deg]",
    )
    fine_clip_known_rocks: bool = Field(
        True,
        description=(
            "A sighting that Phi_c clipped (within clip_radius_m of an applied detection: a "
            "known rock) does not raise Phi_f either"
        ),
    )
    pitch_bands: tuple[PitchBand, ...] = Field(
        (),
        description="Visibility prior of Phi_f by pitch band [deg, deg, -] (none; the paper's "
        "Sec. IV-C x500 for -30..0 deg and x2000 for -50..-30 deg: paper.toml)",
    )
    fine_max_range_m: float = Field(
        5.0,
        gt=0.0,
        description="Range beyond which a Phi_f ray counts as a miss [m] (the 5 m within which "
        "the paper found rocks identifiable; paper.toml: 30)",
    )
    fine_projection: Literal["point", "area"] = Field(
        "area",
        description=(
            "How Phi_c is carried into Phi_f: 'point' samples Phi_c at each ray's hit; 'area' "
            "pushes the density forward, Phi_c(hit) x horizontal ground area per steradian "
            "(the paper's Phi_f is 'point': paper.toml)"
        ),
    )
    fine_floor_ratio: float = Field(
        0.1,
        gt=0.0,
        le=1.0,
        description="Phi_f value of a ray that misses the terrain, as a fraction of min(Phi_c) [-]",
    )
    seen_cell_m: float = Field(
        0.25,
        gt=0.0,
        le=5.0,
        description="Cell side of the seen-ground layer: every image's footprint within "
        "miss_range_m, the evaluator's imaged-ground rule (common/coverage.py) [m]",
    )
    unseen_floor_share: float = Field(
        0.01,
        gt=0.0,
        lt=1.0,
        description="Phi_f 'unseen' (bl-eto+): share of the map spread evenly over every cell, "
        "so it stays positive where nothing is left to see [-]",
    )
    view_body_margin_m: float = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="The rover's body box (common/rover_body.py) grown by this much when it "
        "hides ground from the camera [m]",
    )

    @property
    def seen_grid(self) -> Grid:
        """The grid of the seen-ground layer."""
        return Grid(self.size_m, self.seen_cell_m)


def check_dem_size(size_m: float, config: MapConfig) -> None:
    """Refuse a terrain model whose side ``size_m`` [m] is not the side of Phi_c's grid: every
    ray, footprint and view would land on the wrong cells (`WorkspaceMismatch`)."""
    if not math.isclose(size_m, config.size_m, rel_tol=1e-9, abs_tol=1e-9):
        raise WorkspaceMismatch(
            f"the DEM covers {size_m:g} m but Phi_c's {config.n_cells}x{config.n_cells} grid "
            f"covers {config.size_m:g} m: the simulator's world and the map disagree on the "
            "workspace ([common.workspace] size_m)"
        )


# --------------------------------------------------------------------------------------------
# Map records: one contract from wire to journal
# --------------------------------------------------------------------------------------------
#
# A wire message (`common.messages.PriorUpdate`, `Detection`, `GroundImaged`) becomes a record
# here in one place (`prior_from_wire`, `detection_from_wire`; imaged cells are computed by the
# service): the record is what the map applies, what the journal stores (`journal_record`, with
# its format version and mission id) and what a replay reads back (`parse_update`, v1 and v2).

class PriorRecord(BaseModel):
    """Scale Phi_c inside rectangles (x_min, x_max, y_min, y_max) [m] (paper Sec. IV-B)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    kind: Literal["prior"] = "prior"
    regions: tuple[Region, ...] = Field(min_length=1, description="Rectangles [m]")
    scale: float | None = Field(None, ge=1.0, description="Multiplier [-]; None: config")
    prior_id: str | None = Field(
        None, description="names the prior: one id is applied once (None: no such guard)"
    )

    @field_validator("regions")
    @classmethod
    def _ordered(cls, v: tuple[Region, ...]) -> tuple[Region, ...]:
        for x0, x1, y0, y1 in v:
            if not (x0 < x1 and y0 < y1):
                raise ValueError(f"region needs x_min < x_max and y_min < y_max, got {v}")
        return v


class DetectionRecord(BaseModel):
    """A rock classified at world point (x, y) [m] (through gamma^-1, paper Sec. III-B)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    kind: Literal["detection"] = "detection"
    x: float = Field(description="World x of the detection [m]")
    y: float = Field(description="World y of the detection [m]")
    label: str = Field(description="Classifier label")
    stamp_s: float = Field(0.0, description="Time of the image [s]; carried, not used")


class ImagedRecord(BaseModel):
    """Phi_c cells (ix, iy) whose ground an image showed (see `imaged_cells`; empty when
    ``miss_factor`` is 1), and the flat cells of the seen-ground layer it showed
    (`common.coverage.footprint_cells` on `MapConfig.seen_grid`)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    kind: Literal["imaged"] = "imaged"
    cells: tuple[tuple[int, int], ...] = Field(description="Phi_c cell indices [-]")
    seen: tuple[int, ...] = Field((), description="seen-layer flat cell indices [-]")
    stamp_s: float = Field(0.0, description="Time of the image [s]; carried, not used")


AnyRecord = PriorRecord | DetectionRecord | ImagedRecord
MapRecord = Annotated[AnyRecord, Field(discriminator="kind")]
_UPDATE_ADAPTER: TypeAdapter[AnyRecord] = TypeAdapter(MapRecord)


#: Version of the journal record format: v1 was the update alone; v2 adds ``v`` and the
#: ``mission`` it belongs to; v3 the ``request`` id it answered and that ``answer`` (v1 and v2
#: records still replay).
RECORD_VERSION = 3
_ENVELOPE = ("v", "mission", "request", "answer")


class Answer(BaseModel):
    """What a map update was answered: the version after it, whether it changed Phi_c, and
    the detail sentence (a `common.messages.MapUpdateReply` without the sweep's part)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    version: int = Field(ge=0)
    applied: bool
    detail: str


def journal_record(
    update: AnyRecord,
    mission_id: str,
    request_id: str | None = None,
    answer: Answer | None = None,
) -> dict[str, Any]:
    """The journal form of an update: the typed update, its format version and mission, and
    the request it answered with that answer (kept so a retry after a restart gets it again)."""
    record = {"v": RECORD_VERSION, "mission": mission_id, **update.model_dump(mode="python")}
    if request_id is not None and answer is not None:
        record |= {"request": request_id, "answer": answer.model_dump()}
    return record


class AnswerWindow(ReplyCache[Answer]):
    """The answers to the last map-update requests, by request id, as journaled.

    The bus's reply window (`common.requests.ReplyCache`) is in memory: a map server killed after
    journaling an update but before its answer left would, restarted, apply the client's
    retry a second time. This window is rebuilt from the journal (`from_records`), so the
    retry gets the first answer instead.
    """

    @classmethod
    def from_records(cls, records: Iterable[dict[str, Any]], keep: int) -> AnswerWindow:
        window = cls(keep)
        for rec in records:
            request, answer = rec.get("request"), rec.get("answer")
            if isinstance(request, str) and isinstance(answer, dict):
                try:
                    window.put(request, Answer.model_validate(answer))
                except ValueError:
                    log.warning("journal record with a malformed answer: not remembered")
        return window


def record_mission(record: dict[str, Any]) -> str | None:
    """The mission a journal record belongs to (None for a v1 record, which does not say)."""
    mission = record.get("mission")
    return mission if isinstance(mission, str) else None


def parse_update(record: AnyRecord | dict[str, Any]) -> AnyRecord:
    """Typed update from a model or a plain dict (a journal record of any version);
    MapUpdateError if bad."""
    if isinstance(record, AnyRecord):
        return record
    body = {k: v for k, v in record.items() if k not in _ENVELOPE}
    version = record.get("v", 1)
    if version not in (1, 2, RECORD_VERSION):
        raise MapUpdateError(f"journal record version {version!r} is not known")
    try:
        return _UPDATE_ADAPTER.validate_python(body)
    except ValueError as e:  # pydantic.ValidationError is a ValueError
        raise MapUpdateError(f"invalid map update: {e}") from e


def prior_from_wire(msg: Any) -> PriorRecord:
    """The map server's update from a `common.messages.PriorRecord` (the one conversion)."""
    regions = tuple((r.x_min, r.x_max, r.y_min, r.y_max) for r in msg.regions)
    return PriorRecord(regions=regions, scale=msg.scale, prior_id=msg.prior_id)


def detection_from_wire(msg: Any) -> DetectionRecord:
    """... from a `common.messages.Detection` (MapUpdateError if it has no world position)."""
    if msg.position is None:
        raise MapUpdateError("detection has no world position (its ray missed the terrain)")
    x, y, _z = msg.position
    return DetectionRecord(x=x, y=y, label=msg.label, stamp_s=msg.time_s)


# --------------------------------------------------------------------------------------------
# Coarse map Phi_c
# --------------------------------------------------------------------------------------------


def unseen_coarse_map(
    phi_c: ArrayLike, seen: ArrayLike, config: MapConfig | None = None
) -> FloatArray:
    """Phi_c with the ground the images have shown taken out: the body map of the coverage
    methods (bl-eto+, nbv, sweep; docs/design.md).

    Each cell keeps the share of its ground no image showed yet, s = 1 - (seen-layer cells
    inside it that are seen) / (seen-layer cells inside it):
    phi <- max(s phi, min(phi, floor)) with floor = miss_floor_ratio / S^2 (as `apply_imaged`
    keeps imaged ground above a floor), then renormalised. Where nothing was seen it is Phi_c.
    """
    config = config or MapConfig()
    phi = checked_phi_c(phi_c, config)
    grid = config.seen_grid
    seen_a = np.asarray(seen, dtype=bool)
    if seen_a.shape != (grid.n * grid.n,):
        raise MapUpdateError(f"seen must be a flat ({grid.n * grid.n},) layer")
    n = config.n_cells
    owner = np.minimum((grid.centres() / config.cell_m).astype(np.intp), n - 1)  # seen -> Phi_c
    counts = np.zeros((n, n))
    hits = np.zeros((n, n))
    flat = (owner[:, None] * n + owner[None, :]).ravel()
    np.add.at(counts.ravel(), flat, 1.0)
    np.add.at(hits.ravel(), flat, seen_a.astype(float))
    left = 1.0 - hits / np.maximum(counts, 1.0)
    floor = config.miss_floor_ratio / config.size_m**2
    out = np.maximum(left * phi, np.minimum(phi, floor))
    return out / (out.sum() * config.cell_m**2)


# --------------------------------------------------------------------------------------------
# Fine map Phi_f
# --------------------------------------------------------------------------------------------

# Body-frame unit directions of every Phi_f cell centre, (270, 180, 3): mast pan then tilt,
# d = (cos p cos y, cos p sin y, sin p) (same as common.geometry.camera_direction, h = 0).
_Y, _P = np.meshgrid(FINE_YAW, FINE_PITCH, indexing="ij")
_FINE_DIRS_BODY = np.stack([np.cos(_P) * np.cos(_Y), np.cos(_P) * np.sin(_Y), np.sin(_P)], -1)
del _Y, _P


def imaged_cells(
    dem: DEM,
    cam_pos: ArrayLike,
    R_world_cam: ArrayLike,
    intr: PinholeIntrinsics,
    config: MapConfig | None = None,
) -> tuple[tuple[int, int], ...]:
    """The Phi_c cells whose ground an image shows within ``miss_range_m`` (gamma^-1 of the
    whole frame): rays through pixel centres every ``miss_stride_px`` cast onto the terrain.

    Returns:
        Sorted unique (ix, iy) cell indices.
    """
    config = config or MapConfig()
    stride = config.miss_stride_px
    # every stride along each axis; an image narrower than the stride is sampled at its middle
    us = np.arange(stride / 2, intr.width, stride) if intr.width > stride / 2 else np.array(
        [intr.width / 2])
    vs = np.arange(stride / 2, intr.height, stride) if intr.height > stride / 2 else np.array(
        [intr.height / 2])
    v, u = np.meshgrid(vs, us, indexing="ij")
    dirs = pixel_rays(intr, R_world_cam, np.stack([u.ravel(), v.ravel()], -1))
    origin = np.asarray(cam_pos, dtype=float).reshape(1, 3)
    pts, hit = dem.ray_intersect(origin, dirs, config.miss_range_m, n_refine=2)
    n, S = config.n_cells, config.size_m
    ij = np.clip((pts[hit, :2] * (n / S)).astype(np.intp), 0, n - 1)
    return tuple((int(i), int(j)) for i, j in np.unique(ij, axis=0))


def pitch_weights(config: MapConfig) -> FloatArray:
    """Visibility prior per pitch column (180,) [-]: product of the factors of matching bands."""
    centre_deg = np.degrees(FINE_PITCH)
    w = np.ones(FINE_SHAPE[1])
    for band in config.pitch_bands:
        w[(centre_deg > band.lo_deg) & (centre_deg < band.hi_deg)] *= band.factor
    return w


def ground_area_per_sr(
    dem: DEM, cam_pos: FloatArray, pts: FloatArray, dirs: FloatArray, h_m: float = 0.25
) -> FloatArray:
    """Horizontal map area per steradian dA_xy/dOmega = R^2 n_z / |d . n| [m^2/sr] at ray hits.

    The Jacobian of gamma^-1: a ray bundle of solid angle dOmega at slant range R covers
    R^2 dOmega / |d . n| of a surface with unit normal n, whose horizontal projection (what
    the per-m^2 density Phi_c measures) is n_z times that. Normals come from central
    differences of the DEM over +-h_m. On flat ground this is R^2 / |d_z| = h^2 / sin^3(-pitch):
    a ray at -12 deg covers about 30x the ground of one at -40 deg.
    """
    x, y = pts[:, 0], pts[:, 1]
    gx = (dem.height_at(x + h_m, y) - dem.height_at(x - h_m, y)) / (2.0 * h_m)
    gy = (dem.height_at(x, y + h_m) - dem.height_at(x, y - h_m)) / (2.0 * h_m)
    n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    r2 = np.sum((pts - cam_pos[None, :]) ** 2, axis=-1)
    grazing = np.maximum(np.abs(np.sum(dirs * n, axis=-1)), 1e-3)  # no blow-up at grazing rays
    return r2 * n[:, 2] / grazing


def _normalise_fine(phi: FloatArray) -> FloatArray:
    return phi / (phi.sum() * FINE_CELL_AREA_RAD2)


def build_fine_map(
    phi_c: ArrayLike,
    dem: DEM,
    cam_pos: ArrayLike,
    body: float | ArrayLike,
    config: MapConfig | None = None,
) -> FloatArray:
    """Phi_f for the current sweep, frozen until the next one (paper Sec. III-C, IV-C).

    Each (yaw, pitch) cell-centre ray from the camera is cast onto the terrain (gamma^-1);
    the cell takes Phi_c at the hit (``fine_projection = "area"``: times the horizontal ground
    area the cell's solid angle covers there, see :func:`ground_area_per_sr`), times the pitch
    visibility prior ``pitch_bands`` (none by default; the paper's x500 for -30 < pitch < 0,
    x2000 for -50 < pitch < -30 in deploy/paper.toml). A ray with no hit within ``fine_max_range_m``
    (sky, beyond range, off the map) gets the floor fine_floor_ratio * min(Phi_c), without the
    pitch prior. The paper starts Phi_f uniform and applies the pitch prior only; projecting
    Phi_c through the terrain is its Sec. IV-C "project the information map from the field of
    view onto the global position on the surface".

    Args:
        phi_c: (n, n) coarse density [1/m^2].
        dem: terrain.
        cam_pos: (3,) camera (mast pivot) position in the world [m].
        body: rover heading [rad] (level body) or R_world_body (3, 3).
        config: map parameters.

    Returns:
        phi_f: (270, 180) density over (yaw, pitch) [1/rad^2], strictly positive, integral 1.
    """
    config = config or MapConfig()
    phi_c = checked_phi_c(phi_c, config)
    cam_pos = np.asarray(cam_pos, dtype=float).reshape(-1)
    if cam_pos.shape != (3,) or not np.all(np.isfinite(cam_pos)):
        raise MapUpdateError(f"cam_pos must be a finite (3,) vector, got {cam_pos}")
    R = np.asarray(body, dtype=float)
    if R.ndim == 0:
        R = rotation_z(float(R))
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise MapUpdateError("body must be a heading [rad] or a finite (3, 3) rotation")

    dirs = _FINE_DIRS_BODY.reshape(-1, 3) @ R.T  # world directions, R_world_body d_body
    # Phi_c cells are 1 m: 3 false-position steps put hits within a few cm (p99 < 1 mm).
    pts, hit = dem.ray_intersect(cam_pos[None, :], dirs, config.fine_max_range_m, n_refine=3)
    floor = config.fine_floor_ratio * float(phi_c.min())
    phi_f = np.full(hit.shape, floor)
    phi_f[hit] = sample_grid(phi_c, config.size_m, pts[hit, 0], pts[hit, 1])
    if config.fine_projection == "area":
        phi_f[hit] *= ground_area_per_sr(dem, cam_pos, pts[hit], dirs[hit])
    phi_f = phi_f.reshape(FINE_SHAPE)
    hit = hit.reshape(FINE_SHAPE)
    phi_f = np.where(hit, phi_f * pitch_weights(config)[None, :], phi_f)
    return _normalise_fine(phi_f)


def build_unseen_fine_map(
    phi_c: ArrayLike, seen: ArrayLike, view: View, config: MapConfig | None = None
) -> FloatArray:
    """Phi_f of bl-eto+: what the camera can still learn from this stop, over mast angles.

    The information the ground in view holds, pushed forward into the camera's angle space:
    each cell of the seen-ground grid that an image from here could show (``view``, from
    `common.coverage.ground_in_view`: within the identification range, not hidden by the
    terrain nor behind the rover's body) and that no image has shown yet (``seen`` False)
    carries its Phi_c mass, Phi_c(w) dA, into the Phi_f cell of the mast angles that centre it:

        Phi_f(yaw, pitch) = 1/dOmega sum_{w in view, not seen, angles(w) in the cell} Phi_c(w) dA
                            + floor,

    with dOmega the cell's (yaw, pitch) measure. It is the "area" push-forward of `build_fine_map`
    (Phi_c times the ground area per steradian) restricted to the ground left to learn from,
    computed forward from the ground cells instead of backward along one ray per cell.
    A uniform floor holds ``unseen_floor_share`` of the mass (all of it when nothing is left),
    so the map stays a positive density. Directions beyond the grid's yaw range (+-135 deg: the
    occlusion-free range) carry nothing: no pose centres them, images at the edge still show
    them (the planners and nbv count them through the frame test).

    Args:
        phi_c: (n, n) coarse density [1/m^2].
        seen: flat bool seen-ground layer on ``config.seen_grid``.
        view: the ground in view from this stop (cells on the same grid).

    Returns:
        phi_f: (270, 180) density over (yaw, pitch) [1/rad^2], strictly positive, integral 1.
    """
    config = config or MapConfig()
    phi_c = checked_phi_c(phi_c, config)
    seen_a = np.asarray(seen, dtype=bool)
    grid = config.seen_grid
    if seen_a.shape != (grid.n * grid.n,):
        raise MapUpdateError(f"seen must be a flat ({grid.n * grid.n},) layer")
    fresh = ~seen_a[view.cells]
    mass = sample_grid(phi_c, config.size_m, view.points[:, 0], view.points[:, 1])
    mass = mass * grid.cell_area_m2 * fresh
    i = np.floor(np.degrees(view.yaw) - YAW_MIN_DEG).astype(np.intp)
    j = np.floor(np.degrees(view.pitch) - PITCH_MIN_DEG).astype(np.intp)
    inside = (i >= 0) & (i < FINE_SHAPE[0]) & (j >= 0) & (j < FINE_SHAPE[1])
    phi_f = np.zeros(FINE_SHAPE)
    np.add.at(phi_f, (i[inside], j[inside]), mass[inside])
    total = float(phi_f.sum())
    share = config.unseen_floor_share
    if total > 0.0:
        phi_f = (1.0 - share) * phi_f / total + share / phi_f.size
    else:  # nothing left to learn in view: every direction alike
        phi_f = np.full(FINE_SHAPE, 1.0 / phi_f.size)
    return _normalise_fine(phi_f)


def _check_angles(yaw: float, pitch: float) -> tuple[float, float]:
    yaw, pitch = float(yaw), float(pitch)
    if not (math.isfinite(yaw) and math.isfinite(pitch)):
        raise MapUpdateError(f"yaw/pitch must be finite, got ({yaw}, {pitch})")
    yd, pd = math.degrees(yaw), math.degrees(pitch)
    if not (YAW_MIN_DEG <= yd <= YAW_MAX_DEG and PITCH_MIN_DEG <= pd <= PITCH_MAX_DEG):
        raise MapUpdateError(f"(yaw, pitch) = ({yd:.2f}, {pd:.2f}) deg is outside the Phi_f grid")
    return yaw, pitch


def apply_fine_detection(
    phi_f: ArrayLike,
    yaw: float,
    pitch: float,
    scale: float = 500.0,
    radius_deg: float = 3.0,
    applied_at: Iterable[tuple[float, float]] = (),
    clip_radius_deg: float = 5.0,
) -> tuple[FloatArray, bool]:
    """Scale Phi_f around a detection at camera angles (yaw, pitch) [rad] (paper Sec. IV-C).

    The cells whose centres lie within ``radius_deg`` of (yaw, pitch), measured in the
    (yaw, pitch) plane, plus the cell containing it, are multiplied by ``scale`` (paper: the
    cell alone, x500); then Phi_f is renormalised. Clip: if a detection in ``applied_at``
    (angles [rad] applied earlier in this sweep) lies within ``clip_radius_deg``, nothing
    changes.

    Returns:
        (phi_f', applied): a new array (the input is not modified) and whether it changed.
    """
    phi_f = np.asarray(phi_f, dtype=float)
    if phi_f.shape != FINE_SHAPE:
        raise MapUpdateError(f"phi_f must have shape {FINE_SHAPE}, got {phi_f.shape}")
    yaw, pitch = _check_angles(yaw, pitch)
    if not (math.isfinite(scale) and scale >= 1.0 and math.isfinite(radius_deg)):
        raise MapUpdateError(f"scale must be >= 1 and radius finite, got {scale}, {radius_deg}")
    yd, pd = math.degrees(yaw), math.degrees(pitch)
    for ya, pa in applied_at:
        if math.hypot(math.degrees(ya) - yd, math.degrees(pa) - pd) < clip_radius_deg:
            return phi_f.copy(), False
    dy = np.degrees(FINE_YAW)[:, None] - yd
    dp = np.degrees(FINE_PITCH)[None, :] - pd
    disc = dy**2 + dp**2 <= radius_deg**2
    i = min(int(yd - YAW_MIN_DEG), FINE_SHAPE[0] - 1)
    j = min(int(pd - PITCH_MIN_DEG), FINE_SHAPE[1] - 1)
    disc[i, j] = True
    return _normalise_fine(np.where(disc, phi_f * scale, phi_f)), True


class FineSweep:
    """Phi_f of one camera sweep: frozen except for detection updates (paper Sec. III-C)."""

    def __init__(self, phi_f: ArrayLike, config: MapConfig | None = None) -> None:
        self.config = config or MapConfig()
        phi_f = np.array(phi_f, dtype=float)
        if phi_f.shape != FINE_SHAPE or not np.all(phi_f > 0.0) or not np.all(np.isfinite(phi_f)):
            raise MapUpdateError(f"phi_f must be a positive finite {FINE_SHAPE} array")
        self.phi_f: FloatArray = _normalise_fine(phi_f)
        self.applied_at: list[tuple[float, float]] = []
        self.sightings: list[tuple[float, float, bool]] = []

    @classmethod
    def build(
        cls,
        phi_c: ArrayLike,
        dem: DEM,
        cam_pos: ArrayLike,
        body: float | ArrayLike,
        config: MapConfig | None = None,
    ) -> FineSweep:
        config = config or MapConfig()
        return cls(build_fine_map(phi_c, dem, cam_pos, body, config), config)

    def apply_detection(self, yaw: float, pitch: float, known_rock: bool = False) -> bool:
        """Raise Phi_f around (yaw, pitch) [rad] unless clipped; True if Phi_f changed.

        ``known_rock``: Phi_c clipped this sighting (a rock is already recorded there); with
        ``fine_clip_known_rocks`` it leaves Phi_f alone too (paper Sec. IV-C: the clip applies
        to both maps).
        """
        c = self.config
        if known_rock and c.fine_clip_known_rocks:
            yaw, pitch = _check_angles(yaw, pitch)
            applied = False
        else:
            self.phi_f, applied = apply_fine_detection(
                self.phi_f,
                yaw,
                pitch,
                scale=c.fine_detection_scale,
                radius_deg=c.fine_detection_radius_deg,
                applied_at=self.applied_at,
                clip_radius_deg=c.fine_clip_radius_deg,
            )
        self.sightings.append((float(yaw), float(pitch), applied))
        if applied:
            self.applied_at.append((float(yaw), float(pitch)))
        return applied


# --------------------------------------------------------------------------------------------
# Map state: Phi_c + detections + version, driven by typed updates
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Prepared:
    """An update checked against the current map, ready to journal and then adopt."""

    update: AnyRecord
    coarse: CoarseMap  # the map after the update (a trial copy)
    applied: bool  # Phi_c changed
    duplicate: bool = False  # a prior whose id was applied before: nothing to do


class MapState:
    """What the map server owns: Phi_c, its detections and a version number.

    ``version`` counts the updates that changed Phi_c (a clipped detection is recorded but
    does not bump it). Updates are deterministic, so replaying the same accepted updates into
    a fresh state gives a bit-identical Phi_c, the same detections and the same version.

    Write-ahead order (the service): `prepare` (apply to a trial copy, refuse anything that
    would leave Phi_c non-finite or non-positive), journal, then `adopt`. So a refused update
    is never journaled, and the journal can never bring a poisoned map back.
    """

    def __init__(self, config: MapConfig | None = None) -> None:
        self.config = config or MapConfig()
        self.coarse = CoarseMap(self.config)
        self.version = 0
        self.priors: set[str] = set()  # ids of the priors applied
        n = self.config.seen_grid.n
        self.seen: NDArray[np.bool_] = np.zeros(n * n, dtype=bool)  # seen-ground layer, flat

    @property
    def phi_c(self) -> FloatArray:
        return self.coarse.phi_c

    @property
    def detections(self) -> list[Detection]:
        return self.coarse.detections

    def prepare(self, update: AnyRecord | dict[str, Any]) -> Prepared:
        """Check ``update`` by applying it to a copy of the map; nothing changes here.

        Raises:
            MapUpdateError: invalid, or the result would not be a positive finite density.
        """
        u = parse_update(update)
        if isinstance(u, PriorRecord) and u.prior_id is not None and u.prior_id in self.priors:
            return Prepared(u, self.coarse, applied=False, duplicate=True)
        trial = self.coarse.copy()
        if isinstance(u, PriorRecord):
            trial.apply_prior(u.regions, u.scale)
            applied = True
        elif isinstance(u, ImagedRecord):
            seen = np.asarray(u.seen, dtype=np.intp)
            if seen.size and (seen.min() < 0 or seen.max() >= self.seen.size):
                raise MapUpdateError(f"seen cell index outside [0, {self.seen.size})")
            applied = trial.apply_imaged(u.cells)
        else:
            applied = trial.apply_detection(u.x, u.y, u.label, u.stamp_s)
        if not trial.healthy():
            raise MapUpdateError("the update would make Phi_c non-finite or non-positive")
        return Prepared(u, trial, applied)

    def validate(self, update: AnyRecord | dict[str, Any]) -> AnyRecord:
        """Parse and check an update without applying it (`prepare`, result discarded)."""
        return self.prepare(update).update

    def adopt(self, prepared: Prepared) -> bool:
        """Make a prepared update the map's state; True if Phi_c changed."""
        if prepared.duplicate:
            return False
        self.coarse = prepared.coarse
        u = prepared.update
        if isinstance(u, PriorRecord) and u.prior_id is not None:
            self.priors.add(u.prior_id)
        if isinstance(u, ImagedRecord) and u.seen:
            self.seen[np.asarray(u.seen, dtype=np.intp)] = True
        if prepared.applied:
            self.version += 1
        return prepared.applied

    def apply(self, update: AnyRecord | dict[str, Any]) -> bool:
        """Apply a typed update; True if Phi_c changed (and the version was bumped).

        Raises:
            MapUpdateError: invalid update; the state is unchanged.
        """
        return self.adopt(self.prepare(update))

    def replay(self, records: Iterable[dict[str, Any]]) -> int:
        """Apply journal records in order; invalid ones are skipped with a warning.

        Returns:
            Number of records accepted (applied or recorded as clipped).
        """
        n = 0
        for k, rec in enumerate(records):
            try:
                self.apply(rec)
            except MapUpdateError as e:
                log.warning("skipping journal record %d: %s", k, e)
                continue
            n += 1
        return n

    @classmethod
    def from_records(
        cls, records: Iterable[dict[str, Any]], config: MapConfig | None = None
    ) -> MapState:
        """Recovery: a fresh state with ``records`` replayed into it."""
        state = cls(config)
        state.replay(records)
        return state

    def snapshot(self) -> dict[str, Any]:
        """Plain, msgpack-serialisable copy of the state (phi_c as little-endian float64 bytes)."""
        phi = np.ascontiguousarray(self.phi_c, dtype="<f8")
        return {
            "version": self.version,
            "config": self.config.model_dump(mode="json"),
            "shape": list(phi.shape),
            "phi_c": phi.tobytes(),
            "detections": [asdict(d) for d in self.detections],
            "priors": sorted(self.priors),
            "seen": np.packbits(self.seen).tobytes(),
        }

    @classmethod
    def restore(cls, snap: dict[str, Any]) -> MapState:
        """Inverse of :meth:`snapshot`.

        Raises:
            MapUpdateError: malformed snapshot.
        """
        try:
            config = MapConfig.model_validate(snap["config"])
            shape = tuple(int(s) for s in snap["shape"])
            phi = np.frombuffer(snap["phi_c"], dtype="<f8").astype(float).reshape(shape)
            detections = [Detection(**d) for d in snap["detections"]]
            version = int(snap["version"])
        except (KeyError, TypeError, ValueError) as e:
            raise MapUpdateError(f"malformed map snapshot: {e}") from e
        n = config.n_cells
        if shape != (n, n) or not np.all(np.isfinite(phi)) or not np.all(phi > 0.0):
            raise MapUpdateError("snapshot phi_c must be a positive finite (n, n) array")
        state = cls(config)
        state.coarse.phi_c = phi
        state.coarse.detections = detections
        state.version = version
        state.priors = set(snap.get("priors", []))
        if "seen" in snap:  # snapshots from before the seen layer have none
            bits = np.unpackbits(np.frombuffer(snap["seen"], dtype=np.uint8))
            if bits.size < state.seen.size:
                raise MapUpdateError("snapshot seen layer is too short")
            state.seen = bits[: state.seen.size].astype(bool)
        return state
