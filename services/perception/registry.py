"""The rock classifier models by name, and their weights on disk.

Each model is registered once, in `MODELS`: the architecture description its weights must
match (hashed into their metadata), its network and the classifier that serves a trained
network. Loading (`load_classifier`) and the metadata check (`check_metadata`) look the model up
by the architecture name in the weights' metadata; nothing else branches on a model's name.

Weights are named after their model: ``<name>.pt`` (state dict) and ``<name>.json`` (metadata)
in a weights directory, one model per directory. The committed ones are
``services/perception/weights/rockseg.*`` (`WEIGHTS_DIR`). `load_classifier` refuses weights
whose architecture hash, class order or input size differ from the registered model, or whose
sha256 differs from the metadata's (`WeightsMismatchError`), so a stale weights file fails
loudly instead of misclassifying.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from services.perception import rocknet, rockseg
from services.perception.model import CLASSES, RockClassifier, architecture_hash, n_parameters

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
"""The committed weights."""


class WeightsMismatchError(ValueError):
    """The weights on disk were not trained for a registered model (or are corrupt)."""


@dataclass(frozen=True)
class ModelSpec:
    """One loadable model.

    Attributes:
        architecture: input side [px] -> the architecture description its weights must match.
        network: architecture description -> an untrained network.
        classifier: (trained network, metadata) -> the `RockClassifier` that serves it.
    """

    architecture: Callable[[int], dict[str, Any]]
    network: Callable[[dict[str, Any]], nn.Module]
    classifier: Callable[[Any, dict[str, Any]], RockClassifier]


def _rockseg_architecture(input_size: int) -> dict[str, Any]:
    """RockSeg takes the capture itself: one description whatever the metadata's input size
    (which `check_metadata` compares with the configured one on its own)."""
    return rockseg.seg_architecture()


MODELS: dict[str, ModelSpec] = {
    "rocknet": ModelSpec(rocknet.architecture, rocknet.RockNet, rocknet.Classifier),
    "rockseg": ModelSpec(_rockseg_architecture, rockseg.RockSeg, rockseg.SegClassifier),
}
"""Every model weights can be loaded for, by architecture name."""


def weights_files(name: str) -> tuple[str, str]:
    """File names of model ``name``'s weights: (state dict, metadata)."""
    return f"{name}.pt", f"{name}.json"


def model_name(metadata: dict[str, Any]) -> str:
    """The model the weights are of: the metadata's architecture name (older files: rocknet)."""
    return str((metadata.get("architecture") or {}).get("name", "rocknet"))


def model_spec(metadata: dict[str, Any]) -> ModelSpec:
    """The registered model of ``metadata``; `WeightsMismatchError` if there is none."""
    name = model_name(metadata)
    if name not in MODELS:
        raise WeightsMismatchError(f"unknown model {name!r} (known: {', '.join(MODELS)})")
    return MODELS[name]


def metadata_path(directory: str | Path) -> Path:
    """The metadata file of the weights in ``directory`` (``<model>.json``).

    Raises:
        FileNotFoundError: no registered model's metadata is there.
        WeightsMismatchError: several models' metadata are there (which to load is not
            guessed).
    """
    d = Path(directory)
    names = [weights_files(name)[1] for name in MODELS]
    found = [d / n for n in names if (d / n).is_file()]
    if not found:
        raise FileNotFoundError(f"no weights metadata ({' or '.join(names)}) in {d}")
    if len(found) > 1:
        raise WeightsMismatchError(
            f"{d} holds the weights of several models ({', '.join(p.name for p in found)}); "
            "keep one model per weights directory"
        )
    return found[0]


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_weights(directory: str | Path, model: nn.Module, metadata: dict[str, Any]) -> Path:
    """Write ``<name>.pt`` (state dict) and ``<name>.json`` (metadata) into ``directory``,
    ``name`` being the model's architecture name (``model.arch["name"]``).

    The metadata gets the architecture, its hash, class order, input size, parameter count and
    the weights file's sha256 added; the caller supplies training facts (seeds, sizes,
    accuracy, date). Returns the metadata path.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    arch: dict[str, Any] = model.arch  # type: ignore[assignment]
    weights_file, metadata_file = weights_files(arch["name"])
    weights = d / weights_file
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    torch.save(state, weights)
    meta = {
        **metadata,
        "architecture": arch,
        "architecture_hash": architecture_hash(arch),
        "classes": list(CLASSES),
        "input_size": arch["input_size"],
        "parameters": n_parameters(model),
        "weights_file": weights_file,
        "weights_sha256": _sha256(weights),
        "torch_version": torch.__version__,
    }
    path = d / metadata_file
    path.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return path


def check_metadata(metadata: dict[str, Any], input_size: int | None = None) -> None:
    """Raise `WeightsMismatchError` naming every way ``metadata`` differs from its model."""
    size = input_size if input_size is not None else metadata.get("input_size")
    if size is None:
        raise WeightsMismatchError("weights metadata has no input_size")
    problems = []
    expected = architecture_hash(model_spec(metadata).architecture(int(size)))
    if metadata.get("architecture_hash") != expected:
        problems.append(
            f"architecture hash {metadata.get('architecture_hash')!r} != {expected!r} "
            "(the weights were trained for a different network; retrain with "
            "python -m services.perception.training.train)"
        )
    if tuple(metadata.get("classes", ())) != CLASSES:
        problems.append(f"class order {metadata.get('classes')} != {list(CLASSES)}")
    if input_size is not None and metadata.get("input_size") != input_size:
        problems.append(f"input size {metadata.get('input_size')} != configured {input_size}")
    if problems:
        raise WeightsMismatchError(
            "weights metadata does not match the model: " + "; ".join(problems)
        )


def load_classifier(
    directory: str | Path = WEIGHTS_DIR, input_size: int | None = None
) -> RockClassifier:
    """Load and check the weights in ``directory``; the metadata's architecture name picks the
    model in `MODELS`. Raises `WeightsMismatchError` or `FileNotFoundError`."""
    d = Path(directory)
    meta_path = metadata_path(d)
    try:
        metadata = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise WeightsMismatchError(f"{meta_path}: not valid JSON ({exc})") from exc
    check_metadata(metadata, input_size)
    spec = model_spec(metadata)
    weights = d / str(metadata.get("weights_file", weights_files(model_name(metadata))[0]))
    if not weights.is_file():
        raise FileNotFoundError(f"no weights file {weights}")
    if metadata.get("weights_sha256") != _sha256(weights):
        raise WeightsMismatchError(f"{weights}: sha256 differs from the one in {meta_path.name}")
    state = torch.load(weights, map_location="cpu", weights_only=True)
    model = spec.network(spec.architecture(int(metadata["input_size"])))
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise WeightsMismatchError(f"{weights}: {exc}") from exc
    return spec.classifier(model, metadata)
