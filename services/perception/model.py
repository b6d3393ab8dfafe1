"""The rock classifier gamma (BL-ETO paper Sec. III-B, IV-A): what every model provides.

The paper trained a Keras sequential CNN on three classes, 'igneous', 'sedimentary' and
'background', and measured 139 ms per image. The model that ships here is `rockseg.RockSeg`: it
segments the rock pixels of the full 128 x 128 capture and applies the labelling rule's pixel
count to its own mask. `rocknet.RockNet`, the earlier ~47k-parameter CNN classifier, still
loads. `registry` knows both, by the architecture name in the weights' metadata.

This module holds what they share: the class order, the preprocessing (area-averaged resize to
the network's input, scaling to [-0.5, 0.5]), the `Prediction` one image gets, and the
`RockClassifier` interface that `localise` and the service use.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any, Protocol, cast

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from common.messages import LABELS

CLASSES: tuple[str, ...] = LABELS
"""Class order of the networks' outputs: igneous, sedimentary, background."""


def architecture_hash(arch: dict[str, Any]) -> str:
    """Short stable hash of an architecture description."""
    blob = json.dumps(arch, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def n_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


# --------------------------------------------------------------------------------------------
# Preprocessing


def resize_image(rgb: NDArray[np.uint8], size: int) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 -> (size, size, 3) uint8 by area averaging (no-op if already that size)."""
    if rgb.shape[0] == size and rgb.shape[1] == size:
        return rgb
    # cv2's stubs leave the dtype open: resizing keeps it
    return cast(NDArray[np.uint8], cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA))


def to_tensor(images: NDArray[np.uint8]) -> torch.Tensor:
    """(B, S, S, 3) or (S, S, 3) uint8 at input size -> (B, 3, S, S) float32 in [-0.5, 0.5]."""
    a = np.asarray(images)
    if a.ndim == 3:
        a = a[None]
    t = torch.from_numpy(np.ascontiguousarray(a)).permute(0, 3, 1, 2)
    return t.float().mul_(1.0 / 255.0).sub_(0.5)


# --------------------------------------------------------------------------------------------
# Inference


@dataclass(frozen=True)
class Prediction:
    """One classified image.

    Attributes:
        probabilities: (K,) probabilities in `CLASSES` order.
        label: most probable class.
        confidence: its probability.
        cam: (K, h, w) per-class maps of where in the image the class is, image-aligned (cell
            (i, j) covers rows [i H/h, (i+1) H/h) and columns [j W/w, (j+1) W/w) of the
            input): RockNet's class activation maps on its 8 x 8 grid, RockSeg's predicted
            rock probability inside the counted blob at full resolution.
        rockness: (h, w) predicted share of rock pixels per cell [-].
        inference_ms: wall time of preprocessing + forward pass [ms].
    """

    probabilities: NDArray[np.float64]
    label: str
    confidence: float
    cam: NDArray[np.float32]
    rockness: NDArray[np.float32]
    inference_ms: float


class RockClassifier(Protocol):
    """A trained model in eval mode with its weights' metadata (`registry.load_classifier`)."""

    metadata: dict[str, Any]
    input_size: int
    classes: tuple[str, ...]

    def predict(self, rgb: NDArray[np.uint8]) -> Prediction:
        """Classify one (H, W, 3) uint8 capture."""
        ...

    def predict_batch(self, images: NDArray[np.uint8], batch: int = ...) -> NDArray[np.float64]:
        """(N, S, S, 3) uint8 images already at input size -> (N, K) probabilities."""
        ...
