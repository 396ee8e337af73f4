"""int8 calibration on real training-video frames: an equal share per class, preprocessed as the runtime."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest

from services.camera.detector import OnnxDetector
from services.detector.export import balanced_calibration_frames, quantise_int8

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny.onnx"


def _video_cache(d: Path, items: list[tuple[str, list[str]]], hw=(512, 640)) -> Path:
    """A training cache of kind ``video``: frame k is filled with the value k (so picks can be traced)."""
    d.mkdir(parents=True)
    frames = np.zeros((len(items), *hw, 3), np.uint8)
    recs = []
    for k, (video, classes) in enumerate(items):
        frames[k] = k
        recs.append({"labels": [{"cls": c, "bbox_px": [10, 10, 30, 30], "detectable": True} for c in classes],
                     "light": "day", "weather": "real", "video": video, "frame": k})
    np.save(d / "frames.npy", frames)
    (d / "labels.json").write_text(json.dumps(recs))
    (d / "meta.json").write_text(json.dumps({"version": 1, "kind": "video", "scale": 1.0, "frames": len(items)}))
    return d


@pytest.fixture()
def model(tmp_path):
    dst = tmp_path / "m.onnx"
    shutil.copy(SHIPPED, dst)
    shutil.copy(SHIPPED.with_suffix(".json"), dst.with_suffix(".json"))
    return dst


def _picked_values(blobs) -> list[int]:
    return [round(float(np.median(b)) * 255) for b in blobs]


def test_balanced_frames_share_classes_and_videos_equally(model, tmp_path):
    items = ([("Q1", ["quadrotor"])] * 6 + [("Q2", ["quadrotor"])] * 6 + [("H1", ["helicopter"])] * 2
             + [("A1", ["airplane"])] * 3 + [("M1", ["quadrotor", "bird"])] * 2 + [("N1", [])] * 2)
    cache = _video_cache(tmp_path / "video", items)
    card = json.loads(model.with_suffix(".json").read_text())
    blobs = balanced_calibration_frames(model, card, 6, data_dir=cache)
    picked = _picked_values(blobs)
    cls_of = {k: (items[k][1][0] if len(items[k][1]) == 1 else None) for k in range(len(items))}
    assert sorted(cls_of[k] for k in picked) == ["airplane", "airplane", "helicopter", "helicopter",
                                                 "quadrotor", "quadrotor"]
    quad_videos = {items[k][0] for k in picked if cls_of[k] == "quadrotor"}
    assert quad_videos == {"Q1", "Q2"}  # one frame per video per round
    assert not any(k >= 17 for k in picked)  # never a frame of two classes or without a label
    # blobs are exactly what the runtime detector feeds for such a frame
    det = OnnxDetector(model, threads=1, verifier=False)  # the copied card names a verifier not copied here
    frame = np.full((512, 640, 3), picked[0], np.uint8)
    np.testing.assert_array_equal(blobs[0], det.preprocess(frame)[0])
    other = _picked_values(balanced_calibration_frames(model, card, 6, data_dir=cache, seed=1))
    assert sorted(cls_of[k] for k in other) == sorted(cls_of[k] for k in picked)  # another draw, same shares
    # more frames asked than there are: every labelled single-class frame once
    assert len(balanced_calibration_frames(model, card, 100, data_dir=cache)) == 17


def test_balanced_needs_a_video_cache(model, tmp_path):
    cache = _video_cache(tmp_path / "rendered", [("Q1", ["quadrotor"])])
    meta = json.loads((cache / "meta.json").read_text())
    (cache / "meta.json").write_text(json.dumps({**meta, "kind": "rendered"}))
    card = json.loads(model.with_suffix(".json").read_text())
    with pytest.raises(ValueError, match="real-video"):
        balanced_calibration_frames(model, card, 4, data_dir=cache)


def test_quantise_with_balanced_set_records_the_recipe(model, tmp_path):
    cache = _video_cache(tmp_path / "video", [("Q1", ["quadrotor"]), ("B1", ["bird"])])
    q = quantise_int8(model, n_frames=2, data_dir=cache, calibrate_method="percentile", percentile=99.9,
                      calib_set="balanced", exclude_nodes=[])
    card = json.loads(model.with_suffix(".json").read_text())["quantisation"]
    assert card["calibration_set"] == "balanced" and card["calibration_frames"] == 2 and card["percentile"] == 99.9
    assert any(n.op_type == "QuantizeLinear" for n in onnx.load(str(q)).graph.node)
    with pytest.raises(ValueError, match="calibration set"):
        quantise_int8(model, n_frames=2, data_dir=cache, calib_set="tune")


def test_cli_keeps_the_old_calibration_unless_asked():
    import argparse

    from services.detector.cli import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    old = p.parse_args(["export", "--int8"])
    assert (old.calib_set, old.calib_method, old.calib_percentile, old.calib_frames) == ("mixed", "percentile",
                                                                                        99.999, 64)
    new = p.parse_args(["export", "--int8", "--calib-set", "balanced", "--calib-percentile", "99.99", "--calib-seed", "1"])
    assert (new.calib_set, new.calib_percentile, new.calib_seed, old.calib_seed) == ("balanced", 99.99, 1, 7)


def test_quantise_with_two_tails_and_bias_correction_records_them(model, tmp_path):
    from services.detector.export import sensitive_nodes

    cache = _video_cache(tmp_path / "video", [("Q1", ["quadrotor"]), ("B1", ["bird"]), ("A1", ["airplane"])])
    with pytest.raises(ValueError, match="head convs in float"):
        quantise_int8(model, n_frames=2, data_dir=cache, calib_set="balanced", exclude_nodes=[], bias_frames=2)
    with pytest.raises(ValueError, match="tails"):
        quantise_int8(model, n_frames=2, data_dir=cache, calib_set="balanced", percentile_tails="left")
    heads = sensitive_nodes(model, first=False)
    q = quantise_int8(model, n_frames=2, data_dir=cache, calibrate_method="percentile", calib_set="balanced",
                      exclude_nodes=heads, percentile_tails="both", bias_frames=3, bias_seed=2)
    card = json.loads(model.with_suffix(".json").read_text())["quantisation"]
    assert card["percentile_tails"] == "both"
    bc = card["class_bias_correction"]
    assert (bc["frames"], bc["seed"], bc["obj_prob"]) == (3, 2, 0.3) and bc["max_abs_shift"] >= 0.0
    assert any(n.op_type == "QuantizeLinear" for n in onnx.load(str(q)).graph.node)


def test_cli_bias_correction_is_off_unless_asked():
    import argparse

    from services.detector.cli import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    old = p.parse_args(["export", "--int8"])
    assert (old.percentile_tails, old.bias_frames, old.bias_seed) == ("abs", 0, 5)
    new = p.parse_args(["export", "--int8", "--percentile-tails", "both", "--bias-frames", "128", "--bias-seed", "3"])
    assert (new.percentile_tails, new.bias_frames, new.bias_seed) == ("both", 128, 3)
