"""Real-footage detector data: the whole-video split, the video cache, warm start, the AP matchers."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from services.detector.data import CropDataset
from services.detector.real_eval import ap, real_metrics
from services.detector.real_video import (
    DEFAULT_ROOT,
    IR_SPLIT_PATH,
    SPLIT_PATH,
    build_video_cache,
    load_split,
    load_video_labels,
    make_split,
)

torch.set_num_threads(1)


def _write_video(folder: Path, name: str, cls: str, dist: str, n: int = 12, size=(64, 48)) -> None:
    w, h = size
    vw = cv2.VideoWriter(str(folder / f"{name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (w, h))
    boxes = []
    for i in range(n):
        img = np.full((h, w, 3), 200, np.uint8)
        x = 10 + i
        cv2.rectangle(img, (x, 10), (x + 9, 19), (20, 20, 20), -1)
        vw.write(img)
        boxes.append([i, x, 10, x + 10, 20] if i % 4 else None)
    vw.release()
    (folder / f"{name}.json").write_text(json.dumps({
        "video": name, "file": f"{name}.avi", "sensor": "visible", "width": w, "height": h, "fps": 30.0,
        "frames": n, "class": cls, "distance_bin": dist, "boxes": boxes, "max_targets_per_frame": 1}))


@pytest.fixture()
def videos(tmp_path):
    vis = tmp_path / "visible"
    vis.mkdir()
    for k in range(8):
        _write_video(vis, f"V_DRONE_{k:03d}", "drone", "medium")
    for k in range(4):
        _write_video(vis, f"V_BIRD_{k:03d}", "bird", "close")
    return tmp_path


def test_split_is_by_whole_video_stratified_and_deterministic(videos):
    s = make_split(videos)
    assert s == make_split(videos)
    parts = [set(s[k]) for k in ("train", "tune", "val")]
    assert not (parts[0] & parts[1] or parts[0] & parts[2] or parts[1] & parts[2])
    assert sum(map(len, parts)) == 12
    assert sum(n.startswith("V_DRONE") for n in s["val"]) == 2 and sum(n.startswith("V_BIRD") for n in s["val"]) == 1


@pytest.mark.skipif(not (DEFAULT_ROOT / "visible").is_dir(), reason="../shared/data/drone-videos absent")
def test_the_stored_split_is_the_rule_applied_to_the_shared_videos():
    assert load_split(SPLIT_PATH) == make_split(DEFAULT_ROOT)
    ir = load_split(IR_SPLIT_PATH)
    assert ir == make_split(DEFAULT_ROOT, "ir") and ir["sensor"] == "ir"
    assert (len(ir["train"]), len(ir["tune"]), len(ir["val"])) == (153, 25, 59)


def test_video_cache_samples_frames_with_their_labels(videos, tmp_path):
    labels = load_video_labels(videos / "visible" / "V_DRONE_000.json")
    assert labels.cls == "quadrotor" and len(labels.boxes) == 12 and len(labels.boxes[0]) == 0
    out = build_video_cache(tmp_path / "cache", videos, ["V_DRONE_000", "V_BIRD_001"], every=3)
    meta = json.loads((out / "meta.json").read_text())
    recs = json.loads((out / "labels.json").read_text())
    frames = np.load(out / "frames.npy")
    assert meta["frames"] == len(recs) == len(frames) == 8 and frames.shape[1:] == (48, 64, 3)
    r = recs[1]  # frame 3 of the drone video: the dark square at x = 13
    assert r["frame"] == 3 and r["labels"][0]["cls"] == "quadrotor"
    x1, y1, x2, y2 = r["labels"][0]["bbox_px"]
    dark = frames[1].mean(2) < 100
    ys, xs = np.nonzero(dark)
    assert abs(xs.min() - x1) <= 1 and abs(xs.max() + 1 - x2) <= 1 and abs(ys.min() - y1) <= 1
    # a cache of another size trains together with it
    ds = CropDataset([out], crop_px=32, crops_per_frame=1, seed=0)
    x, pos, ign = ds[1]
    assert x.shape == (3, 32, 32) and pos.shape[1] == 5


def test_malformed_label_rows_are_refused(videos):
    p = videos / "visible" / "V_BIRD_000.json"
    d = json.loads(p.read_text())
    d["boxes"][1] = [1, 10, 10, 5, 20]  # x2 < x1
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="frame 1"):
        load_video_labels(p)


def _frame(gt, det, scores, det_cls=None, gt_cls=None, video_cls="quadrotor"):
    return {"gt_boxes": np.asarray(gt, float).reshape(-1, 4), "det_boxes": np.asarray(det, float).reshape(-1, 4),
            "det_scores": np.asarray(scores, float), "gt_cls": np.asarray(gt_cls or [1] * len(gt), int),
            "det_cls": np.asarray(det_cls or [1] * len(det), int), "video_cls": video_cls,
            "distance_bin": "medium", "video": "v"}


def test_ap_iou_and_centre_matching():
    loose = [[0, 0, 40, 40]]
    tight = [[15, 15, 25, 25]]  # the object inside a loose label: IoU 0.06, centre inside
    f = _frame(loose, tight, [0.9])
    assert ap([f]) == 0.0 and ap([f], match="centre") == 1.0
    assert ap([_frame(loose, loose, [0.9])]) == 1.0
    # a false box ranked above the hit halves the precision at full recall
    f2 = _frame(loose, [[100, 100, 120, 120], [0, 0, 40, 40]], [0.95, 0.5])
    assert ap([f2]) == pytest.approx(0.5, abs=0.01)
    assert ap([f2], band=(50, 1e9)) is None  # no label in the band


def test_real_metrics_count_false_boxes_class_accuracy_and_airplanes():
    classes = ["helicopter", "quadrotor", "bird", "airplane"]
    frames = [_frame([[0, 0, 40, 40]], [[0, 0, 40, 40], [200, 200, 230, 230]], [0.9, 0.6], det_cls=[1, 2]),
              _frame([[0, 0, 40, 40]], [[1, 1, 40, 40]], [0.9], det_cls=[1], gt_cls=[3], video_cls="airplane"),
              _frame([], [], [])]
    m = real_metrics(frames, classes, 0.5)
    t = m["at_threshold"]
    assert t["recall_iou50"] == 1.0 and t["class_accuracy_matched"] == 0.5
    assert t["false_boxes_per_frame_iou50"] == pytest.approx(1 / 3, abs=1e-3)
    assert t["airplane_frames"] == 1 and t["airplane_frames_called_uav"] == 1.0
    assert m["frames_without_target"] == 1


def test_warm_start_reproduces_an_exported_model_and_adds_a_class(tmp_path):
    from services.detector.model import build_model
    from services.detector.warm_start import load_onnx_weights

    widths = (8, 8, 16, 16, 16, 32)
    src = build_model(3, "tiny", widths)
    g = torch.Generator().manual_seed(0)
    for m in src.modules():
        if isinstance(m, torch.nn.BatchNorm2d):  # non-trivial statistics, so folding matters
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) + 0.5)
    src.eval()
    onnx_path = tmp_path / "m.onnx"
    x = torch.rand(1, 3, 64, 96, generator=g)
    torch.onnx.export(src, x, str(onnx_path), opset_version=17, input_names=["images"], dynamo=False)
    calib = [torch.rand(4, 3, 32, 32, generator=g)]
    dst = build_model(4, "tiny", widths)
    n = load_onnx_weights(dst, onnx_path, ["helicopter", "quadrotor", "bird"],
                          ["helicopter", "quadrotor", "bird", "airplane"], calib)
    assert n == 19
    dst.eval()
    with torch.no_grad():
        ref, got = src(x), dst(x)
    for a, b in zip(ref, got):
        a = a.reshape(1, 3, 8, *a.shape[2:])
        b = b.reshape(1, 3, 9, *b.shape[2:])
        torch.testing.assert_close(b[:, :, :8], a, rtol=1e-4, atol=1e-4)  # old rows unchanged
        assert torch.all(b[:, :, 8] < -1.0)  # the new class starts unlikely
    with pytest.raises(ValueError, match="shape"):
        load_onnx_weights(build_model(3, "tiny", (8, 8, 16, 16, 16, 64)), onnx_path,
                          ["helicopter", "quadrotor", "bird"], ["helicopter", "quadrotor", "bird"], calib)


def test_import_then_fine_tune_then_evaluate_a_yolo_folder_from_the_command_line(tmp_path, monkeypatch):
    """A user's own labelled images: `detector import`, `detector train --init --data`, `detector evaluate --cache`."""
    from services.detector.cli import add_arguments, run
    from services.detector.format_writers import write_yolo
    from services.detector.formats import LabelledImage

    rng = np.random.default_rng(0)
    imgs = []
    for k in range(6):
        p = tmp_path / "src" / f"img{k}.png"
        p.parent.mkdir(exist_ok=True)
        img = np.full((96, 128, 3), 180, np.uint8)
        x, y = int(rng.integers(10, 90)), int(rng.integers(10, 60))
        cv2.rectangle(img, (x, y), (x + 11, y + 7), (30, 30, 30), -1)
        cv2.imwrite(str(p), img)
        imgs.append(LabelledImage(p, (128, 96), np.array([[x, y, x + 12.0, y + 8.0]]), ("quadrotor",)))
    data_yaml = write_yolo(imgs, tmp_path / "yolo")
    import argparse

    def cli(*argv):
        p = argparse.ArgumentParser()
        add_arguments(p)
        return run(p.parse_args(list(argv)))

    cache = tmp_path / "cache"
    assert cli("import", str(data_yaml), str(cache)) == 0
    assert json.loads((cache / "meta.json").read_text())["frames"] == 6
    shipped = Path(__file__).resolve().parents[2] / "deploy" / "models" / "uavfuse-yolov3-tiny.onnx"
    run_dir = tmp_path / "run"
    monkeypatch.setattr("services.detector.train.TrainConfig.log_every", 1)
    assert cli("train", "--out", str(run_dir), "--frames", "0", "--data", str(cache), "--init", str(shipped),
               "--epochs", "1", "--batch", "4", "--crop", "64", "--threads", "1", "--no-eval", "--max-minutes", "0") == 0
    ck = torch.load(run_dir / "last.pt", weights_only=False)
    assert ck["step"] == 3 and ck["data_dirs"] == [str(cache)]
    assert ck["anchors"] == json.loads(shipped.with_suffix(".json").read_text())["outputs"]["anchors_px"]
    assert cli("export", "--checkpoint", str(run_dir / "last.pt"), "--out", str(tmp_path / "m.onnx")) == 0
    report = tmp_path / "report.json"
    assert cli("evaluate", "--model", str(tmp_path / "m.onnx"), "--cache", str(cache), "--json", str(report),
               "--threads", "1") == 0
    m = json.loads(report.read_text())
    assert m["frames"] == 6 and set(m["per_class_ap50_all"]) == {"helicopter", "quadrotor", "bird", "airplane"}
    assert m["at_threshold"]["false_boxes_per_frame_iou50"] >= 0
