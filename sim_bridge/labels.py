"""The labelling rule: which class an image shows, from its segmentation mask.

One rule, used everywhere: dataset generation labels training images with it and the
evaluator scores mission images with it, so "the rover saw rock k" means the same thing for the
CNN's ground truth and for the mission's score.

Rule:
    A rock is *in view* when at least ``MIN_VISIBLE_PIXELS`` pixels of its silhouette are
    visible in the segmentation (occlusion and the image border already removed, so partly
    out-of-frame rocks count by what is left, as in the paper's training images). The image's
    label is the class ("igneous" / "sedimentary") of the in-view rock with the most visible
    pixels (ties go to the lower rock id); with no rock in view it is "background".

Threshold: ``MIN_VISIBLE_PIXELS = 150`` px, 0.9% of the default 128 x 128 image, a blob of about
14 x 11 px: roughly the smallest patch whose texture (speckles, vesicles, layering) a small CNN
can still read at this resolution. With the default camera (45 deg vertical FOV, optical centre
1.05 m above the ground) rocks stay above it out to about 2 m (0.3 m rocks), 4 m (0.6 m) and
6 m (0.9 m) of horizontal distance (measured on 42 rocks of two worlds, camera centred on the
rock), which reproduces the paper's "at most about 5 meters" identification range (caption of
the trajectory figure, Sec. V). The constant is defined for 128 x 128 images; pass
``min_pixels`` when using another resolution.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

MIN_VISIBLE_PIXELS = 150
BACKGROUND = "background"
ROCK_CLASSES = ("igneous", "sedimentary")
CLASSES = (*ROCK_CLASSES, BACKGROUND)


def visible_pixels(segmentation: NDArray[np.integer]) -> dict[int, int]:
    """Visible pixel count per rock id in a segmentation mask (-1 = not a rock)."""
    seg = np.asarray(segmentation)
    ids = seg[seg >= 0].astype(np.int64)
    if ids.size == 0:
        return {}
    counts = np.bincount(ids)
    nz = np.flatnonzero(counts)
    return {int(i): int(counts[i]) for i in nz}


def label_from_segmentation(
    segmentation: NDArray[np.integer],
    rock_kinds: Mapping[int, str],
    min_pixels: int = MIN_VISIBLE_PIXELS,
) -> tuple[str, int | None, int]:
    """Label an image by the rule in the module docstring.

    Args:
        segmentation: (H, W) integer mask, rock id per pixel, -1 elsewhere.
        rock_kinds: rock id -> "igneous" or "sedimentary".
        min_pixels: visibility threshold [px].

    Returns:
        (label, rock_id, visible_pixels): the class, the id of the rock that decided it and its
        visible pixel count; ("background", None, 0) when no rock reaches ``min_pixels``.

    Raises:
        ValueError: the mask holds a rock id missing from ``rock_kinds``, or a kind is unknown.
    """
    counts = visible_pixels(segmentation)
    unknown = sorted(set(counts) - set(rock_kinds))
    if unknown:
        raise ValueError(f"segmentation holds rock ids without a kind: {unknown}")
    best_id, best_n = None, 0
    for rid in sorted(counts):
        n = counts[rid]
        if n >= min_pixels and n > best_n:
            best_id, best_n = rid, n
    if best_id is None:
        return BACKGROUND, None, 0
    kind = rock_kinds[best_id]
    if kind not in ROCK_CLASSES:
        raise ValueError(f"rock {best_id} has unknown kind {kind!r}")
    return kind, best_id, best_n
