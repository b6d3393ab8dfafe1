"""The rock classifier gamma (BL-ETO paper Sec. III-B, IV-A): a small CNN and its weights.

The paper trained a Keras sequential CNN on three classes, 'igneous', 'sedimentary' and
'background', and measured 139 ms per image. Here the same three classes are told apart by a
~47k-parameter PyTorch CNN: four conv(3x3)-BatchNorm-ReLU layers, max-pooled after the first
three, then global average pooling and one linear layer. Global pooling followed by a linear
layer is what makes a class activation map (CAM, Zhou et al. 2016) free: the map of class k is
the linear layer's weights applied at every cell of the last feature map, which `localise` uses
to find where in the image the rock is.

Input: the 128x128 RGB capture downsampled to ``input_size`` x ``input_size`` with
``cv2.INTER_AREA`` (training data is cached already downsampled the same way), scaled to
[-0.5, 0.5].

The committed weights are of the segmentation model in `seg` (it measures the labelling rule's
pixel count instead of guessing it); `load_classifier` loads either model, picked by the
architecture name in the metadata.

Weights are committed with a metadata JSON; `load_classifier` refuses weights whose
architecture hash, class order or input size differ from this module's model
(`WeightsMismatchError`), so a stale weights file fails loudly instead of misclassifying.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeAlias

import cv2
import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from common.messages import LABELS

if TYPE_CHECKING:
    from services.perception.seg import RockSeg, SegClassifier

CLASSES: tuple[str, ...] = LABELS
"""Class order of the network's outputs: igneous, sedimentary, background."""

INPUT_SIZE = 64
"""Network input side [px]."""

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
WEIGHTS_FILE = "rocknet.pt"
METADATA_FILE = "rocknet.json"


def architecture(input_size: int = INPUT_SIZE) -> dict[str, Any]:
    """The description of the network that its weights must match (hashed into metadata).

    Inputs larger than 64 px get a strided first convolution (stride input_size // 64, kernel
    2 stride + 1) so the rest of the network, its cost and its 8x8 CAM grid stay the same.
    """
    stride = max(1, int(input_size) // 64)
    return {
        "name": "rocknet",
        "version": 1,
        "input_size": int(input_size),
        "in_channels": 3,
        "resize": "cv2.INTER_AREA",
        "scale": "x/255-0.5",
        "channels": [16, 32, 48, 64],
        "stem_kernel": 3 if stride == 1 else 2 * stride + 1,
        "stem_stride": stride,
        "kernel": 3,
        "pool_after": [True, True, True, False],
        "norm": "BatchNorm2d",
        "head": "global-average-pool+linear",
        "aux_head": "1x1 conv rock-share map on the last grid (trained on segmentation)",
        "classes": list(CLASSES),
    }


def architecture_by_name(name: str, input_size: int = INPUT_SIZE) -> dict[str, Any]:
    """The architecture description of model ``name`` ("rocknet" or "rockseg")."""
    if name == "rockseg":
        from services.perception.seg import seg_architecture

        return seg_architecture()
    if name == "rocknet":
        return architecture(input_size)
    raise WeightsMismatchError(f"unknown model {name!r} (known: rocknet, rockseg)")


def architecture_hash(arch: dict[str, Any]) -> str:
    """Short stable hash of an architecture description."""
    blob = json.dumps(arch, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


class RockNet(nn.Module):
    """conv-BN-ReLU(-maxpool) blocks, global average pooling, linear head.

    An auxiliary 1x1 convolution on the last feature grid predicts the share of rock pixels in
    each cell (logits). It is trained on the simulator's segmentation as a second loss: the
    label rule is a pixel-count threshold (150 px), and supervising where and how large rocks
    are teaches the features the rock extent the threshold depends on. At inference it is a
    free "rockness" map.
    """

    def __init__(self, arch: dict[str, Any] | None = None) -> None:
        super().__init__()
        arch = arch or architecture()
        self.arch = arch
        layers: list[nn.Module] = []
        c_in = arch["in_channels"]
        for i, (c_out, pool) in enumerate(zip(arch["channels"], arch["pool_after"], strict=True)):
            k = arch["stem_kernel"] if i == 0 else arch["kernel"]
            stride = arch["stem_stride"] if i == 0 else 1
            layers += [
                nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2, bias=False),
                nn.BatchNorm2d(c_out),
                nn.ReLU(inplace=True),
            ]
            if pool:
                layers.append(nn.MaxPool2d(2))
            c_in = c_out
        self.features = nn.Sequential(*layers)
        self.grid = arch["input_size"] // arch["stem_stride"] // 2 ** sum(arch["pool_after"])
        """Side of the last feature grid (CAM and rock-share map) [cells]."""
        self.head = nn.Linear(c_in, len(arch["classes"]))
        self.aux = nn.Conv2d(c_in, 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) scaled images -> (B, K) logits."""
        return self.head(self.features(x).mean(dim=(2, 3)))

    def forward_cam(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (B, K) and class activation maps (B, K, h, w) on the last feature grid.

        cam_k = W_k . F + b_k at every cell, so the spatial mean of cam_k equals logit k.
        """
        logits, cam, _ = self.forward_maps(x)
        return logits, cam

    def forward_maps(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Logits (B, K), CAMs (B, K, h, w) and rock-share logits (B, 1, h, w)."""
        f = self.features(x)
        cam = (
            torch.einsum("kc,bchw->bkhw", self.head.weight, f) + self.head.bias[None, :, None, None]
        )
        return cam.mean(dim=(2, 3)), cam, self.aux(f)


def n_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def build_model(seed: int, input_size: int = INPUT_SIZE) -> RockNet:
    """A freshly initialised network; the same seed gives the same weights, bit for bit.

    The global torch RNG is left as it was (the init runs inside `torch.random.fork_rng`).
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return RockNet(architecture(input_size))


# --------------------------------------------------------------------------------------------
# Preprocessing


def resize_image(rgb: NDArray[np.uint8], size: int = INPUT_SIZE) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 -> (size, size, 3) uint8 by area averaging (no-op if already that size)."""
    if rgb.shape[0] == size and rgb.shape[1] == size:
        return rgb
    return cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)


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
        probabilities: (K,) softmax probabilities in `CLASSES` order.
        label: most probable class.
        confidence: its probability.
        cam: (K, h, w) class activation maps on the last feature grid (image-aligned: cell
            (i, j) covers rows [i H/h, (i+1) H/h) and columns [j W/w, (j+1) W/w) of the input).
        rockness: (h, w) predicted share of rock pixels per cell [-], same grid.
        inference_ms: wall time of preprocessing + forward pass [ms].
    """

    probabilities: NDArray[np.float64]
    label: str
    confidence: float
    cam: NDArray[np.float32]
    rockness: NDArray[np.float32]
    inference_ms: float


class Classifier:
    """A trained `RockNet` in eval mode with its metadata; `predict` is batch-1 inference."""

    def __init__(self, model: RockNet, metadata: dict[str, Any]) -> None:
        self.model = model.eval()
        self.metadata = metadata
        self.input_size = int(metadata["input_size"])
        self.classes: tuple[str, ...] = tuple(metadata["classes"])

    def predict(self, rgb: NDArray[np.uint8]) -> Prediction:
        """Classify one (H, W, 3) uint8 image."""
        t0 = time.perf_counter()
        x = to_tensor(resize_image(rgb, self.input_size))
        with torch.inference_mode():
            logits, cam, aux = self.model.forward_maps(x)
            probs = torch.softmax(logits[0], dim=0).double().numpy()
        ms = (time.perf_counter() - t0) * 1e3
        k = int(np.argmax(probs))
        rockness = torch.sigmoid(aux[0, 0]).numpy()
        return Prediction(probs, self.classes[k], float(probs[k]), cam[0].numpy(), rockness, ms)

    def predict_batch(self, images: NDArray[np.uint8], batch: int = 256) -> NDArray[np.float64]:
        """(N, S, S, 3) uint8 images already at input size -> (N, K) probabilities."""
        out = []
        with torch.inference_mode():
            for i in range(0, len(images), batch):
                logits = self.model(to_tensor(images[i : i + batch]))
                out.append(torch.softmax(logits, dim=1).double().numpy())
        return np.concatenate(out) if out else np.zeros((0, len(self.classes)))


AnyClassifier: TypeAlias = "Classifier | SegClassifier"
"""Either trained model behind the same `predict` / `predict_batch` interface."""


# --------------------------------------------------------------------------------------------
# Weights and metadata


class WeightsMismatchError(ValueError):
    """The weights on disk were not trained for this module's model (or are corrupt)."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_weights(
    directory: str | Path, model: RockNet | RockSeg, metadata: dict[str, Any]
) -> Path:
    """Write ``rocknet.pt`` (state dict) and ``rocknet.json`` (metadata) into ``directory``.

    The metadata gets the architecture, its hash, class order, input size, parameter count and
    the weights file's sha256 added; the caller supplies training facts (seeds, sizes,
    accuracy, date). Returns the metadata path.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    weights = d / WEIGHTS_FILE
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    torch.save(state, weights)
    arch = model.arch
    meta = {
        **metadata,
        "architecture": arch,
        "architecture_hash": architecture_hash(arch),
        "classes": list(CLASSES),
        "input_size": arch["input_size"],
        "parameters": n_parameters(model),
        "weights_file": WEIGHTS_FILE,
        "weights_sha256": _sha256(weights),
        "torch_version": torch.__version__,
    }
    path = d / METADATA_FILE
    path.write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return path


def _model_name(metadata: dict[str, Any]) -> str:
    """The model the weights are of: the metadata's architecture name (older files: rocknet)."""
    return str((metadata.get("architecture") or {}).get("name", "rocknet"))


def check_metadata(metadata: dict[str, Any], input_size: int | None = None) -> None:
    """Raise `WeightsMismatchError` naming every way ``metadata`` differs from this model."""
    problems = []
    size = int(input_size if input_size is not None else metadata.get("input_size", INPUT_SIZE))
    expected = architecture_hash(architecture_by_name(_model_name(metadata), size))
    if metadata.get("architecture_hash") != expected:
        problems.append(
            f"architecture hash {metadata.get('architecture_hash')!r} != {expected!r} "
            "(the weights were trained for a different network; retrain with "
            "python -m services.perception.train)"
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
) -> AnyClassifier:
    """Load and check committed weights; raises `WeightsMismatchError` or `FileNotFoundError`.

    The metadata's architecture name picks the model: "rocknet" (`RockNet`, `Classifier`) or
    "rockseg" (`seg.RockSeg`, `seg.SegClassifier`).
    """
    d = Path(directory)
    meta_path = d / METADATA_FILE
    if not meta_path.is_file():
        raise FileNotFoundError(f"no weights metadata {meta_path}")
    try:
        metadata = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise WeightsMismatchError(f"{meta_path}: not valid JSON ({exc})") from exc
    check_metadata(metadata, input_size)
    weights = d / str(metadata.get("weights_file", WEIGHTS_FILE))
    if not weights.is_file():
        raise FileNotFoundError(f"no weights file {weights}")
    if metadata.get("weights_sha256") != _sha256(weights):
        raise WeightsMismatchError(f"{weights}: sha256 differs from the one in {meta_path.name}")
    state = torch.load(weights, map_location="cpu", weights_only=True)
    name = _model_name(metadata)
    arch = architecture_by_name(name, int(metadata["input_size"]))
    if name == "rockseg":
        from services.perception.seg import RockSeg, SegClassifier

        model: RockNet | RockSeg = RockSeg(arch)
    else:
        model = RockNet(arch)
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise WeightsMismatchError(f"{weights}: {exc}") from exc
    if isinstance(model, RockNet):
        return Classifier(model, metadata)
    return SegClassifier(model, metadata)
