"""The mast's angle space and Phi_f's grid (common/mast.py), by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.mast import (
    FINE_CELL_AREA_RAD2,
    FINE_PITCH,
    FINE_SHAPE,
    FINE_YAW,
    PITCH_LIMIT,
    YAW_LIMIT,
    clamp_to_mast,
    fine_cell_bearing,
)


def test_fine_grid_is_the_papers_one_degree_cells_over_the_mast_range() -> None:
    assert FINE_SHAPE == (270, 180)
    assert FINE_YAW.shape == (270,) and FINE_PITCH.shape == (180,)
    np.testing.assert_allclose(np.degrees(FINE_YAW[[0, 135, -1]]), [-134.5, 0.5, 134.5])
    np.testing.assert_allclose(np.degrees(FINE_PITCH[[0, 90, -1]]), [-89.5, 0.5, 89.5])
    # the cells tile the (yaw, pitch) box: 270 deg x 180 deg
    assert pytest.approx(math.radians(270) * math.pi) == FINE_CELL_AREA_RAD2 * 270 * 180


def test_clamp_to_mast_keeps_inside_and_moves_outside_onto_the_bounds() -> None:
    assert clamp_to_mast(0.3, -0.2) == (0.3, -0.2)
    assert clamp_to_mast(3.0, -2.0) == (YAW_LIMIT, -PITCH_LIMIT)
    assert clamp_to_mast(-3.0, 2.0) == (-YAW_LIMIT, PITCH_LIMIT)
    assert pytest.approx(math.radians(135.0)) == YAW_LIMIT


def test_fine_cell_bearing_lands_on_the_outermost_cell_centres() -> None:
    yaw, pitch = fine_cell_bearing(math.radians(140.0), math.radians(-95.0))
    assert (yaw, pitch) == pytest.approx((FINE_YAW[-1], FINE_PITCH[0]))
    assert fine_cell_bearing(0.1, -0.2) == (0.1, -0.2)
