"""Where batch-1 classification time goes, stage by stage, before and after issue 33.

Run from the repository root: ``python docs/results/bench-perception/breakdown.py``. On the
bench's balanced held-out views (worlds 1000-1003), one thread, every stage timed on every image
in turn (so load drifts hit all stages alike), three passes; medians [ms]. The "before" stages
are the code as it was (the module path; `blob_count` and the CAMs as
tests/unit/test_perception_model.py keeps them for the identity test). The profiler's self times
split the forward pass into convolution kernels and the rest.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, "tests/unit")  # the reference (pre-issue-33) blob count of the tests

from test_perception_model import _reference_blob_count

from services.perception.model import to_tensor
from services.perception.registry import load_classifier
from services.perception.rockseg import SegClassifier, _scaled, blob_count, decide
from services.perception.training import dataset

CONV_KERNELS = ("aten::mkldnn_convolution", "aten::_slow_conv2d_forward")


def main() -> dict[str, object]:
    torch.set_num_threads(1)
    clf = load_classifier()
    assert isinstance(clf, SegClassifier)
    images = dataset.load_views([1000, 1001, 1002, 1003]).balanced(0).images
    probs = [clf.outputs1(im)[0] for im in images]
    logits = [clf.outputs1(im)[1] for im in images]
    xs = [_scaled(im) for im in images]

    def forward_modules(i: int) -> None:
        with torch.inference_mode():
            clf.net(xs[i])

    def forward_flat(i: int) -> None:
        with torch.inference_mode():
            clf.forward1(xs[i])

    def cams_before(i: int) -> None:
        p = probs[i]
        rock = np.where(_reference_blob_count(p)[1], p, 0.0).astype(np.float32)
        np.stack([rock, rock, 1.0 - p]).astype(np.float32)

    def cams_after(i: int) -> None:
        p = probs[i]
        cam = np.zeros((3, *p.shape), np.float32)
        np.copyto(cam[0], p, where=blob_count(p)[1])
        cam[1] = cam[0]
        np.subtract(1.0, p, out=cam[2])

    stages: dict[str, Callable[[int], object]] = {
        "scale, before (to_tensor + channels_last)": lambda i: to_tensor(images[i]).contiguous(
            memory_format=torch.channels_last
        ),
        "scale, after (_scaled)": lambda i: _scaled(images[i]),
        "forward, before (fused net through its modules)": forward_modules,
        "forward, after (rockseg._Forward)": forward_flat,
        "blob_count, before": lambda i: _reference_blob_count(probs[i]),
        "blob_count, after": lambda i: blob_count(probs[i]),
        "decide": lambda i: decide(0.0, logits[i], clf.threshold, clf.scale),
        "blob_count + CAMs, before": cams_before,
        "blob_count + CAMs, after": cams_after,
        "predict, after (all of it)": lambda i: clf.predict(images[i]),
    }
    times: dict[str, list[float]] = {k: [] for k in stages}
    for _ in range(3):
        for i in range(len(images)):
            for name, stage in stages.items():
                t0 = time.perf_counter()
                stage(i)
                times[name].append(time.perf_counter() - t0)
    out: dict[str, object] = {k: round(float(np.median(v)) * 1e3, 4) for k, v in times.items()}
    with torch.inference_mode(), profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(100):
            clf.forward1(xs[i % len(xs)])
    events = prof.key_averages()

    def per_forward_ms(keys: tuple[str, ...] | None) -> float:
        us = sum(e.self_cpu_time_total for e in events if keys is None or e.key in keys)
        return round(us / 100 / 1e3, 4)

    out["profiler: conv kernels per forward [ms]"] = per_forward_ms(CONV_KERNELS)
    out["profiler: of which torch's im2col+gemm path (batch-1 maps < 20480 values) [ms]"] = (
        per_forward_ms(("aten::_slow_conv2d_forward",))
    )
    out["profiler: all ATen self time per forward [ms]"] = per_forward_ms(None)
    out["load_avg"] = os.getloadavg()
    out["images"] = len(images)
    return out


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
