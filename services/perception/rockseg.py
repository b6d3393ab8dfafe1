"""RockSeg: rock classification by measuring the labelling rule's pixel count (Sec. III-B, IV-A).

The label of an image is a pixel count: a rock is in view when >= 150 of its silhouette pixels
are visible in the 128 x 128 image (`sim_bridge.labels`). A classifier that has to *guess* that
count from pooled features gets most of its errors at the threshold (the CNN in `rocknet` errs on
rocks with 125-175 visible pixels). This model *measures* it instead: a small fully
convolutional encoder-decoder (U-Net-like, Ronneberger et al. 2015; stride-2 encoder to 8 x 8,
decoder with skips back to 32 x 32, then a learned 4 x 4 sub-pixel upsample, Shi et al. 2016)
predicts per pixel of the full-resolution capture whether it shows rock, trained on the
simulator's segmentation. Rock vs background is then the rule itself applied to the prediction:
the soft pixel count (sum of probabilities) of the largest connected predicted blob against a
count threshold chosen on validation worlds (nominally 150 px; one per predicted rock class,
because the masks undercount the regolith-coloured sedimentary rocks: 149 and 139 px for the
committed weights). The rock's class comes from a linear layer on the deepest features pooled
under the predicted mask, and the mask's blob is what `localise` projects onto the terrain
(gamma^-1).

Width: the 4 x 4 patch stem has 48 channels and the 32 x 32 layer 32. With 32 and 16 the
masks of the faintest sedimentary rocks broke up (validation worlds 912-951, 20 epochs each:
0.975 vs 0.981); the wider net still runs a batch-1 forward pass in ~1 ms on one thread.

The model's output follows `model.Prediction`: probabilities with p(rock) a logistic function
of (count - threshold) / scale, and "CAMs" that are the predicted rock-probability map at full
resolution (the same map for both rock classes). It is trained (and its count thresholds
calibrated) by `services.perception.training.rockseg`.
"""

from __future__ import annotations

import copy
import time
from typing import Any, cast

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from services.perception.model import CLASSES, Prediction, to_tensor

SEG_INPUT_SIZE = 128
"""Input side of the segmentation model: the capture itself, no resize [px]."""
ROCK_CLASSES = (CLASSES.index("igneous"), CLASSES.index("sedimentary"))
BACKGROUND = CLASSES.index("background")


def seg_architecture() -> dict[str, Any]:
    """The description of the segmentation network that its weights must match."""
    return {
        "name": "rockseg",
        "version": 2,
        "input_size": SEG_INPUT_SIZE,
        "in_channels": 3,
        "resize": "none",
        "scale": "x/255-0.5",
        "stem": "4x4 stride-4 conv (patch embedding, 128x128 -> 32x32)",
        "encoder": [[48, 4], [32, 1], [48, 2], [48, 1], [64, 2], [64, 1]],
        "decoder": [32, 16],
        "upsample": "1x1 conv to 16 + pixel shuffle x4 (32x32 -> 128x128 logits)",
        "norm": "BatchNorm2d",
        "count": "soft sum of the largest 8-connected blob of p>0.5 (dilated 1 px)",
        "class_head": "linear on deepest features pooled under the predicted mask",
        "classes": list(CLASSES),
    }


def _cbr(c_in: int, c_out: int, k: int = 3, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class RockSeg(nn.Module):
    """Encoder (stride-2 convs to 8 x 8) - decoder (skips at 16 and 32) - x4 sub-pixel head.

    Decoder steps: 1x1 conv of the coarse map, nearest x2 upsample, add a 1x1 projection of the
    encoder's map at that scale (the skip), 3x3 conv-BN-ReLU.
    """

    def __init__(self, arch: dict[str, Any] | None = None) -> None:
        super().__init__()
        arch = arch or seg_architecture()
        self.arch = arch
        enc: list[nn.Module] = []
        c_in = arch["in_channels"]
        for c_out, stride in arch["encoder"]:
            if stride == 4:  # patch embedding: non-overlapping 4x4 patches
                enc.append(
                    nn.Sequential(
                        nn.Conv2d(c_in, c_out, 4, stride=4, bias=False),
                        nn.BatchNorm2d(c_out),
                        nn.ReLU(inplace=True),
                    )
                )
            else:
                enc.append(_cbr(c_in, c_out, 3, stride))
            c_in = c_out
        self.enc = nn.ModuleList(enc)
        # skips: the 32x32 map (layer 1) and the 16x16 map (layer 3); the 8x8 map is layer 5
        c32, c16, c8 = arch["encoder"][1][0], arch["encoder"][3][0], arch["encoder"][5][0]
        d16, d32 = arch["decoder"]
        self.top16 = nn.Conv2d(c8, d16, 1, bias=False)
        self.skip16 = nn.Conv2d(c16, d16, 1, bias=False)
        self.dec16 = _cbr(d16, d16, 3)
        self.top32 = nn.Conv2d(d16, d32, 1, bias=False)
        self.skip32 = nn.Conv2d(c32, d32, 1, bias=False)
        self.dec32 = _cbr(d32, d32, 3)
        self.up = nn.Conv2d(d32, 16, 1)
        assert self.up.bias is not None
        nn.init.constant_(self.up.bias, -3.0)  # prior: ~5% of pixels are rock
        self.shuffle = nn.PixelShuffle(4)
        self.cls = nn.Linear(c8, len(ROCK_CLASSES))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, 128, 128) -> mask logits (B, 1, 128, 128), rock-class logits (B, 2)."""
        feats = []
        h = x
        for layer in self.enc:
            h = layer(h)
            feats.append(h)
        f32, f16, f8 = feats[1], feats[3], feats[5]
        u = F.interpolate(self.top16(f8), scale_factor=2.0, mode="nearest") + self.skip16(f16)
        u = self.dec16(u)
        u = F.interpolate(self.top32(u), scale_factor=2.0, mode="nearest") + self.skip32(f32)
        sub = self.up(self.dec32(u))
        # class pooling weights: mean sub-pixel rock probability per 32x32 cell -> 8x8 grid
        w = F.avg_pool2d(torch.sigmoid(sub.detach()).mean(1, keepdim=True), 4)
        pooled = (f8 * w).sum((2, 3)) / (w.sum((2, 3)) + 1e-3)
        return self.shuffle(sub), self.cls(pooled)


def build_seg_model(seed: int) -> RockSeg:
    """A freshly initialised `RockSeg`; the same seed gives the same weights, bit for bit."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return RockSeg(seg_architecture())


# --------------------------------------------------------------------------------------------
# From a predicted mask to the rule's count

_DILATE = np.ones((3, 3), np.uint8)
"""The one-pixel dilation of the counted blob (8-neighbourhood)."""


def blob_count(prob: NDArray[np.floating]) -> tuple[float, NDArray[np.bool_]]:
    """Soft pixel count [px] and mask of the largest blob of a (H, W) rock-probability map.

    The blob is the largest 8-connected component of ``prob > 0.5`` (by soft count), dilated
    by one pixel so the soft boundary pixels count; the labelling rule counts the most visible
    single rock, so two separate rocks are not summed.
    """
    hard = (prob > 0.5).view(np.uint8)  # bool and uint8 share their bytes: no copy
    n, lab = cv2.connectedComponents(hard, connectivity=8)
    if n <= 1:
        return 0.0, np.zeros(prob.shape, bool)
    if n == 2:  # one blob (the usual rock view): it is the largest, no soft count per label
        k = 1
    else:
        sums = np.bincount(lab.ravel(), weights=prob.ravel(), minlength=n)
        sums[0] = -1.0
        k = int(np.argmax(sums))
    blob = cv2.dilate((lab == k).view(np.uint8), _DILATE).view(bool)
    return float(prob[blob].sum()), blob


def decide(
    count: float,
    class_logits: NDArray[np.floating],
    threshold: float | tuple[float, float],
    scale: float,
) -> NDArray[np.float64]:
    """(K,) probabilities: p(rock) = logistic((count - threshold) / scale), split by class.

    ``threshold`` may be one per rock class (igneous, sedimentary): the one of the more
    probable class applies.
    """
    z = np.asarray(class_logits, np.float64)
    t = threshold[int(np.argmax(z))] if isinstance(threshold, tuple) else threshold
    p_rock = 1.0 / (1.0 + np.exp(-(count - float(t)) / scale))
    q = np.exp(z - z.max())
    q /= q.sum()
    probs = np.zeros(len(CLASSES))
    probs[list(ROCK_CLASSES)] = p_rock * q
    probs[BACKGROUND] = 1.0 - p_rock
    return probs


def _fused(model: RockSeg) -> RockSeg:
    """An inference copy of ``model`` with every BatchNorm folded into its convolution.

    (Not torch.fx's ``fuse``: importing it pulls in deprecated torch.jit modules.) Weights are
    channels-last, so batch-1 convolutions run on oneDNN instead of the im2col fallback
    (1.25 -> 0.94 ms per forward pass on one thread).
    """
    net = copy.deepcopy(model).eval()
    for m in net.modules():
        if (
            isinstance(m, nn.Sequential)
            and len(m) >= 2
            and isinstance(m[0], nn.Conv2d)
            and isinstance(m[1], nn.BatchNorm2d)
        ):
            m[0] = fuse_conv_bn_eval(m[0], m[1])
            m[1] = nn.Identity()
    return net.to(memory_format=torch.channels_last)  # type: ignore[call-overload]


def _scaled(rgb: NDArray[np.uint8]) -> torch.Tensor:
    """(128, 128, 3) uint8 -> (1, 3, 128, 128) channels-last float32 in [-0.5, 0.5].

    The same two correctly rounded float32 steps as `model.to_tensor` (x * (1/255), then
    - 0.5), so the same values bit for bit, but the first writes the float tensor straight
    from the uint8 one instead of converting it first (one pass fewer).
    """
    u8 = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None]
    return torch.mul(u8, 1.0 / 255.0).sub_(0.5)


class _Forward:
    """`RockSeg.forward` of a `_fused` network as one flat sequence of ATen calls.

    Batch-1 inference spends a good part of its time outside the kernels: ~30 ``nn.Module``
    calls (hooks, ``Sequential`` and ``Identity`` dispatch) and ``F.interpolate``'s argument
    handling. These are the same operators on the same tensors (the fused modules' own
    parameters, channels-last) in the same order, so every kernel, and hence every output bit,
    is the module path's (tests/unit/test_perception_model.py compares them). Two steps are
    reordered, both elementwise and exact to reorder: the sigmoid of the sub-pixel logits is
    taken once, before the pixel shuffle, and serves both the class pooling weights and the
    mask probabilities the caller would otherwise compute from the shuffled logits.

    Returns (mask probabilities (B, 1, 128, 128), rock-class logits (B, 2)).
    """

    def __init__(self, net: RockSeg) -> None:
        def conv(c: nn.Module) -> tuple[Any, ...]:
            assert isinstance(c, nn.Conv2d) and c.padding_mode == "zeros" and c.groups == 1
            return c.weight, c.bias, c.stride, c.padding

        self.enc = [conv(layer[0]) for layer in cast(list[nn.Sequential], list(net.enc))]
        self.top16, self.skip16 = conv(net.top16), conv(net.skip16)
        self.dec16, self.dec32 = conv(net.dec16[0]), conv(net.dec32[0])
        self.top32, self.skip32 = conv(net.top32), conv(net.skip32)
        self.up = conv(net.up)
        self.cls_weight, self.cls_bias = net.cls.weight, net.cls.bias
        self.shuffle = net.shuffle.upscale_factor
        self.factors = [2.0, 2.0]  # F.interpolate(scale_factor=2.0)'s scale factors

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        conv2d, relu_ = torch.conv2d, torch.relu_
        upsample = torch._C._nn.upsample_nearest2d  # what F.interpolate(mode="nearest") calls
        feats = []
        h = x
        for args in self.enc:
            h = relu_(conv2d(h, *args))
            feats.append(h)
        f32, f16, f8 = feats[1], feats[3], feats[5]
        u = upsample(conv2d(f8, *self.top16), None, self.factors) + conv2d(f16, *self.skip16)
        u = relu_(conv2d(u, *self.dec16))
        u = upsample(conv2d(u, *self.top32), None, self.factors) + conv2d(f32, *self.skip32)
        p = torch.sigmoid(conv2d(relu_(conv2d(u, *self.dec32)), *self.up))
        w = F.avg_pool2d(p.mean(1, keepdim=True), 4)
        pooled = (f8 * w).sum((2, 3)) / (w.sum((2, 3)) + 1e-3)
        logits = F.linear(pooled, self.cls_weight, self.cls_bias)
        return torch.pixel_shuffle(p, self.shuffle), logits


class SegClassifier:
    """A trained `RockSeg` with its metadata (a `model.RockClassifier`, as `rocknet.Classifier`)."""

    def __init__(self, model: RockSeg, metadata: dict[str, Any]) -> None:
        self.model = model.eval()
        self.metadata = metadata
        self.input_size = int(metadata["input_size"])
        self.classes: tuple[str, ...] = tuple(metadata["classes"])
        t = metadata.get("count_threshold", 150.0)
        self.threshold: float | tuple[float, float] = (  # numpy's isscalar admits str, complex:
            float(t) if np.isscalar(t) else (float(t[0]), float(t[1]))  # type: ignore[arg-type]
        )
        self.scale = float(metadata.get("count_scale", 15.0))
        self.net = _fused(self.model)
        self.forward1 = _Forward(self.net)
        """`net`'s forward pass without the module machinery, for `predict` (same bits)."""

    def _outputs(self, images: NDArray[np.uint8]) -> tuple[NDArray[np.float32], NDArray]:
        with torch.inference_mode():
            x = to_tensor(images).contiguous(memory_format=torch.channels_last)
            mask, cls = self.net(x)
            return torch.sigmoid(mask[:, 0]).numpy(), cls.numpy()

    def predict(self, rgb: NDArray[np.uint8]) -> Prediction:
        """Classify one (128, 128, 3) uint8 capture."""
        t0 = time.perf_counter()
        if rgb.shape[:2] != (self.input_size, self.input_size):
            rgb = cast(  # cv2's stubs leave the dtype open: resizing keeps it
                NDArray[np.uint8],
                cv2.resize(rgb, (self.input_size, self.input_size), interpolation=cv2.INTER_AREA),
            )
        prob, cls = self.outputs1(rgb)
        count, blob = blob_count(prob)
        probs = decide(count, cls, self.threshold, self.scale)
        ms = (time.perf_counter() - t0) * 1e3
        k = int(np.argmax(probs))
        cam = np.zeros((3, *prob.shape), np.float32)  # rock, rock, background
        np.copyto(cam[0], prob, where=blob)  # the rock probability inside the counted blob
        cam[1] = cam[0]
        np.subtract(1.0, prob, out=cam[2])
        return Prediction(probs, self.classes[k], float(probs[k]), cam, prob, ms)

    def outputs1(self, rgb: NDArray[np.uint8]) -> tuple[NDArray[np.float32], NDArray]:
        """(128, 128) mask probabilities and (2,) rock-class logits of one capture: `_outputs`
        of a batch of one, bit for bit, through `forward1`."""
        with torch.inference_mode():
            mask, cls = self.forward1(_scaled(rgb))
            return mask[0, 0].numpy(), cls[0].numpy()

    def counts(
        self, images: NDArray[np.uint8], batch: int = 128
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(N,) blob soft counts [px] and (N, 2) rock-class logits of 128x128 images."""
        counts, logits = [], []
        for i in range(0, len(images), batch):
            prob, cls = self._outputs(images[i : i + batch])
            counts += [blob_count(p)[0] for p in prob]
            logits.append(cls)
        cat = np.concatenate(logits) if logits else np.zeros((0, len(ROCK_CLASSES)))
        return np.asarray(counts), cat.astype(np.float64)

    def predict_batch(self, images: NDArray[np.uint8], batch: int = 128) -> NDArray[np.float64]:
        """(N, 128, 128, 3) uint8 images -> (N, K) probabilities."""
        counts, logits = self.counts(images, batch)
        if len(counts) == 0:
            return np.zeros((0, len(self.classes)))
        return np.stack(
            [decide(c, z, self.threshold, self.scale) for c, z in zip(counts, logits, strict=True)]
        )
