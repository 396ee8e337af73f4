"""Crop verifier: crop geometry, a smoke fit and export, and the detector wiring (rescoring, missing files)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from services.camera.detector import OnnxDetector
from services.camera.verifier import (
    CropVerifier,
    VerifierError,
    box_targets,
    crop_boxes,
    refine_boxes,
    shape_features,
)

MODELS = Path(__file__).resolve().parents[2] / "deploy" / "models"
DETECTOR = MODELS / "uavfuse-yolov3-tiny-int8.onnx"


def test_crop_is_centred_on_the_box_and_scaled_by_context():
    img = np.zeros((200, 300, 3), np.uint8)
    img[90:110, 140:160] = 255  # a 20 px square centred at (150, 100)
    c = crop_boxes(img, np.array([[140.0, 90.0, 160.0, 110.0]]), size_px=64, context=2.0, min_side_px=8)[0]
    # side 40 px -> 64 px: the square fills the middle half of the crop
    assert c[24:40, 24:40].min() == 255
    assert c[:14].max() == 0 and c[50:].max() == 0
    # a small box is cropped at least min_side_px wide (more context, same centre)
    c2 = crop_boxes(img, np.array([[148.0, 98.0, 152.0, 102.0]]), size_px=64, context=2.0, min_side_px=40)[0]
    assert np.array_equal(c2 > 128, c > 128)
    # a box at the frame's edge replicates the border instead of reading outside
    c3 = crop_boxes(img, np.array([[-10.0, -10.0, 10.0, 10.0]]))
    assert c3.shape == (1, 64, 64, 3)


def test_shape_features_are_log_height_and_aspect():
    f = shape_features(np.array([[0, 0, 64, 32], [10, 10, 10, 10]], float))
    assert np.allclose(f[0], [0.0, np.log(2.0)])
    assert np.allclose(f[1], [np.log(1 / 32), 0.0])  # degenerate boxes are clamped to 1 px


def test_refine_boxes_inverts_the_box_targets():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 500, (50, 2))
    boxes = np.column_stack([xy, xy + rng.uniform(4, 80, (50, 2))])
    cxy = 0.5 * (boxes[:, :2] + boxes[:, 2:]) + rng.normal(0, 3, (50, 2))
    wh = (boxes[:, 2:] - boxes[:, :2]) * np.exp(rng.uniform(-0.9, 0.9, (50, 2)))  # within MAX_LOG_RATIO
    labels = np.column_stack([cxy - wh / 2, cxy + wh / 2])
    np.testing.assert_allclose(refine_boxes(boxes, box_targets(boxes, labels)), labels, atol=1e-3)
    # a wild size term is held to e^+-1 of the box; zero terms leave it where it was
    wild = refine_boxes(boxes[:1], np.array([[0.0, 0.0, 5.0, -5.0]]))[0]
    w, h = boxes[0, 2] - boxes[0, 0], boxes[0, 3] - boxes[0, 1]
    assert np.isclose(wild[2] - wild[0], w * np.e) and np.isclose(wild[3] - wild[1], h / np.e)
    np.testing.assert_allclose(refine_boxes(boxes, np.zeros((50, 4))), boxes)


def _tiny_cache(root: Path, n: int = 6) -> Path:
    rng = np.random.default_rng(0)
    frames = np.full((n, 512, 640, 3), 200, np.uint8)
    recs = []
    for k in range(n):
        frames[k] = np.clip(frames[k] + rng.normal(0, 4, frames[k].shape), 0, 255)
        x, y = 100 + 60 * k, 150 + 20 * k
        frames[k, y:y + 24, x:x + 36] = 40  # a dark target against a bright sky
        recs.append({"labels": [{"cls": "quadrotor", "bbox_px": [x, y, x + 36, y + 24], "detectable": True}]})
    root.mkdir(parents=True)
    np.save(root / "frames.npy", frames)
    (root / "labels.json").write_text(json.dumps(recs))
    (root / "meta.json").write_text(json.dumps({"scale": 1.0, "kind": "video"}))
    return root


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    pytest.importorskip("torch")
    from services.detector.verifier_train import VerifierConfig, train_verifier

    tmp = tmp_path_factory.mktemp("verifier")
    cfg = VerifierConfig(detector=str(DETECTOR), caches=(str(_tiny_cache(tmp / "cache")),), out=str(tmp / "v.onnx"),
                         epochs=2, batch=8, threads=1, jitter=6, box_head=True)
    return train_verifier(cfg)


def test_smoke_fit_exports_a_model_and_card_the_runtime_reads(trained):
    card = json.loads(trained.with_suffix(".json").read_text())
    assert card["classes"][-1] == "background" and card["crop"]["size_px"] == 64
    assert card["training"]["samples_per_class"][1] > 0  # quadrotor samples were collected
    v = CropVerifier(trained)
    img = np.full((512, 640, 3), 200, np.uint8)
    p = v.background_prob(img, np.array([[10, 10, 40, 30], [100, 100, 140, 130]], float))
    assert p.shape == (2,) and np.all((p >= 0) & (p <= 1))
    assert v.background_prob(img, np.zeros((0, 4))).shape == (0,)
    assert v.has_box_head and card["box_head"]["output"] == "box"
    probs, terms = v.run(img, np.array([[10, 10, 40, 30]], float))
    assert probs.shape == (1, 5) and terms.shape == (1, 4) and np.all(np.isfinite(terms))


def test_refine_boxes_moves_each_checked_box_by_the_box_head(trained, tmp_path):
    frame = np.load(Path(json.loads((trained.with_suffix(".json")).read_text())["training"]["caches"][0]) / "frames.npy")[0]
    plain_det = OnnxDetector(_detector_with(tmp_path / "a", trained.name, trained), threads=1)
    assert not plain_det.refine_boxes
    plain = plain_det.detect(frame, score_threshold=0.01)
    moved_det = OnnxDetector(_detector_with(tmp_path / "b", trained.name, trained, refine_boxes=True), threads=1)
    moved = moved_det.detect(frame, score_threshold=0.01)
    assert len(plain) > 0 and np.allclose(moved.scores, plain.scores) and np.array_equal(moved.class_ids,
                                                                                       plain.class_ids)
    _, terms = moved_det.verifier.run(frame, plain.boxes_px)  # 640x512 at scale 1: source px = input px
    np.testing.assert_allclose(moved.boxes_px, np.clip(refine_boxes(plain.boxes_px, terms), 0, [640, 512] * 2),
                               atol=1e-3)
    assert not np.allclose(moved.boxes_px, plain.boxes_px)


@pytest.mark.parametrize("value", ["yes", 1])
def test_a_bad_refine_boxes_is_an_error(trained, tmp_path, value):
    with pytest.raises(VerifierError, match="refine_boxes"):
        OnnxDetector(_detector_with(tmp_path, trained.name, trained, refine_boxes=value), threads=1)


def test_refine_boxes_needs_a_box_head(trained, tmp_path):
    model = _detector_with(tmp_path, trained.name, trained, refine_boxes=True)
    card_path = tmp_path / trained.with_suffix(".json").name
    card = json.loads(card_path.read_text())
    card.pop("box_head")
    card_path.write_text(json.dumps(card))
    with pytest.raises(VerifierError, match="box head"):
        OnnxDetector(model, threads=1)
    card["box_head"] = {"output": "box"}  # a card claiming a head the model lacks (the shipped verifier has none)
    shutil.copy(MODELS / "uavfuse-verifier.onnx", tmp_path / "old.onnx")
    (tmp_path / "old.json").write_text(json.dumps(card))
    with pytest.raises(VerifierError, match="names a box head"):
        CropVerifier(tmp_path / "old.onnx")


def _detector_with(tmp_path: Path, verifier_file: str | None, trained: Path | None = None, **verifier_keys) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    for f in (DETECTOR, MODELS / "uavfuse-yolov3-tiny.json"):
        shutil.copy(f, tmp_path / f.name)
    card_path = tmp_path / "uavfuse-yolov3-tiny.json"
    card = json.loads(card_path.read_text())
    card.pop("verifier", None)
    if verifier_file:
        card["verifier"] = {"file": verifier_file, **verifier_keys}
    card_path.write_text(json.dumps(card))
    if trained is not None:
        for f in (trained, trained.with_suffix(".json")):
            shutil.copy(f, tmp_path / f.name)
    return tmp_path / DETECTOR.name


def test_detector_scores_are_scaled_by_the_verifier(trained, tmp_path):
    model = _detector_with(tmp_path, trained.name, trained)
    frame = np.load(Path(json.loads((trained.with_suffix(".json")).read_text())["training"]["caches"][0]) / "frames.npy")[0]
    plain = OnnxDetector(model, threads=1, verifier=False).detect(frame, score_threshold=0.01)
    checked_det = OnnxDetector(model, threads=1)
    assert checked_det.verifier is not None
    checked = checked_det.detect(frame, score_threshold=0.01)
    assert len(plain) > 0 and len(checked) <= len(plain)
    for b, s in zip(checked.boxes_px, checked.scores):  # every kept box is one of the detector's, not scored up
        j = int(np.argmin(np.abs(plain.boxes_px - b).sum(1)))
        assert np.allclose(plain.boxes_px[j], b) and s <= plain.scores[j] + 1e-9
    # each score is the detector's times the crop's target probability (a 640x512 frame runs at scale 1, no padding)
    top = plain.boxes_px[:checked_det.verifier.max_boxes]
    expected = plain.scores[:len(top)] * (1.0 - checked_det.verifier.background_prob(frame, top))
    np.testing.assert_allclose(checked.scores, np.sort(expected[expected > 0.01])[::-1], rtol=1e-5)


def test_class_weight_fuses_the_crop_class_probabilities(trained, tmp_path):
    frame = np.load(Path(json.loads((trained.with_suffix(".json")).read_text())["training"]["caches"][0]) / "frames.npy")[0]
    plain_det = OnnxDetector(_detector_with(tmp_path / "a", trained.name, trained), threads=1)
    assert plain_det.verifier_class_weight == 0.0
    plain = plain_det.detect(frame, score_threshold=0.01)
    fused_det = OnnxDetector(_detector_with(tmp_path / "b", trained.name, trained, class_weight=2.0), threads=1)
    fused = fused_det.detect(frame, score_threshold=0.01)
    assert len(plain) > 0 and np.allclose(fused.boxes_px, plain.boxes_px) and np.allclose(fused.scores, plain.scores)
    pv = fused_det.verifier.probs(frame, plain.boxes_px)[:, :-1]  # 640x512 at scale 1: source px = input px
    expected = plain.class_probs * (pv / pv.sum(1, keepdims=True) + 1e-6) ** 2
    expected /= expected.sum(1, keepdims=True)
    np.testing.assert_allclose(fused.class_probs, expected, rtol=1e-4, atol=1e-7)
    assert np.array_equal(fused.class_ids, expected.argmax(1))


def test_class_min_px_keeps_the_detectors_classes_on_smaller_boxes(trained, tmp_path):
    frame = np.load(Path(json.loads((trained.with_suffix(".json")).read_text())["training"]["caches"][0]) / "frames.npy")[0]
    plain = OnnxDetector(_detector_with(tmp_path / "a", trained.name, trained), threads=1).detect(frame, 0.01)
    side = (plain.boxes_px[:, 2:] - plain.boxes_px[:, :2]).max(1)   # 640x512 at scale 1: source px = input px
    cut = float(np.median(side))
    fused = OnnxDetector(_detector_with(tmp_path / "b", trained.name, trained, class_weight=2.0), threads=1
                         ).detect(frame, 0.01)
    mixed = OnnxDetector(_detector_with(tmp_path / "c", trained.name, trained, class_weight=2.0, class_min_px=cut),
                         threads=1).detect(frame, 0.01)
    small, big = side < cut, side >= cut
    assert small.any() and big.any() and np.allclose(mixed.boxes_px, plain.boxes_px)
    np.testing.assert_allclose(mixed.class_probs[small], plain.class_probs[small], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(mixed.class_probs[big], fused.class_probs[big], rtol=1e-6, atol=1e-9)
    assert not np.allclose(fused.class_probs[small], plain.class_probs[small])  # the cut changed something


@pytest.mark.parametrize("min_px", [-1.0, "big", float("nan"), True])
def test_a_bad_class_min_px_is_an_error(trained, tmp_path, min_px):
    with pytest.raises(VerifierError, match="class_min_px"):
        OnnxDetector(_detector_with(tmp_path, trained.name, trained, class_weight=2.0, class_min_px=min_px), threads=1)


def test_a_verifier_for_other_classes_is_an_error(trained, tmp_path):
    model = _detector_with(tmp_path, trained.name, trained)
    card_path = tmp_path / trained.with_suffix(".json").name
    card = json.loads(card_path.read_text())
    card["classes"] = card["classes"][1:2] + card["classes"][:1] + card["classes"][2:]  # two classes swapped
    card_path.write_text(json.dumps(card))
    with pytest.raises(VerifierError, match="do not match"):
        OnnxDetector(model, threads=1)


@pytest.mark.parametrize("weight", [-1.0, "heavy", float("nan")])
def test_a_bad_class_weight_is_an_error(trained, tmp_path, weight):
    with pytest.raises(VerifierError, match="class_weight"):
        OnnxDetector(_detector_with(tmp_path, trained.name, trained, class_weight=weight), threads=1)


def test_a_card_naming_a_missing_verifier_is_an_error(tmp_path):
    model = _detector_with(tmp_path, "nowhere.onnx")
    with pytest.raises(VerifierError):
        OnnxDetector(model, threads=1)
    assert OnnxDetector(model, threads=1, verifier=False).verifier is None


def test_a_bad_verifier_card_is_an_error(trained, tmp_path):
    shutil.copy(trained, tmp_path / "v.onnx")
    (tmp_path / "v.json").write_text(json.dumps({"classes": ["a", "background"]}))  # no crop section
    with pytest.raises(VerifierError, match="bad verifier card"):
        CropVerifier(tmp_path / "v.onnx")
