"""The report's metrics over mission time (``series``) and how each was measured
(``series_info``): rocks found (the paper's 5 m rule and the strict score), the realised ergodic
metric against the science prior's Phi_c, and the ground the images showed
(`services.evaluator.metrics.mission_series`). Pure logic: no bus, no asyncio.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from common.coarse_map import CoarseConfig, CoarseMap
from common.coverage import Grid
from common.ergodic import Basis
from common.messages import GroundTruth, PriorUpdate
from services.evaluator.heard import Heard
from services.evaluator.metrics import (
    ImagedGround,
    mission_series,
    reference_coefficients,
    series_times,
)
from services.evaluator.scoring import RockScore, StrictScore, found_by

if TYPE_CHECKING:  # its module is the service's configuration (common.service)
    from services.evaluator.config import EvaluatorConfig


def reference_map(
    prior: PriorUpdate | None, size_m: float, cells: int
) -> tuple[np.ndarray, str]:
    """The map the realised ergodic metric is measured against, and its description: Phi_c
    version 1 (the science prior applied to a uniform map, as the map server applies it:
    `common.coarse_map.CoarseMap.apply_prior`), or uniform when no prior was heard."""
    if prior is None:
        return np.ones((cells, cells)), "uniform (no science prior was heard)"
    prior_map = CoarseMap(CoarseConfig(size_m=size_m, n_cells=cells))
    regions = [(r.x_min, r.x_max, r.y_min, r.y_max) for r in prior.regions]
    prior_map.apply_prior(regions, prior.scale)
    reference = f"science prior (Phi_c version 1): x{prior.scale:g} in " + ", ".join(
        r.name for r in prior.regions
    )
    return prior_map.phi_c, reference


def metric_series(
    heard: Heard,
    cfg: EvaluatorConfig,
    score: RockScore | None,
    end_s: float,
    strict: StrictScore | None,
    imaged: ImagedGround | None,
    images_mapped: int,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The metrics over mission time to ``end_s`` [s] and how they were measured; ``imaged``
    None (no DEM: no footprint was mapped) leaves the imaged-ground series None."""
    truth: GroundTruth | None = heard.truth
    if truth is None:
        return {}, {"error": "no ground truth"}
    size = truth.size_m
    basis = Basis.for_box((size, size), cfg.ergodic_modes)
    phi, reference = reference_map(heard.prior, size, cfg.workspace.cells)
    grid = imaged or ImagedGround(Grid(size, cfg.footprint_cell_m))
    regions = {
        r.name: grid.grid.region_mask(r.x_min, r.x_max, r.y_min, r.y_max) for r in truth.regions
    }
    series = mission_series(
        series_times(end_s, cfg.series_period_s),
        (score.first_found_s if score else {}).values(),
        heard.path.times,
        heard.path.xy,
        basis,
        reference_coefficients(basis, phi),
        grid,
        regions,
        cfg.ergodic_dt_s,
    )
    if imaged is None:
        series["imaged_area_m2"] = [None] * len(series["t_s"])
        series["roi_coverage"] = {k: [None] * len(series["t_s"]) for k in regions}
    # the strict count beside the paper's (same grid)
    strict_found = found_by((strict.first_found_s if strict else {}).values(), series["t_s"])
    ordered: dict[str, Any] = {}
    for key, value in series.items():
        ordered[key] = value
        if key == "rocks_found":
            ordered["rocks_found_strict"] = strict_found
    info = {
        "period_s": cfg.series_period_s,
        "rocks_found": f"rocks with a detection within {cfg.found_radius_m:g} m by t",
        "rocks_found_strict": "maximum one-to-one matching of the rocks to the detections "
        f"by t of the rock's class within {cfg.strict_radius_m:g} m (the strict score)",
        "ergodic_metric": {
            "map": reference,
            "path": f"odometry resampled every {cfg.ergodic_dt_s:g} s of mission time "
            "from t = 0 (uniform in time, linear between samples)",
            "modes": cfg.ergodic_modes,
        },
        "imaged": {
            "range_m": cfg.identification_range_m,
            "cell_m": cfg.footprint_cell_m,
            "rule": "grid cells whose centre's terrain point an image showed within range "
            "(in the frame, not hidden by the DEM)",
            "images_mapped": images_mapped if imaged is not None else 0,
        },
        "path": f"odometry samples at least {cfg.path_step_m:g} m apart, the last sample "
        "before leaving a stop, first and last; s_m: the distance driven by each, "
        "integrated over every odometry sample (as path_length_m)",
    }
    return ordered, info
