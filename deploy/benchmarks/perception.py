"""Perception benchmark: the service's classifier against onnxruntime running the same weights.

``run()`` loads the committed weights (`registry.load_classifier`, what the service loads),
exports the inference network (BatchNorm folded, `rockseg._fused`) to ONNX with
``torch.onnx.export`` and, in the same run, on one thread each (the service's setting), over
the balanced held-out views of world seeds 1000-1003 (1000 with ``--quick``; rendered into the
perception cache if not there yet, ~15 s per world):

- ``torch_predict_ms_p50``: `SegClassifier.predict` (scaling, forward pass, blob count,
  decision): the service's batch-1 classification;
- ``torch_forward_ms_p50``: its forward pass (`SegClassifier.outputs1`, the fused network as
  flat ATen calls) and, beside it, ``torch_module_forward_ms_p50``: the same network through
  its ``nn.Module`` calls (`SegClassifier._outputs`, what ``predict`` ran before issue 33),
  with the number of images on which the two are not bit-identical (``forward_bits_differ``,
  0 by construction);
- ``onnxruntime_predict_ms_p50``: the same steps with the forward pass in onnxruntime
  (``ORT_ENABLE_ALL``, CPU provider);
- the forward passes alone, and how far the outputs are apart: max |mask probability
  difference|, max |probability difference|, and the share of images whose label agrees.

Ratio (issue 18): torch / onnxruntime batch-1 p50 <= 1.2. Without ``--quick`` the held-out
evaluation (`services.perception.training.evaluate`: accuracy, localisation) is added under
details. Needs the ``bench`` extra (onnx, onnxruntime, onnxscript).
"""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from deploy.benchmarks.report import ratio, report

SEEDS = list(range(1000, 1004))


def _session(path: Path) -> Any:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


def _export(net: Any, path: Path) -> str:
    """ONNX export of ``net``; returns which exporter wrote it."""
    import torch

    # the exporter's chatter (torchvision ops it skips, pytree deprecations) is not ours
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", category=FutureWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)

    x = torch.zeros(1, 3, 128, 128).contiguous(memory_format=torch.channels_last)
    inputs, outputs = ["x"], ["mask", "cls"]
    try:
        import onnxscript  # noqa: F401  (the torch.export-based exporter needs it)
    except ModuleNotFoundError:
        torch.onnx.export(net, (x,), str(path), dynamo=False, input_names=inputs,
                          output_names=outputs)
        return "torchscript (legacy; onnxscript not installed)"
    torch.onnx.export(net, (x,), str(path), dynamo=True, verbose=False, input_names=inputs,
                      output_names=outputs)
    return f"torch.export (torch {torch.__version__})"


def compare(images: np.ndarray) -> dict[str, Any]:
    """Torch against onnxruntime on ``images`` (N, 128, 128, 3) uint8; module docstring."""
    import onnxruntime as ort
    import torch

    from services.perception.model import to_tensor
    from services.perception.registry import load_classifier
    from services.perception.rockseg import SegClassifier, blob_count, decide

    torch.set_num_threads(1)
    clf = load_classifier()
    if not isinstance(clf, SegClassifier):  # its fused net, decision settings and forward pass
        raise TypeError("the perception benchmark measures a SegClassifier (rockseg); the "
                        f"weights load a {type(clf).__name__}")
    with tempfile.TemporaryDirectory(prefix="bl_eto_onnx_") as tmp:
        path = Path(tmp) / "rockseg.onnx"
        exporter = _export(clf.net, path)
        session = _session(path)
        onnx_bytes = path.stat().st_size

    def ort_forward(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = to_tensor(rgb).numpy()
        mask, cls = session.run(None, {"x": x})
        return 1.0 / (1.0 + np.exp(-mask[:, 0])), cls

    def ort_predict(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        prob, cls = ort_forward(rgb)
        count, _ = blob_count(prob[0])
        return decide(count, cls[0], clf.threshold, clf.scale), prob[0]

    for im in images[:10]:  # warm-up
        clf.predict(im)
        ort_predict(im)
    t_ms, o_ms, tf_ms, of_ms, tm_ms = [], [], [], [], []
    mask_diff = prob_diff = 0.0
    agree = bits_differ = 0
    for k, im in enumerate(images):
        # alternate which runtime goes first, so neither always finds the caches warm
        order = (0, 1) if k % 2 == 0 else (1, 0)
        for which in order:
            t0 = time.perf_counter()
            if which == 0:
                pred = clf.predict(im)
                t_ms.append((time.perf_counter() - t0) * 1e3)
            else:
                probs, mask = ort_predict(im)
                o_ms.append((time.perf_counter() - t0) * 1e3)
        mask_diff = max(mask_diff, float(np.abs(pred.rockness - mask).max()))
        prob_diff = max(prob_diff, float(np.abs(pred.probabilities - probs).max()))
        agree += int(np.argmax(probs) == np.argmax(pred.probabilities))
        t0 = time.perf_counter()
        fast = clf.outputs1(im)
        tf_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        module = clf._outputs(im)
        tm_ms.append((time.perf_counter() - t0) * 1e3)
        bits_differ += int(
            fast[0].tobytes() != module[0][0].tobytes()
            or fast[1].tobytes() != module[1][0].tobytes()
        )
        t0 = time.perf_counter()
        ort_forward(im)
        of_ms.append((time.perf_counter() - t0) * 1e3)
    return {
        "images": len(images),
        "exporter": exporter,
        "onnx_bytes": onnx_bytes,
        "onnxruntime_version": ort.__version__,
        "torch_version": torch.__version__,
        "threads": 1,
        "torch_predict_ms_p50": float(np.median(t_ms)),
        "onnxruntime_predict_ms_p50": float(np.median(o_ms)),
        "torch_forward_ms_p50": float(np.median(tf_ms)),
        "onnxruntime_forward_ms_p50": float(np.median(of_ms)),
        "torch_module_forward_ms_p50": float(np.median(tm_ms)),
        "forward_bits_differ": bits_differ,
        "max_abs_mask_probability_diff": mask_diff,
        "max_abs_class_probability_diff": prob_diff,
        "label_agreement": agree / len(images),
    }


def run(argv: list[str] | None = None) -> dict:
    flags = set(argv or [])
    if flags - {"--quick"}:
        raise SystemExit(f"bench perception: unknown options {sorted(flags)} (--quick)")
    quick = "--quick" in flags
    from services.perception.training import dataset

    seeds = SEEDS[:1] if quick else SEEDS
    print(f"bench perception: views of worlds {seeds} ...", file=sys.stderr, flush=True)
    views = dataset.load_views(seeds).balanced(0)
    cmp = compare(views.images)
    figures = {
        "torch_predict_ms_p50": cmp["torch_predict_ms_p50"],
        "torch_forward_ms_p50": cmp["torch_forward_ms_p50"],
        "torch_module_forward_ms_p50": cmp["torch_module_forward_ms_p50"],
        "forward_bits_differ": cmp["forward_bits_differ"],
        "label_agreement_with_onnxruntime": cmp["label_agreement"],
        "max_abs_class_probability_diff": cmp["max_abs_class_probability_diff"],
    }
    raw = {
        "onnxruntime_predict_ms_p50": cmp["onnxruntime_predict_ms_p50"],
        "onnxruntime_forward_ms_p50": cmp["onnxruntime_forward_ms_p50"],
    }
    ratios = {
        "torch_predict_over_onnxruntime": ratio(
            cmp["torch_predict_ms_p50"], cmp["onnxruntime_predict_ms_p50"], "<= 1.2"
        ),
        "torch_forward_over_onnxruntime": ratio(
            cmp["torch_forward_ms_p50"], cmp["onnxruntime_forward_ms_p50"], "<= 1.2"
        ),
        "torch_module_forward_over_onnxruntime": ratio(
            cmp["torch_module_forward_ms_p50"], cmp["onnxruntime_forward_ms_p50"], "<= 1.2"
        ),
    }
    details: dict[str, Any] = {"seeds": seeds, "comparison": cmp, "load_avg": os.getloadavg()}
    if not quick:
        from services.perception.training.evaluate import evaluate

        details["evaluate"] = evaluate(SEEDS)
        figures["accuracy"] = details["evaluate"].get("accuracy")
        figures["latency_ms_p50_evaluate"] = details["evaluate"].get("latency_ms_p50")
    details["targets"] = {"accuracy": ">= 0.98"}
    return report("perception", figures, raw, ratios, details)


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1:]), default=float))
