"""The camera-headroom areas (deploy/headroom.py) on hand-made stops."""

from __future__ import annotations

import numpy as np

from deploy.headroom import StopView, ceiling_cells, greedy_cells, headroom, taken_cells


def stop(cells: list[int], shows: list[list[int]], taken: list[int]) -> StopView:
    """A stop whose candidate pose k shows the cells ``shows[k]`` and whose own images showed
    ``taken``."""
    c = np.array(cells)
    return StopView(
        cells=c,
        shows=np.array([[x in s for x in cells] for s in shows], dtype=bool),
        taken=np.array([x in taken for x in cells], dtype=bool),
    )


A = stop([0, 1, 2, 3], [[0, 1], [2], [1, 2, 3]], taken=[0])
B = stop([2, 3, 4, 5], [[2, 3], [4, 5], [5]], taken=[2, 3])


def test_greedy_takes_the_most_new_ground_stop_by_stop() -> None:
    # one image each: A's best shows {1, 2, 3}; at B, {2, 3} is seen, {4, 5} is the most new
    assert greedy_cells([A, B], 1) == {1, 2, 3, 4, 5}
    # two images at A: {1, 2, 3} then {0} (the only pose adding anything)
    assert greedy_cells([A], 2) == {0, 1, 2, 3}


def test_greedy_spends_no_image_on_ground_already_seen() -> None:
    again = stop([1, 2, 3], [[1, 2], [3]], taken=[])
    assert greedy_cells([A, again], 3) == greedy_cells([A], 3)


def test_the_ceiling_is_the_union_of_the_ground_in_view() -> None:
    assert ceiling_cells([A, B]) == {0, 1, 2, 3, 4, 5}
    assert taken_cells([A, B]) == {0, 2, 3}
    # enough images: greedy reaches the ceiling when every cell is some pose's
    assert greedy_cells([A, B], 10) == ceiling_cells([A, B])


def test_headroom_areas_and_ratios() -> None:
    h = headroom([A, B], 1, cell_area_m2=0.5)
    assert (h.taken_m2, h.greedy_m2, h.ceiling_m2) == (1.5, 2.5, 3.0)
    assert h.camera_gain == 2.0
    assert h.points_left(workspace_m2=15.0) == 10.0


def test_a_stop_with_no_pose_showing_anything_adds_nothing() -> None:
    empty = StopView(np.array([7]), np.zeros((0, 1), dtype=bool), np.array([False]))
    assert greedy_cells([empty], 5) == set()
    assert ceiling_cells([empty]) == {7}
