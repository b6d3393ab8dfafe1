"""Phi_c, the coarse information map of BL-ETO, and its arithmetic (paper Sec. IV-B).

Paper: "Bi-Level Image-Guided Ergodic Exploration with Applications to Planetary Rovers",
Sec. III-B (Phi from detections through gamma^-1, Phi > 0, integral 1) and Sec. IV-B (Phi_c:
uniform 100x100 grid, two prior regions x50, detections x10, clipped; here also imaged ground
lowered, design.md). ``phi_c[ix, iy]`` covers x in [ix dx, (ix+1) dx), y in [iy dy, (iy+1) dy)
(docs/conventions.md) and is a density [1/m^2]: sum(phi_c) * dx * dy = 1, > 0 everywhere.

Shared, so it lives here: the map server keeps Phi_c with it (`services.map_server.maps`,
whose `MapConfig` extends `CoarseConfig` with Phi_f's parameters), and the evaluator replays
the science prior on it for the realised ergodic metric's reference map; no service imports
another's internals (tests/unit/test_service_boundaries.py).

Pure logic: no bus, no asyncio. Errors are :class:`MapUpdateError` (a ``ValueError``); an
update that raises leaves the map unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from common.workspace import WORKSPACE

__all__ = [
    "CoarseConfig",
    "CoarseMap",
    "Detection",
    "MapUpdateError",
    "Region",
    "checked_phi_c",
    "sample_grid",
]

FloatArray = NDArray[np.float64]

#: A rectangle (x_min, x_max, y_min, y_max) [m].
Region = tuple[float, float, float, float]


class MapUpdateError(ValueError):
    """An update was rejected (bad value, outside the map, unknown label); nothing changed."""


class CoarseConfig(BaseModel):
    """Parameters of Phi_c (paper Sec. IV-B); the map server's `MapConfig` adds Phi_f's.

    The defaults are what the default mission runs (deploy/mission.toml's ``[map_server.maps]``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    size_m: float = Field(
        WORKSPACE.size_m,
        gt=0.0,
        description="Side of the square workspace [m] (the service: [common.workspace] size_m)",
    )
    n_cells: int = Field(
        WORKSPACE.cells,
        ge=2,
        description="Phi_c cells per side [-] (paper: 100; the service: [common.workspace] cells)",
    )
    labels: tuple[str, ...] = Field(
        ("igneous", "sedimentary"),
        description="Classifier labels that count as a rock detection [-] (paper Sec. IV-A)",
    )
    prior_scale: float = Field(
        50.0, ge=1.0, description="Phi_c multiplier inside a prior region [-] (paper: 50)"
    )
    detection_scale: float = Field(
        10.0, ge=1.0, description="Phi_c multiplier at a detection's centre [-] (paper: 10)"
    )
    detection_radius_m: float = Field(
        2.0,
        gt=0.0,
        description="Standard deviation of the Gaussian detection bump on Phi_c [m]",
    )
    clip_radius_m: float = Field(
        3.0,
        ge=0.0,
        description="A detection closer than this to an applied one is not applied again [m]",
    )
    miss_factor: float = Field(
        0.5,
        gt=0.0,
        le=1.0,
        description=(
            "Phi_c multiplier of the ground an image shows within miss_range_m, before its "
            "detection is applied (information collected; 1 = off, the Phi_c of Sec. IV-B, "
            "paper.toml) [-]"
        ),
    )
    miss_range_m: float = Field(
        WORKSPACE.identification_range_m,
        gt=0.0,
        description="Range out to which an image counts its ground as seen [m] (the service: "
        "[common.workspace] identification_range_m)",
    )
    miss_stride_px: int = Field(
        8, ge=1, description="Pixel spacing of the rays that find the imaged ground [px]"
    )
    miss_floor_ratio: float = Field(
        0.05,
        gt=0.0,
        le=1.0,
        description="Imaging never takes a cell below this fraction of the uniform density [-]",
    )
    @field_validator("labels")
    @classmethod
    def _labels_nonempty(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if not v or any(not s for s in v):
            raise ValueError("labels must be non-empty strings")
        return v

    @property
    def cell_m(self) -> float:
        """Phi_c cell side [m]."""
        return self.size_m / self.n_cells


@dataclass(frozen=True)
class Detection:
    """A recorded sighting on Phi_c; ``applied`` False when clipped (paper Sec. IV-C)."""

    x: float
    y: float
    label: str
    applied: bool
    stamp_s: float = 0.0


class CoarseMap:
    """Phi_c: occupancy-style information density over the workspace (paper Sec. IV-B).

    Uniform at start; :meth:`apply_prior` multiplies the prior regions by ``prior_scale``,
    :meth:`apply_detection` multiplies a Gaussian neighbourhood of a detection by up to
    ``detection_scale`` and :meth:`apply_imaged` lowers the ground an image showed by
    ``miss_factor``. Renormalised after every update so sum(phi_c) * dx * dy = 1 [1/m^2].
    """

    def __init__(self, config: CoarseConfig | None = None) -> None:
        self.config = config or CoarseConfig()
        n = self.config.n_cells
        self.cell_area = self.config.cell_m**2
        self.phi_c: FloatArray = np.full((n, n), 1.0 / (n * n * self.cell_area))
        self.detections: list[Detection] = []
        c = (np.arange(n) + 0.5) * self.config.cell_m
        self._xc = c[:, None]  # cell-centre coordinates [m], broadcast as (n, 1) and (1, n)
        self._yc = c[None, :]

    def _normalise(self, phi: FloatArray) -> FloatArray:
        return phi / (phi.sum() * self.cell_area)

    def copy(self) -> CoarseMap:
        """An independent copy (a trial map for an update that may be refused)."""
        other = CoarseMap.__new__(CoarseMap)
        other.config, other.cell_area = self.config, self.cell_area
        other._xc, other._yc = self._xc, self._yc
        other.phi_c = self.phi_c.copy()
        other.detections = list(self.detections)
        return other

    def healthy(self) -> bool:
        """Phi_c is a density: every cell finite and > 0 (paper Sec. III-B: Phi > 0)."""
        phi = self.phi_c
        return bool(np.all(np.isfinite(phi)) and phi.min() > 0.0)

    def _check_point(self, x: float, y: float) -> tuple[float, float]:
        S = self.config.size_m
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise MapUpdateError(f"detection must be finite, got ({x}, {y})")
        if not (0.0 <= x <= S and 0.0 <= y <= S):
            raise MapUpdateError(f"detection ({x:.3f}, {y:.3f}) m is outside [0, {S}]^2")
        return x, y

    def apply_prior(self, regions: Sequence[Region], scale: float | None = None) -> None:
        """Multiply Phi_c by ``scale`` (default ``prior_scale``) in each region [m].

        A cell belongs to a region when its centre lies in [x_min, x_max) x [y_min, y_max);
        overlapping regions multiply. Not idempotent: the service applies the prior once.
        """
        scale = self.config.prior_scale if scale is None else float(scale)
        if not (math.isfinite(scale) and scale >= 1.0):
            raise MapUpdateError(f"prior scale must be finite and >= 1, got {scale}")
        S = self.config.size_m
        factor = np.ones_like(self.phi_c)
        for region in regions:
            if len(region) != 4:
                raise MapUpdateError(f"region must be (x_min, x_max, y_min, y_max), got {region}")
            x0, x1, y0, y1 = (float(v) for v in region)
            if not all(math.isfinite(v) for v in (x0, x1, y0, y1)):
                raise MapUpdateError(f"region must be finite, got {region}")
            if not (0.0 <= x0 < x1 <= S and 0.0 <= y0 < y1 <= S):
                raise MapUpdateError(f"region {region} is empty or outside [0, {S}]^2")
            inside = (self._xc >= x0) & (self._xc < x1) & (self._yc >= y0) & (self._yc < y1)
            if not inside.any():
                raise MapUpdateError(f"region {region} contains no cell centre")
            factor[inside] *= scale
        self.phi_c = self._normalise(self.phi_c * factor)

    def is_clipped(self, x: float, y: float) -> bool:
        """True if an applied detection lies within ``clip_radius_m`` of (x, y) [m]."""
        r2 = self.config.clip_radius_m**2
        return any((d.x - x) ** 2 + (d.y - y) ** 2 < r2 for d in self.detections if d.applied)

    def apply_detection(self, x: float, y: float, label: str, stamp_s: float = 0.0) -> bool:
        """Record a detection at (x, y) [m] and raise Phi_c around it unless clipped.

        Phi_c <- Phi_c * (1 + (s - 1) exp(-|c - p|^2 / (2 sigma^2))) with s = detection_scale,
        sigma = detection_radius_m, c the cell centres; then renormalised. The paper scales
        the detection's cell by 10 (Sec. IV-C); the Gaussian keeps that factor at the centre and
        spreads it over the position uncertainty of gamma^-1 (a smooth map also suits the
        ergodic Fourier coefficients).

        Clip (paper Sec. IV-C, "to prevent repeated spiking"): if an *applied* detection of any
        label lies within clip_radius_m, the sighting is recorded with applied=False and Phi_c
        is unchanged. Only applied detections clip, so a chain of sightings cannot creep the
        clip zone across the map and hide a second rock a few metres on.

        Returns:
            True if Phi_c changed.

        Raises:
            MapUpdateError: non-finite or outside the square, or a label not in config.labels.
        """
        x, y = self._check_point(x, y)
        if label not in self.config.labels:
            raise MapUpdateError(f"unknown label {label!r}; known: {self.config.labels}")
        if not math.isfinite(stamp_s):
            raise MapUpdateError(f"stamp_s must be finite, got {stamp_s}")
        if self.is_clipped(x, y):
            self.detections.append(Detection(x, y, label, False, float(stamp_s)))
            return False
        s, sigma = self.config.detection_scale, self.config.detection_radius_m
        r2 = (self._xc - x) ** 2 + (self._yc - y) ** 2
        self.phi_c = self._normalise(self.phi_c * (1.0 + (s - 1.0) * np.exp(-r2 / (2 * sigma**2))))
        self.detections.append(Detection(x, y, label, True, float(stamp_s)))
        return True

    def apply_imaged(self, cells: Sequence[tuple[int, int]]) -> bool:
        """Lower Phi_c on ground an image showed: its information has been collected.

        phi <- max(f phi, min(phi, floor)) on the cells, f = miss_factor, floor =
        miss_floor_ratio / S^2 (a fraction of the uniform density), then renormalised, so the
        information moves to ground not yet imaged (an occupancy grid's update on a miss).
        Applied to every image before its detection, if any: a new rock's bump is raised on
        top, and each later look at a known rock lowers it again, so the camera does not keep
        returning to what it has found.

        Returns:
            True if Phi_c changed.

        Raises:
            MapUpdateError: a cell index outside the grid.
        """
        n = self.config.n_cells
        idx = np.asarray(cells, dtype=np.intp).reshape(-1, 2)
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise MapUpdateError(f"imaged cell index outside [0, {n})")
        f = self.config.miss_factor
        if f >= 1.0 or not idx.size:
            return False
        ix, iy = idx[:, 0], idx[:, 1]
        floor = self.config.miss_floor_ratio / self.config.size_m**2
        phi = self.phi_c.copy()
        phi[ix, iy] = np.maximum(f * phi[ix, iy], np.minimum(phi[ix, iy], floor))
        self.phi_c = self._normalise(phi)
        return True

    def value_at(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Phi_c [1/m^2] of the cells containing (x, y) [m]; vectorised, clamped to the grid."""
        return sample_grid(self.phi_c, self.config.size_m, x, y)


def sample_grid(phi_c: FloatArray, size_m: float, x: ArrayLike, y: ArrayLike) -> FloatArray:
    """Value of the Phi_c cell containing (x, y) [m] (cells clamped at the border)."""
    n = phi_c.shape[0]
    ix = np.clip((np.asarray(x, dtype=float) * (n / size_m)).astype(np.intp), 0, n - 1)
    iy = np.clip((np.asarray(y, dtype=float) * (n / size_m)).astype(np.intp), 0, n - 1)
    return phi_c[ix, iy]


def checked_phi_c(phi_c: ArrayLike, config: CoarseConfig) -> FloatArray:
    """``phi_c`` as a float array; MapUpdateError unless a positive finite (n, n) grid."""
    phi = np.asarray(phi_c, dtype=float)
    n = config.n_cells
    if phi.shape != (n, n) or not np.all(np.isfinite(phi)) or not np.all(phi > 0.0):
        raise MapUpdateError(f"phi_c must be a positive finite ({n}, {n}) array")
    return phi
