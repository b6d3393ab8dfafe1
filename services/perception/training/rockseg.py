"""Training of `rockseg.RockSeg`: its loss, and the calibration of its pixel-count thresholds.

Per pixel of every training view: cross-entropy + soft Dice against the simulator's rock mask,
cross-entropy of the rock class on rock images (`SegLoss` has the weights); the epoch loop is
`fit.fit`, validated by the rule's accuracy at the nominal 150 px. After training, the count
thresholds (one per predicted rock class) and the logistic scale of p(rock) are fitted on the
validation worlds and stored in the metadata for `rockseg.SegClassifier`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from services.perception.model import CLASSES, to_tensor
from services.perception.rockseg import (
    BACKGROUND,
    ROCK_CLASSES,
    SEG_INPUT_SIZE,
    RockSeg,
    SegClassifier,
    build_seg_model,
)
from services.perception.training.fit import TrainConfig, augment, fit


def rule_accuracy(
    counts: NDArray[np.floating],
    logits: NDArray[np.floating],
    labels: NDArray[np.int64],
    threshold: float | tuple[float, float],
) -> float:
    """Share of images whose (count >= threshold, class argmax) decision matches ``labels``.

    ``threshold``: one count threshold, or one per rock class (of the predicted class).
    """
    if len(labels) == 0:
        return float("nan")
    k = np.argmax(logits, 1)
    t = np.full(len(counts), threshold) if np.isscalar(threshold) else np.asarray(threshold)[k]
    pred = np.where(counts >= t, np.asarray(ROCK_CLASSES)[k], BACKGROUND)
    return float((pred == labels).mean())


def calibrate_threshold(
    counts: NDArray[np.floating], labels: NDArray[np.int64], lo: float = 100.0, hi: float = 200.0
) -> float:
    """The count threshold in [lo, hi] that best separates rock from background images.

    Ties are broken towards the nominal 150 px (the middle of the best-scoring run).
    """
    grid = np.arange(lo, hi + 0.5, 1.0)
    is_rock = labels != BACKGROUND
    acc = np.array([((counts >= t) == is_rock).mean() for t in grid])
    best = np.flatnonzero(acc >= acc.max() - 1e-12)
    return float(grid[best[np.argmin(np.abs(grid[best] - 150.0))]])


def calibrate_class_thresholds(
    counts: NDArray[np.floating], logits: NDArray[np.floating], labels: NDArray[np.int64]
) -> tuple[float, float]:
    """One count threshold per predicted rock class, each by `calibrate_threshold`.

    The predicted masks undercount the lighter, regolith-like sedimentary rocks more than the
    dark igneous ones (median predicted/true count 0.96 vs 1.02 on validation worlds), so one
    threshold for both would be biased for each.
    """
    k = np.argmax(logits, 1)
    out = []
    for j in range(len(ROCK_CLASSES)):
        sel = k == j
        out.append(calibrate_threshold(counts[sel], labels[sel]) if sel.any() else 150.0)
    return out[0], out[1]


def fit_count_scale(
    counts: NDArray[np.floating],
    labels: NDArray[np.int64],
    threshold: float | tuple[float, float],
    logits: NDArray[np.floating] | None = None,
) -> float:
    """Scale [px] of p(rock) = logistic((count - threshold) / scale), max likelihood on a grid.

    Per-class thresholds need the class ``logits`` (the predicted class's threshold applies).
    """
    is_rock = labels != BACKGROUND
    if np.isscalar(threshold):
        t = np.full(len(counts), float(threshold))  # type: ignore[arg-type]
    else:
        t = np.asarray(threshold, float)[np.argmax(np.asarray(logits), 1)]
    best, best_nll = 15.0, np.inf
    for scale in np.geomspace(2.0, 100.0, 60):
        z = (np.asarray(counts, float) - t) / scale
        nll = float(np.mean(np.logaddexp(0.0, np.where(is_rock, -z, z))))
        if nll < best_nll:
            best, best_nll = float(scale), nll
    return round(best, 3)


@dataclass(frozen=True)
class SegLoss:
    """Weights of the terms of `train_seg_model`'s loss (the per-pixel cross-entropy has 1).

    Attributes:
        dice: batch soft-Dice loss of the mask [-] (rock pixels are ~2% of all pixels;
            per-pixel cross-entropy alone can settle on "no rock anywhere").
        count: |soft count - true count| / (true count + 50) per image [-].
        rock_class: cross-entropy of the rock class on rock images [-].
        sedimentary_pixels: cross-entropy weight of the rock pixels of images labelled
            sedimentary [-] (their regolith-coloured rocks are the ones the masks undercount).

    Measured, 20 epochs, validation worlds 912-951: ``SegLoss(count=0.5,
    sedimentary_pixels=3)`` 0.973 vs 0.981 with the defaults, so both stay off.
    """

    dice: float = 1.0
    count: float = 0.0
    rock_class: float = 0.5
    sedimentary_pixels: float = 1.0


def train_seg_model(
    images: NDArray[np.uint8],
    masks: NDArray[np.bool_],
    labels: NDArray[np.int64],
    val_images: NDArray[np.uint8] | None,
    val_labels: NDArray[np.int64] | None,
    cfg: TrainConfig,
    loss_weights: SegLoss = SegLoss(),
) -> tuple[RockSeg, list[dict[str, float]]]:
    """Train a fresh `RockSeg` (seeded, deterministic); returns it and per-epoch history.

    Args:
        images: (N, 128, 128, 3) uint8 captures.
        masks: (N, 128, 128) bool rock pixels of the simulator's segmentation.
        labels: (N,) class indices (the rule's labels; rock images train the class head).
        val_images, val_labels: validation views; the epoch with the best rule accuracy at the
            nominal 150 px threshold is kept.
        cfg: a `fit.TrainConfig` (seed, epochs, batch size, lr, weight decay, jitter,
            threads, bn_images).
        loss_weights: weights of the loss terms.
    """
    w = loss_weights
    model = build_seg_model(cfg.seed).to(memory_format=torch.channels_last)  # type: ignore[call-overload]
    x_all = torch.from_numpy(np.ascontiguousarray(images))
    m_all = torch.from_numpy(np.ascontiguousarray(masks))
    y_all = torch.from_numpy(np.asarray(labels, np.int64))
    rock_index = torch.full((len(CLASSES),), -1, dtype=torch.long)
    for j, k in enumerate(ROCK_CLASSES):
        rock_index[k] = j

    def batch_loss(idx: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        xb, mb = augment(to_tensor(x_all[idx].numpy()), m_all[idx][:, None].float(), gen, cfg)
        logits, cls = model(xb.contiguous(memory_format=torch.channels_last))
        yb = y_all[idx]
        pixel_w = None
        if w.sedimentary_pixels != 1.0:
            sed = (yb == CLASSES.index("sedimentary")).float()[:, None, None, None]
            pixel_w = 1.0 + (w.sedimentary_pixels - 1.0) * sed * mb
        loss = F.binary_cross_entropy_with_logits(logits, mb, weight=pixel_w)
        if w.dice > 0:
            pm = torch.sigmoid(logits)
            dice = 2.0 * (pm * mb).sum() / (pm.sum() + mb.sum() + 1.0)
            loss = loss + w.dice * (1.0 - dice)
        if w.count > 0:
            true = mb.sum((1, 2, 3))
            soft = torch.sigmoid(logits).sum((1, 2, 3))
            loss = loss + w.count * ((soft - true).abs() / (true + 50.0)).mean()
        target = rock_index[yb]
        has = target >= 0
        if w.rock_class > 0 and bool(has.any()):
            loss = loss + w.rock_class * F.cross_entropy(cls[has], target[has])
        return loss

    def validate() -> dict[str, float]:
        assert val_images is not None and val_labels is not None
        clf = SegClassifier(model, {"input_size": SEG_INPUT_SIZE, "classes": list(CLASSES)})
        counts, logits_v = clf.counts(val_images)
        return {
            "val_accuracy": rule_accuracy(counts, logits_v, val_labels, 150.0),
            "val_mean_count": float(np.mean(counts)),
        }

    has_val = val_images is not None and val_labels is not None and len(val_images) > 0
    _, history = fit(model, x_all, cfg, batch_loss, validate if has_val else None)
    return model, history
