"""The epoch loop both rock classifiers train with, and its parts (seeded, deterministic).

AdamW with a one-cycle learning-rate schedule (`one_cycle`), batches of 64 (partial last
batches dropped: BatchNorm on a 2-image batch wrecked a run, measured), augmentation by
horizontal flips and brightness/contrast/colour jitter (`augment`), BatchNorm statistics
recalibrated after every epoch (`recalibrate_batchnorm`), and the epoch with the best validation
accuracy kept (`fit`). Each model brings only its batch loss and its validation score
(`training.rocknet`, `training.rockseg`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn

from services.perception.model import to_tensor
from services.perception.rocknet import INPUT_SIZE

log = logging.getLogger("perception.train")


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of `fit`, as `training.rocknet.train_model` and
    `training.rockseg.train_seg_model` pass them on.

    Attributes:
        seed: seed of the initialisation, shuffling and augmentation [-].
        epochs: passes over the training set [-].
        batch_size: images per step [-].
        lr: peak learning rate of the one-cycle schedule [-].
        weight_decay: AdamW weight decay [-].
        label_smoothing: cross-entropy label smoothing [-].
        jitter: largest relative brightness/contrast/colour-gain change of the augmentation [-].
        threads: torch intra-op threads [-].
        input_size: network input side; images must already have it [px].
        bn_images: training images used to recalibrate BatchNorm statistics per epoch [-].
        aux_weight: weight of the auxiliary rock-map loss (0 disables it) [-].
    """

    seed: int = 0
    epochs: int = 20
    batch_size: int = 64
    lr: float = 4e-3
    weight_decay: float = 1e-4
    label_smoothing: float = 0.05
    jitter: float = 0.15
    threads: int = 2
    input_size: int = INPUT_SIZE
    bn_images: int = 2048
    aux_weight: float = 1.0


def augment(
    x: torch.Tensor, maps: torch.Tensor, gen: torch.Generator, cfg: TrainConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random horizontal flips (of images and rock maps) and photometric jitter.

    No shifts or crops: they would move rocks across the border and change their visible pixel
    count, i.e. the label the rule gives.
    """
    b = x.shape[0]
    flip = torch.rand(b, generator=gen) < 0.5
    x = torch.where(flip[:, None, None, None], x.flip(3), x)
    maps = torch.where(flip[:, None, None, None], maps.flip(3), maps)
    if cfg.jitter > 0:
        j = cfg.jitter
        gain = 1.0 + j * (2 * torch.rand(b, 1, 1, 1, generator=gen) - 1)
        colour = 1.0 + 0.5 * j * (2 * torch.rand(b, 3, 1, 1, generator=gen) - 1)
        offset = 0.5 * j * (2 * torch.rand(b, 1, 1, 1, generator=gen) - 1)
        x = ((x + 0.5) * gain * colour + offset - 0.5).clamp(-0.5, 0.5)
    return x, maps


def recalibrate_batchnorm(model: nn.Module, x: torch.Tensor, batch: int = 256) -> None:
    """Set BatchNorm running statistics to their exact average over ``x`` (un-augmented).

    With few optimiser steps the exponential running averages lag the weights and eval-mode
    outputs are wrong (a 24-step run stayed at chance); a forward pass in train mode with
    cumulative averaging (momentum None) fixes them.
    """
    bns = [m for m in model.modules() if isinstance(m, nn.BatchNorm2d)]
    saved = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    with torch.no_grad():
        for i in range(0, len(x) - batch + 1 if len(x) >= batch else 1, batch):
            model(x[i : i + batch])
    for m, mom in zip(bns, saved, strict=True):
        m.momentum = mom
    model.eval()


def one_cycle(
    model: nn.Module, cfg: TrainConfig, steps_per_epoch: int
) -> tuple[torch.optim.AdamW, torch.optim.lr_scheduler.OneCycleLR]:
    """AdamW with a one-cycle schedule peaking at ``cfg.lr`` a quarter of the way through."""
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.25
    )
    return opt, sched


def fit(
    model: nn.Module,
    images: torch.Tensor,
    cfg: TrainConfig,
    batch_loss: Callable[[torch.Tensor, torch.Generator], torch.Tensor],
    validate: Callable[[], dict[str, float]] | None = None,
) -> tuple[nn.Module, list[dict[str, float]]]:
    """The epoch loop both models train with (seeded, deterministic).

    Per epoch: shuffle, one AdamW/one-cycle step per full batch (partial batches dropped), then
    `recalibrate_batchnorm` on the first ``cfg.bn_images`` shuffled images and ``validate``.

    Args:
        model: a fresh model.
        images: (N, S, S, 3) uint8 training images (for BatchNorm recalibration).
        batch_loss: loss of the batch of image indices ``idx``; augments with ``gen``.
        validate: scores the model after an epoch; its ``val_accuracy`` picks the epoch whose
            weights are returned (the last of equals), its other entries go to the history.
    """
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(cfg.threads)
    n = len(images)
    if n < cfg.batch_size:
        raise ValueError(f"need at least one full batch of {cfg.batch_size} images, got {n}")
    gen = torch.Generator().manual_seed(cfg.seed + 1)
    steps = n // cfg.batch_size
    opt, sched = one_cycle(model, cfg, steps)
    history: list[dict[str, float]] = []
    best: tuple[float, dict[str, torch.Tensor]] | None = None
    for epoch in range(cfg.epochs):
        model.train()
        t0 = time.perf_counter()
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for s in range(steps):
            loss = batch_loss(order[s * cfg.batch_size : (s + 1) * cfg.batch_size], gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach())
        recalibrate_batchnorm(model, to_tensor(images[order[: cfg.bn_images]].numpy()))
        row = {"epoch": epoch + 1, "loss": total / steps, "s": time.perf_counter() - t0}
        if validate is not None:
            row.update(validate())
            if best is None or row["val_accuracy"] >= best[0]:
                best = (row["val_accuracy"], {k: v.clone() for k, v in model.state_dict().items()})
        log.info("epoch %s", " ".join(f"{k}={v:.4g}" for k, v in row.items()))
        history.append(row)
    if best is not None:
        model.load_state_dict(best[1])
    return model.eval(), history
