"""Train the rock classifier on simulator-rendered views and write weights + metadata.

``python -m services.perception.train --out DIR`` renders (or reuses from the cache) the
training and validation views of `dataset`, trains the default model with a fixed seed and
deterministic algorithms, and writes ``rocknet.pt`` + ``rocknet.json`` into DIR (default: the
committed ``services/perception/weights/``). The metadata records the world seeds of each
split, data sizes per class, validation accuracy, training time, date and the architecture
hash the service checks on load.

Default model (``--model rockseg``, `seg`): the segmentation network that measures the
labelling rule's pixel count, trained per pixel on every training view (cross-entropy + soft
Dice on the simulator's rock mask, cross-entropy of the rock class), 30 epochs, peak lr 2e-3;
the count thresholds are then calibrated on the validation worlds. ``--model rocknet`` trains
the earlier CNN classifier (`model.RockNet`) as follows.

Training: AdamW with a one-cycle learning-rate schedule, cross-entropy with light label
smoothing, batches of 64 (partial last batches dropped: BatchNorm on a 2-image batch wrecked a
run, NOTES.md), an auxiliary loss on the rock-share map (see `model.RockNet`), augmentation by
horizontal flips and brightness/contrast/colour jitter. The epoch with the best validation
accuracy is kept.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from services.perception import dataset
from services.perception.model import (
    CLASSES,
    INPUT_SIZE,
    WEIGHTS_DIR,
    RockNet,
    build_model,
    n_parameters,
    save_weights,
    to_tensor,
)

log = logging.getLogger("perception.train")
DEFAULT_MODEL = "rockseg"
"""Model `main` trains unless --model says otherwise."""
SEG_EPOCHS = 30
"""Epochs of the rockseg recipe (~18 min on two threads; validation worlds 912-951: 0.985,
20 epochs 0.981)."""
SEG_LR = 2e-3
"""Peak learning rate of the rockseg recipe (4e-3 made runs settle on all-background masks)."""


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of `train_model`.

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


def _augment(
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


def _map_targets(rock_map: NDArray[np.uint8] | None, n: int, grid: int) -> torch.Tensor:
    """(N, M, M) uint8 rock shares x 255 -> (N, 1, grid, grid) float shares by cell averaging."""
    if rock_map is None:
        return torch.zeros((n, 1, grid, grid))
    m = torch.from_numpy(np.asarray(rock_map, np.float32) / 255.0)[:, None]
    return torch.nn.functional.adaptive_avg_pool2d(m, grid)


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


def one_cycle(
    model: nn.Module, cfg: TrainConfig, steps_per_epoch: int
) -> tuple[torch.optim.AdamW, torch.optim.lr_scheduler.OneCycleLR]:
    """AdamW with a one-cycle schedule peaking at ``cfg.lr`` a quarter of the way through."""
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=cfg.epochs * steps_per_epoch, pct_start=0.25
    )
    return opt, sched


def _print_summary(path: Any, model: nn.Module, meta: dict[str, Any], *keys: str) -> None:
    """One JSON line on stdout: where the weights went and how they scored."""
    summary = {"weights": str(path.parent), "parameters": n_parameters(model)}
    summary.update({k: meta[k] for k in ("train_accuracy", "val_accuracy", *keys)})
    summary.update({k: meta[k] for k in ("train_seconds", "data_seconds")})
    print(json.dumps(summary))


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


def train_model(
    train_x: NDArray[np.uint8],
    train_y: NDArray[np.int64],
    val_x: NDArray[np.uint8] | None = None,
    val_y: NDArray[np.int64] | None = None,
    cfg: TrainConfig = TrainConfig(),
    train_maps: NDArray[np.uint8] | None = None,
) -> tuple[RockNet, list[dict[str, float]]]:
    """Train a fresh `RockNet` (seeded, deterministic); returns it and per-epoch history.

    Args:
        train_x, val_x: (N, S, S, 3) uint8 images at the network's input size.
        train_y, val_y: (N,) class indices into `CLASSES`.
        cfg: hyper-parameters.
        train_maps: (N, M, M) uint8 share of rock pixels per cell x 255, target of the
            auxiliary head (None: auxiliary loss off).

    With validation data the weights of the best validation epoch are returned.
    """
    model = build_model(cfg.seed, cfg.input_size)
    loss_fn = nn.CrossEntropyLoss(label_smoothing=cfg.label_smoothing)
    aux_fn = nn.BCEWithLogitsLoss()
    aux_weight = cfg.aux_weight if train_maps is not None else 0.0
    maps_all = _map_targets(train_maps, len(train_x), model.grid)
    x_all = torch.from_numpy(np.ascontiguousarray(train_x))  # uint8, scaled per batch
    y_all = torch.from_numpy(np.asarray(train_y, np.int64))

    def batch_loss(idx: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        xb, mb = _augment(to_tensor(x_all[idx].numpy()), maps_all[idx], gen, cfg)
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


# --------------------------------------------------------------------------------------------
# CLI


def _class_counts(labels: NDArray[np.int64]) -> dict[str, int]:
    return {c: int((labels == k).sum()) for k, c in enumerate(CLASSES)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m services.perception.train",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", default=str(WEIGHTS_DIR), help="weights directory")
    parser.add_argument("--cache", default=str(dataset.DEFAULT_CACHE), help="view cache dir")
    parser.add_argument("--train-seeds", default=dataset.TRAIN_SEEDS, help="world seeds, < 1000")
    parser.add_argument("--val-seeds", default=dataset.VAL_SEEDS, help="world seeds, < 1000")
    parser.add_argument(
        "--epochs", type=int, default=None, help="default 30 rockseg, 20 rocknet"
    )
    parser.add_argument("--seed", type=int, default=TrainConfig.seed)
    parser.add_argument("--threads", type=int, default=TrainConfig.threads)
    parser.add_argument(
        "--lr", type=float, default=None, help="peak lr (default 4e-3 rocknet, 2e-3 rockseg)"
    )
    parser.add_argument("--jobs", type=int, default=2, help="rendering processes")
    parser.add_argument(
        "--model",
        default=DEFAULT_MODEL,
        choices=["rocknet", "rockseg"],
        help="rocknet: CNN classifier (model.py); rockseg: segmentation + pixel count (seg.py)",
    )
    parser.add_argument(
        "--count-weight", type=float, default=None, help="rockseg: weight of the count loss"
    )
    parser.add_argument(
        "--sed-pixel-weight",
        type=float,
        default=None,
        help="rockseg: cross-entropy weight of sedimentary rock pixels",
    )
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s: %(message)s")

    train_seeds = dataset.parse_seeds(args.train_seeds)
    val_seeds = dataset.parse_seeds(args.val_seeds)
    try:
        dataset.check_split_seeds(
            {"train": train_seeds, "val": val_seeds}, test_min=dataset.TEST_MIN_SEED
        )
    except ValueError as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    if args.model == "rockseg":
        return _main_seg(args, train_seeds, val_seeds)
    cfg = TrainConfig(
        seed=args.seed,
        epochs=args.epochs or TrainConfig.epochs,
        threads=args.threads,
        lr=args.lr or TrainConfig.lr,
    )
    t0 = time.perf_counter()
    train = dataset.load_split(train_seeds, args.cache, INPUT_SIZE, args.seed, args.jobs)
    val = dataset.load_split(val_seeds, args.cache, INPUT_SIZE, args.seed + 1, args.jobs)
    try:
        dataset.check_texture_disjoint({"train": train.texture_seeds, "val": val.texture_seeds})
    except ValueError as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    t_data = time.perf_counter() - t0
    print(
        f"data: train {_class_counts(train.labels)}, val {_class_counts(val.labels)} "
        f"({t_data:.0f} s)",
        file=sys.stderr,
    )
    t1 = time.perf_counter()
    model, history = train_model(
        train.images, train.labels, val.images, val.labels, cfg, train_maps=train.rock_map
    )
    t_train = time.perf_counter() - t1
    meta: dict[str, Any] = {
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "train_world_seeds": train_seeds,
        "val_world_seeds": val_seeds,
        "reserved_test_seeds": f">= {dataset.TEST_MIN_SEED}",
        "train_texture_seeds": sorted(int(t) for t in train.texture_seeds),
        "val_texture_seeds": sorted(int(t) for t in val.texture_seeds),
        "train_size": _class_counts(train.labels),
        "val_size": _class_counts(val.labels),
        "train_accuracy": accuracy(model, train.images, train.labels),
        "val_accuracy": accuracy(model, val.images, val.labels),
        "train_config": asdict(cfg),
        "dataset_config": dataset.DatasetConfig().model_dump(),
        "dataset_key": dataset.dataset_key(dataset.DatasetConfig()),
        "data_seconds": round(t_data, 1),
        "train_seconds": round(t_train, 1),
        "history": history,
        "input_size": INPUT_SIZE,
    }
    path = save_weights(args.out, model, meta)
    _print_summary(path, model, meta)
    return 0


def seg_metadata(
    model: Any,
    history: list[dict[str, float]],
    train: dataset.Views,
    val: dataset.Views,
    cfg: TrainConfig,
    loss_weights: Any,
) -> dict[str, Any]:
    """Metadata of trained `seg.RockSeg` weights; calibrates the count threshold on ``val``.

    The count thresholds (one per predicted rock class, on validation worlds, in 100-200 px)
    and the logistic scale of p(rock) are stored for `seg.SegClassifier`.
    """
    from services.perception import seg

    probe = seg.SegClassifier(model, {"input_size": seg.SEG_INPUT_SIZE, "classes": CLASSES})
    val_counts, val_logits = probe.counts(val.images)
    threshold = seg.calibrate_class_thresholds(val_counts, val_logits, val.labels)
    train_counts, train_logits = probe.counts(train.images)
    return {
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "model": "rockseg",
        "train_world_seeds": sorted({int(s) for s in train.seed}),
        "val_world_seeds": sorted({int(s) for s in val.seed}),
        "reserved_test_seeds": f">= {dataset.TEST_MIN_SEED}",
        "train_texture_seeds": sorted(int(t) for t in train.texture_seeds),
        "val_texture_seeds": sorted(int(t) for t in val.texture_seeds),
        "train_size": _class_counts(train.labels),
        "val_size": _class_counts(val.labels),
        "count_threshold": list(threshold),
        "count_scale": seg.fit_count_scale(val_counts, val.labels, threshold, val_logits),
        "train_accuracy": seg.rule_accuracy(train_counts, train_logits, train.labels, threshold),
        "val_accuracy_nominal_threshold": seg.rule_accuracy(
            val_counts, val_logits, val.labels, 150.0
        ),
        "val_accuracy": seg.rule_accuracy(val_counts, val_logits, val.labels, threshold),
        "train_config": {**asdict(cfg), "loss_weights": asdict(loss_weights)},
        "dataset_config": dataset.DatasetConfig().model_dump(),
        "dataset_key": dataset.dataset_key(dataset.DatasetConfig()),
        "history": history,
        "input_size": seg.SEG_INPUT_SIZE,
    }


def _main_seg(args: argparse.Namespace, train_seeds: list[int], val_seeds: list[int]) -> int:
    """``--model rockseg``: train `seg.RockSeg` on every training view, calibrate on val."""
    from services.perception import seg

    cfg = TrainConfig(
        seed=args.seed,
        epochs=args.epochs or SEG_EPOCHS,
        threads=args.threads,
        input_size=seg.SEG_INPUT_SIZE,
        lr=args.lr or SEG_LR,
    )
    given = {"count": args.count_weight, "sedimentary_pixels": args.sed_pixel_weight}
    loss_weights = seg.SegLoss(**{k: v for k, v in given.items() if v is not None})
    t0 = time.perf_counter()
    train = dataset.load_views(train_seeds, args.cache, jobs=args.jobs, segmentation=True)
    val = dataset.load_split(val_seeds, args.cache, None, args.seed + 1, args.jobs, True)
    try:
        dataset.check_texture_disjoint({"train": train.texture_seeds, "val": val.texture_seeds})
    except ValueError as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    assert train.segmentation is not None
    t_data = time.perf_counter() - t0
    print(
        f"data: train {_class_counts(train.labels)}, val {_class_counts(val.labels)} "
        f"({t_data:.0f} s)",
        file=sys.stderr,
    )
    t1 = time.perf_counter()
    model, history = seg.train_seg_model(
        train.images,
        train.segmentation >= 0,
        train.labels,
        val.images,
        val.labels,
        cfg,
        loss_weights,
    )
    t_train = time.perf_counter() - t1
    meta = seg_metadata(model, history, train, val, cfg, loss_weights)
    meta.update(
        {
            "train_world_seeds": train_seeds,
            "val_world_seeds": val_seeds,
            "data_seconds": round(t_data, 1),
            "train_seconds": round(t_train, 1),
        }
    )
    path = save_weights(args.out, model, meta)
    _print_summary(path, model, meta, "count_threshold")
    return 0


if __name__ == "__main__":
    sys.exit(main())
