"""Training of `rocknet.RockNet`, the CNN classifier: its batch loss and validation score.

Cross-entropy with light label smoothing, plus an auxiliary loss on the rock-share map (see
`rocknet.RockNet`) against the share of rock pixels per cell of the simulator's segmentation;
the epoch loop is `fit.fit`.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from services.perception.model import to_tensor
from services.perception.rocknet import RockNet, build_model
from services.perception.training.fit import TrainConfig, augment, fit


def _map_targets(rock_map: NDArray[np.uint8] | None, n: int, grid: int) -> torch.Tensor:
    """(N, M, M) uint8 rock shares x 255 -> (N, 1, grid, grid) float shares by cell averaging."""
    if rock_map is None:
        return torch.zeros((n, 1, grid, grid))
    m = torch.from_numpy(np.asarray(rock_map, np.float32) / 255.0)[:, None]
    return torch.nn.functional.adaptive_avg_pool2d(m, grid)


def accuracy(model: nn.Module, images: NDArray[np.uint8], labels: NDArray[np.int64]) -> float:
    """Share of ``images`` (N, S, S, 3) classified as ``labels`` (N,) [-]."""
    if len(images) == 0:
        return float("nan")
    model.eval()
    correct = 0
    with torch.inference_mode():
        for i in range(0, len(images), 256):
            pred = model(to_tensor(images[i : i + 256])).argmax(1).numpy()
            correct += int((pred == labels[i : i + 256]).sum())
    return correct / len(images)


def train_model(
    train_x: NDArray[np.uint8],
    train_y: NDArray[np.int64],
    val_x: NDArray[np.uint8] | None = None,
    val_y: NDArray[np.int64] | None = None,
    cfg: TrainConfig | None = None,
    train_maps: NDArray[np.uint8] | None = None,
) -> tuple[RockNet, list[dict[str, float]]]:
    """Train a fresh `RockNet` (seeded, deterministic); returns it and per-epoch history.

    Args:
        train_x, val_x: (N, S, S, 3) uint8 images at the network's input size.
        train_y, val_y: (N,) class indices into `CLASSES`.
        cfg: hyper-parameters (default ``TrainConfig()``).
        train_maps: (N, M, M) uint8 share of rock pixels per cell x 255, target of the
            auxiliary head (None: auxiliary loss off).

    With validation data the weights of the best validation epoch are returned.
    """
    cfg = cfg if cfg is not None else TrainConfig()
    model = build_model(cfg.seed, cfg.input_size)
    loss_fn = nn.CrossEntropyLoss(label_smoothing=cfg.label_smoothing)
    aux_fn = nn.BCEWithLogitsLoss()
    aux_weight = cfg.aux_weight if train_maps is not None else 0.0
    maps_all = _map_targets(train_maps, len(train_x), model.grid)
    x_all = torch.from_numpy(np.ascontiguousarray(train_x))  # uint8, scaled per batch
    y_all = torch.from_numpy(np.asarray(train_y, np.int64))

    def batch_loss(idx: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        xb, mb = augment(to_tensor(x_all[idx].numpy()), maps_all[idx], gen, cfg)
        logits, _, aux = model.forward_maps(xb)
        loss = loss_fn(logits, y_all[idx])
        if aux_weight > 0:
            loss = loss + aux_weight * aux_fn(aux, mb)
        return loss

    def validate() -> dict[str, float]:
        assert val_x is not None and val_y is not None
        return {"val_accuracy": accuracy(model, val_x, val_y)}

    has_val = val_x is not None and val_y is not None and len(val_x) > 0
    _, history = fit(model, x_all, cfg, batch_loss, validate if has_val else None)
    return model, history
