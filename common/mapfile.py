"""A map read from a file, for the planners' command-line tools (`bl-eto coarse-plan`,
`bl-eto fine-plan`). File input kept out of `common.ergodic`, which is only the math."""

from __future__ import annotations

import numpy as np

from common.ergodic import validate_map


def load_map(path: str, shape: tuple[int, int]) -> np.ndarray:
    """Read a .npy map file (no pickles) and `validate_map` it.

    Raises:
        ValueError: one line naming the file and the reason (unreadable or invalid).
    """
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ValueError(f"cannot read map {path}: {exc}") from exc
    try:
        return validate_map(arr, shape)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
