"""RockNet: the earlier CNN rock classifier (BL-ETO paper Sec. III-B, IV-A), still loadable.

The committed weights are of `rockseg.RockSeg`; RockNet is what it replaced (held-out accuracy
0.951 against RockSeg's 0.984) and trains with ``--model rocknet``. It tells the three classes
apart with ~47k parameters: four conv(3x3)-BatchNorm-ReLU layers, max-pooled after the first
three, then global average pooling and one linear layer. Global pooling followed by a linear
layer is what makes a class activation map (CAM, Zhou et al. 2016) free: the map of class k is
the linear layer's weights applied at every cell of the last feature map, which `localise` uses
to find where in the image the rock is.

Input: the 128x128 RGB capture downsampled to ``input_size`` x ``input_size`` with
``cv2.INTER_AREA`` (training data is cached already downsampled the same way), scaled to
[-0.5, 0.5].
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from services.perception.model import CLASSES, Prediction, resize_image, to_tensor

INPUT_SIZE = 64
"""Network input side [px]."""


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


def build_model(seed: int, input_size: int = INPUT_SIZE) -> RockNet:
    """A freshly initialised network; the same seed gives the same weights, bit for bit.

    The global torch RNG is left as it was (the init runs inside `torch.random.fork_rng`).
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return RockNet(architecture(input_size))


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
