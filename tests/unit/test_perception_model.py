"""The rock classifiers (RockNet, RockSeg): shapes, seeded reproducibility, learning on a tiny
set, the model registry and its weights metadata checks."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from services.perception.model import CLASSES, n_parameters, to_tensor
from services.perception.registry import (
    MODELS,
    WEIGHTS_DIR,
    WeightsMismatchError,
    load_classifier,
    save_weights,
)
from services.perception.rocknet import INPUT_SIZE, Classifier, build_model
from services.perception.training.fit import TrainConfig
from services.perception.training.rocknet import accuracy, train_model


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _toy_images(n_per_class: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Ochre noise, plus a dark speckled blob (igneous) or a light striped blob (sedimentary)."""
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:INPUT_SIZE, 0:INPUT_SIZE]
    xs, ys = [], []
    for k in range(3):
        for _ in range(n_per_class):
            img = rng.normal([160, 110, 80], 12, (INPUT_SIZE, INPUT_SIZE, 3))
            if k < 2:
                cu, cv = rng.uniform(8, 56, 2)
                r = rng.uniform(6, 14)
                blob = (uu - cu) ** 2 + (vv - cv) ** 2 < r**2
                if k == 0:
                    img[blob] = rng.normal(70, 15, (blob.sum(), 1))
                else:
                    stripes = 175 + 30 * np.sign(np.sin(vv[blob] / 2.0))[:, None]
                    img[blob] = stripes * np.array([1.0, 0.85, 0.65])
            xs.append(np.clip(img, 0, 255).astype(np.uint8))
            ys.append(k)
    return np.stack(xs), np.array(ys, np.int64)


def test_model_shapes_and_size():
    model = build_model(0).eval()
    assert 20_000 <= n_parameters(model) <= 50_000
    x = to_tensor(np.zeros((2, INPUT_SIZE, INPUT_SIZE, 3), np.uint8))
    assert x.shape == (2, 3, INPUT_SIZE, INPUT_SIZE) and x.dtype == torch.float32
    with torch.inference_mode():
        logits = model(x)
        logits_cam, cam = model.forward_cam(x)
    assert logits.shape == (2, len(CLASSES))
    assert cam.shape == (2, len(CLASSES), INPUT_SIZE // 8, INPUT_SIZE // 8)
    torch.testing.assert_close(logits, logits_cam, rtol=1e-5, atol=1e-5)  # CAM mean = logit


def test_predict_accepts_a_full_size_capture():
    clf = Classifier(build_model(0), {"input_size": INPUT_SIZE, "classes": list(CLASSES)})
    pred = clf.predict(np.full((128, 128, 3), 120, np.uint8))
    assert pred.probabilities.shape == (3,) and pred.probabilities.sum() == pytest.approx(1.0)
    assert pred.label in CLASSES and pred.cam.shape == (3, 8, 8) and pred.inference_ms > 0


def test_same_seed_same_weights_and_outputs_different_seed_differs():
    a, b, c = build_model(7), build_model(7), build_model(8)
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(pa, pb), name
    assert not torch.equal(a.head.weight, c.head.weight)
    x, _ = _toy_images(2, seed=1)
    with torch.inference_mode():
        assert torch.equal(a.eval()(to_tensor(x)), b.eval()(to_tensor(x)))


def test_training_is_reproducible_and_beats_chance():
    train_x, train_y = _toy_images(64, seed=1)
    val_x, val_y = _toy_images(24, seed=2)
    cfg = TrainConfig(seed=3, epochs=4, batch_size=32, lr=5e-3, threads=1)
    before = accuracy(build_model(cfg.seed), val_x, val_y)
    model, history = train_model(train_x, train_y, val_x, val_y, cfg)
    after = accuracy(model, val_x, val_y)
    assert after > 0.6 and after > before, (before, history)
    again, _ = train_model(train_x, train_y, val_x, val_y, cfg)
    for pa, pb in zip(model.state_dict().values(), again.state_dict().values(), strict=True):
        assert torch.equal(pa, pb)


def test_weights_round_trip_and_mismatches_are_refused(tmp_path: Path):
    model = build_model(0).eval()
    save_weights(tmp_path, model, {"input_size": INPUT_SIZE, "train_world_seeds": [0, 1]})
    clf = load_classifier(tmp_path, input_size=INPUT_SIZE)
    x, _ = _toy_images(1, seed=4)
    with torch.inference_mode():
        assert torch.equal(clf.model(to_tensor(x)), model(to_tensor(x)))
    with pytest.raises(WeightsMismatchError, match="input size"):
        load_classifier(tmp_path, input_size=96)

    meta_path = tmp_path / "rocknet.json"  # named after the model
    meta = json.loads(meta_path.read_text())
    for key, value, match in [
        ("architecture_hash", "0123456789abcdef", "architecture hash"),
        ("classes", ["sedimentary", "igneous", "background"], "class order"),
        ("weights_sha256", "0" * 64, "sha256"),
    ]:
        bad = tmp_path / key
        bad.mkdir()
        shutil.copy(tmp_path / "rocknet.pt", bad / "rocknet.pt")
        (bad / "rocknet.json").write_text(json.dumps({**meta, key: value}))
        with pytest.raises(WeightsMismatchError, match=match):
            load_classifier(bad)
    with pytest.raises(FileNotFoundError):
        load_classifier(tmp_path / "missing")


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_registered_model_round_trips_under_its_own_name(name: str, tmp_path: Path):
    spec = MODELS[name]
    size = 64 if name == "rocknet" else 128
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        net = spec.network(spec.architecture(size)).eval()
    save_weights(tmp_path, net, {"input_size": size})
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{name}.json", f"{name}.pt"]
    clf = load_classifier(tmp_path)
    assert type(clf.model) is type(net) and clf.input_size == size
    assert clf.metadata["architecture"]["name"] == name
    x = to_tensor(np.full((1, size, size, 3), 90, np.uint8))
    with torch.inference_mode():
        for a, b in zip(torch.atleast_1d(clf.model(x)), torch.atleast_1d(net(x)), strict=True):
            assert torch.equal(a, b)
    assert clf.predict(np.full((128, 128, 3), 90, np.uint8)).label in CLASSES


def test_registry_refuses_unknown_models_and_ambiguous_directories(tmp_path: Path):
    save_weights(tmp_path, build_model(0), {"input_size": INPUT_SIZE})
    meta = json.loads((tmp_path / "rocknet.json").read_text())
    unknown = tmp_path / "unknown"
    unknown.mkdir()
    shutil.copy(tmp_path / "rocknet.pt", unknown / "rocknet.pt")
    (unknown / "rocknet.json").write_text(json.dumps({**meta, "architecture": {"name": "vgg"}}))
    with pytest.raises(WeightsMismatchError, match="unknown model 'vgg'"):
        load_classifier(unknown)
    from services.perception.rockseg import build_seg_model

    save_weights(tmp_path, build_seg_model(0), {"input_size": 128})  # a second model beside
    with pytest.raises(WeightsMismatchError, match="several models"):
        load_classifier(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"rockseg\.json"):
        load_classifier(tmp_path / "unknown" / "empty")


def test_weights_under_the_old_file_name_still_load(tmp_path: Path):
    """Before the registry every model was saved as rocknet.pt / rocknet.json; the metadata's
    architecture name, not the file name, picks the model."""
    from services.perception.rockseg import SegClassifier, build_seg_model

    save_weights(tmp_path, build_seg_model(0), {"input_size": 128})
    meta = json.loads((tmp_path / "rockseg.json").read_text())
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(tmp_path / "rockseg.pt", old / "rocknet.pt")
    (old / "rocknet.json").write_text(json.dumps({**meta, "weights_file": "rocknet.pt"}))
    assert isinstance(load_classifier(old), SegClassifier)


def test_committed_weights_load_and_match_the_model():
    clf = load_classifier(WEIGHTS_DIR)
    meta = clf.metadata
    assert meta["architecture"]["name"] == "rockseg" and clf.input_size == 128
    assert tuple(meta["classes"]) == CLASSES
    assert all(s < 1000 for s in meta["train_world_seeds"] + meta["val_world_seeds"])
    assert not set(meta["train_world_seeds"]) & set(meta["val_world_seeds"])
    assert (WEIGHTS_DIR / "rockseg.pt").stat().st_size < 5_000_000
    assert sorted(p.name for p in WEIGHTS_DIR.iterdir()) == ["rockseg.json", "rockseg.pt"]


def test_split_seed_checks():
    from services.perception.training.dataset import (
        check_split_seeds,
        check_texture_disjoint,
        parse_seeds,
    )

    assert parse_seeds("0-3,7, 10-11") == [0, 1, 2, 3, 7, 10, 11]
    check_split_seeds({"train": [0, 1], "val": [900], "test": [1000, 1001]})
    with pytest.raises(ValueError, match="reserved"):
        check_split_seeds({"train": [0, 1000]})
    with pytest.raises(ValueError, match=">= 1000"):
        check_split_seeds({"test": [999]})
    with pytest.raises(ValueError, match="share world seeds"):
        check_split_seeds({"train": [0, 1], "val": [1, 2]})
    check_texture_disjoint({"train": [5, 6], "val": [7]})
    with pytest.raises(ValueError, match="texture seeds"):
        check_texture_disjoint({"train": [5, 6], "test": [6]})


def test_rendered_views_follow_the_labelling_rule(tmp_path: Path):
    from services.perception.training import dataset
    from sim_bridge.labels import MIN_VISIBLE_PIXELS

    cfg = dataset.DatasetConfig(full_views_per_rock=1, edge_views_per_rock=0, background_views=3)
    views = dataset.load_views([7], tmp_path, size=INPUT_SIZE, cfg=cfg)
    n = len(views)
    assert n >= 20 and views.images.shape == (n, INPUT_SIZE, INPUT_SIZE, 3)
    rock = views.labels != CLASSES.index("background")
    assert rock.any() and (~rock).any()
    assert np.all(views.visible[rock] >= MIN_VISIBLE_PIXELS) and np.all(views.rock_id[rock] >= 0)
    assert np.all(views.max_rock_px[~rock] < MIN_VISIBLE_PIXELS)
    assert np.all(np.isfinite(views.rock_ground[rock])) and views.texture_seeds.size > 0
    assert np.all(np.abs(views.yaw) <= np.radians(135))
    again = dataset.load_views([7], tmp_path, size=INPUT_SIZE, cfg=cfg)  # from the cache
    assert np.array_equal(again.images, views.images)
    assert len(list(tmp_path.rglob("*.npz"))) == 1


def test_camera_option_keeps_the_default_key_and_keys_other_cameras_apart():
    from services.perception.training import dataset
    from sim_bridge.simulation import SimConfig

    default = dataset.DatasetConfig()
    # the fields of the config before the camera option: the default's dump, the key's and the
    # weights metadata's "dataset_config", holds exactly these
    before = {
        "full_views_per_rock", "edge_views_per_rock", "background_views", "distance_m",
        "pitch_deg", "background_pitch_deg", "yaw_deg", "centre_offset", "edge_offset",
        "rover_clearance_m",
    }  # fmt: skip
    assert set(default.describe()) == before
    assert default.sim_config() == SimConfig() and default.camera_overrides() == {}
    key = dataset.dataset_key(default)
    assert dataset.dataset_key(dataset.DatasetConfig(vfov_deg=SimConfig().vfov_deg)) == key
    others = {
        dataset.dataset_key(dataset.DatasetConfig(vfov_deg=60.0)),
        dataset.dataset_key(dataset.DatasetConfig(vfov_deg=90.0)),
        dataset.dataset_key(dataset.DatasetConfig(mast_height_m=0.94)),
    }
    assert len(others) == 3 and key not in others
    wide = dataset.DatasetConfig(vfov_deg=90.0)
    assert wide.sim_config().vfov_deg == 90.0 and wide.describe()["vfov_deg"] == 90.0
    with pytest.raises(ValueError):
        dataset.DatasetConfig(vfov_deg=150.0)


# --------------------------------------------------------------------------------------------
# The segmentation model (rockseg.py): mask, blob count, the rule's decision


def _toy_seg(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """128x128 ochre noise with a dark disc of random size (rock when >= 150 px) and its mask."""
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:128, 0:128]
    xs, ms, ys = [], [], []
    for i in range(n):
        img = rng.normal([160, 110, 80], 10, (128, 128, 3))
        r = rng.uniform(3.0, 14.0)
        cu, cv = rng.uniform(20, 108, 2)
        mask = (uu + 0.5 - cu) ** 2 + (vv + 0.5 - cv) ** 2 < r**2
        img[mask] = rng.normal(70, 12, (mask.sum(), 1)) if i % 2 else (190, 175, 140)
        xs.append(np.clip(img, 0, 255).astype(np.uint8))
        ms.append(mask)
        ys.append(i % 2 if mask.sum() >= 150 else CLASSES.index("background"))
    return np.stack(xs), np.stack(ms), np.array(ys, np.int64)


def test_seg_model_shapes_size_and_fused_inference():
    from services.perception.rockseg import SegClassifier, build_seg_model

    model = build_seg_model(0).eval()
    assert 50_000 <= n_parameters(model) <= 200_000
    x = to_tensor(np.zeros((2, 128, 128, 3), np.uint8))
    with torch.inference_mode():
        mask, cls = model(x)
    assert mask.shape == (2, 1, 128, 128) and cls.shape == (2, 2)
    clf = SegClassifier(model, {"input_size": 128, "classes": list(CLASSES)})
    with torch.inference_mode():
        fused_mask, fused_cls = clf.net(x)
    torch.testing.assert_close(fused_mask, mask, rtol=1e-4, atol=1e-4)  # BN folded
    torch.testing.assert_close(fused_cls, cls, rtol=1e-4, atol=1e-4)
    pred = clf.predict(np.full((128, 128, 3), 120, np.uint8))
    assert pred.probabilities.sum() == pytest.approx(1.0) and pred.label in CLASSES
    assert pred.cam.shape == (3, 128, 128) and pred.inference_ms > 0


def test_blob_count_takes_the_largest_blob_and_decide_applies_the_rule():
    from services.perception.rockseg import blob_count, decide
    from services.perception.training.rockseg import calibrate_threshold

    prob = np.zeros((128, 128), np.float32)
    prob[10:20, 10:20] = 0.9  # 100 px at 0.9: the larger blob, soft count 90
    prob[60:65, 60:70] = 0.8  # 50 px, separate
    count, blob = blob_count(prob)
    assert count == pytest.approx(90.0, abs=1e-3) and blob[15, 15] and not blob[62, 65]
    assert blob_count(np.zeros((128, 128)))[0] == 0.0
    bg = CLASSES.index("background")
    p = decide(200.0, np.array([2.0, 0.0]), 150.0, 10.0)
    assert p.sum() == pytest.approx(1.0) and int(np.argmax(p)) == CLASSES.index("igneous")
    assert int(np.argmax(decide(120.0, np.array([2.0, 0.0]), 150.0, 10.0))) == bg
    counts = np.array([50.0, 120.0, 160.0, 300.0])
    labels = np.array([bg, bg, 0, 1])
    t = calibrate_threshold(counts, labels)
    assert 120.0 < t <= 160.0


def test_seg_training_is_reproducible_and_learns_the_count():
    from services.perception.rockseg import SegClassifier
    from services.perception.training.rockseg import rule_accuracy, train_seg_model

    x, m, y = _toy_seg(96, seed=1)
    vx, _, vy = _toy_seg(32, seed=2)
    cfg = TrainConfig(seed=3, epochs=10, batch_size=16, lr=4e-3, threads=1, input_size=128)
    model, history = train_seg_model(x, m, y, vx, vy, cfg)
    clf = SegClassifier(model, {"input_size": 128, "classes": list(CLASSES)})
    counts, logits = clf.counts(vx)
    assert rule_accuracy(counts, logits, vy, 150.0) > 0.6, history
    again, _ = train_seg_model(x, m, y, vx, vy, cfg)
    for pa, pb in zip(model.state_dict().values(), again.state_dict().values(), strict=True):
        assert torch.equal(pa, pb)


def test_seg_sedimentary_pixel_weight_acts_on_sedimentary_images_only():
    from services.perception.training.rockseg import SegLoss, train_seg_model

    x, m, y = _toy_seg(32, seed=4)
    cfg = TrainConfig(seed=1, epochs=1, batch_size=16, threads=1, input_size=128, bn_images=32)

    def trained(labels: np.ndarray, weight: float) -> list[torch.Tensor]:
        loss = SegLoss(sedimentary_pixels=weight)
        model, _ = train_seg_model(x, m, labels, None, None, cfg, loss)
        return list(model.state_dict().values())

    no_sed = np.where(y == CLASSES.index("sedimentary"), CLASSES.index("igneous"), y)
    same = zip(trained(no_sed, 1.0), trained(no_sed, 3.0), strict=True)
    assert all(torch.equal(a, b) for a, b in same)
    assert (y == CLASSES.index("sedimentary")).any()
    changed = zip(trained(y, 1.0), trained(y, 3.0), strict=True)
    assert not all(torch.equal(a, b) for a, b in changed)


def test_seg_weights_round_trip_and_mismatch_is_refused(tmp_path: Path):
    from services.perception.rockseg import SegClassifier, build_seg_model

    model = build_seg_model(0).eval()
    save_weights(tmp_path, model, {"input_size": 128, "count_threshold": 148.0})
    clf = load_classifier(tmp_path)
    assert isinstance(clf, SegClassifier) and clf.threshold == 148.0
    x = to_tensor(_toy_seg(1, seed=4)[0])
    with torch.inference_mode():
        assert torch.equal(clf.model(x)[0], model(x)[0])
    meta = json.loads((tmp_path / "rockseg.json").read_text())
    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copy(tmp_path / "rockseg.pt", bad / "rockseg.pt")
    (bad / "rockseg.json").write_text(json.dumps({**meta, "architecture_hash": "0" * 16}))
    with pytest.raises(WeightsMismatchError, match="architecture hash"):
        load_classifier(bad)
    rocknet = {**meta, "architecture": {"name": "rocknet"}}  # seg weights, CNN metadata
    (bad / "rockseg.json").write_text(json.dumps(rocknet))
    with pytest.raises(WeightsMismatchError):
        load_classifier(bad)


# --------------------------------------------------------------------------------------------
# Batch-1 inference (issue 33): `SegClassifier.predict` against the module path it replaced


def _reference_blob_count(prob: np.ndarray) -> tuple[float, np.ndarray]:
    """`rockseg.blob_count` as it was before issue 33 (every label's soft count, copies)."""
    import cv2

    hard = (prob > 0.5).astype(np.uint8)
    n, lab = cv2.connectedComponents(hard, connectivity=8)
    if n <= 1:
        return 0.0, np.zeros(prob.shape, bool)
    sums = np.bincount(lab.ravel(), weights=prob.ravel(), minlength=n)
    sums[0] = -1.0
    k = int(np.argmax(sums))
    blob = cv2.dilate((lab == k).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    return float(prob[blob].sum()), blob


def _reference_predict(clf, rgb: np.ndarray, net: torch.nn.Module | None = None) -> tuple:
    """`SegClassifier.predict` before issue 33: the fused net through its modules, the numpy
    steps as they were. Returns what `_bits` returns, and the number of predicted blobs."""
    import cv2

    from services.perception.rockseg import decide

    with torch.inference_mode():
        x = to_tensor(rgb).contiguous(memory_format=torch.channels_last)
        mask, cls = (net or clf.net)(x)
        prob, logits = torch.sigmoid(mask[:, 0]).numpy(), cls.numpy()
    count, blob = _reference_blob_count(prob[0])
    probs = decide(count, logits[0], clf.threshold, clf.scale)
    k = int(np.argmax(probs))
    rock_map = np.where(blob, prob[0], 0.0).astype(np.float32)
    cam = np.stack([rock_map, rock_map, 1.0 - prob[0]]).astype(np.float32)
    n_blobs = cv2.connectedComponents((prob[0] > 0.5).astype(np.uint8), connectivity=8)[0] - 1
    bits = (probs.tobytes(), clf.classes[k], float(probs[k]), cam.dtype, cam.shape,
            cam.tobytes(), prob[0].tobytes())  # fmt: skip
    return bits, n_blobs


def _bits(pred) -> tuple:
    """Every output of a `Prediction` but its timing, as bytes where it is an array."""
    cam = pred.cam
    return (pred.probabilities.tobytes(), pred.label, pred.confidence, cam.dtype, cam.shape,
            cam.tobytes(), pred.rockness.tobytes())  # fmt: skip


def _fast_path_images() -> np.ndarray:
    """Captures that give the committed model no blob, one, two and many: smooth ochre ground
    with 0-2 dark discs at three noise levels, the noisy toy discs, and uniform noise."""
    rng = np.random.default_rng(11)
    vv, uu = np.mgrid[0:128, 0:128]
    out = []
    for noise in (0.0, 2.0, 5.0):
        for n_discs in range(3):
            img = rng.normal([160, 110, 80], noise, (128, 128, 3))
            for d in range(n_discs):
                r = rng.uniform(7.0, 12.0)
                disc = (uu - 40 - 50 * d) ** 2 + (vv - rng.uniform(40, 88)) ** 2 < r * r
                img[disc] = (60, 55, 50)
            out.append(np.clip(img, 0, 255).astype(np.uint8))
    out += list(_toy_seg(8, seed=5)[0])
    out += list(rng.integers(0, 256, (3, 128, 128, 3), dtype=np.uint8))
    return np.stack(out)


def test_scaling_is_to_tensor_bit_for_bit():
    from services.perception.rockseg import _scaled

    every_byte = np.resize(np.arange(256, dtype=np.uint8), (128, 128, 3))
    ref = to_tensor(every_byte).contiguous(memory_format=torch.channels_last)
    fast = _scaled(every_byte)
    assert fast.dtype == ref.dtype and fast.stride()[1:] == ref.stride()[1:]  # batch of 1
    assert torch.equal(fast, ref) and fast.view(torch.int32).equal(ref.view(torch.int32))


def test_predict_is_the_module_path_bit_for_bit_on_the_committed_weights():
    """Labels, probabilities, confidence, CAMs (what `localise` projects) and the rock map of
    the flat forward pass and the leaner numpy steps are the module path's, byte for byte,
    on captures with no blob, one blob and several (every branch of `blob_count`)."""
    clf = load_classifier(WEIGHTS_DIR)
    n_blobs, labels = set(), set()
    for rgb in _fast_path_images():
        ref, n = _reference_predict(clf, rgb)
        pred = clf.predict(rgb)
        assert _bits(pred) == ref
        n_blobs.add(min(n, 2))
        labels.add(pred.label)
    assert n_blobs == {0, 1, 2}, n_blobs  # none, one (the shortcut), several (the soft counts)
    assert "background" in labels and labels - {"background"}


def test_predict_is_the_module_path_bit_for_bit_on_other_weights():
    from services.perception.rockseg import SegClassifier, build_seg_model

    for seed in (0, 1):
        clf = SegClassifier(build_seg_model(seed), {"input_size": 128, "classes": list(CLASSES)})
        for rgb in _fast_path_images()[::3]:
            assert _bits(clf.predict(rgb)) == _reference_predict(clf, rgb)[0]


def test_the_bit_comparison_tells_a_merely_close_network_apart():
    """The control: the same network with its BatchNorm not folded (`clf.model`) agrees to
    ~1e-5 but not bit for bit, and the comparison above says so."""
    clf = load_classifier(WEIGHTS_DIR)
    images = _fast_path_images()
    differ = [_bits(clf.predict(im)) != _reference_predict(clf, im, clf.model)[0] for im in images]
    assert any(differ)
