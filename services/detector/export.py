"""Checkpoint -> ONNX (opset 17) + model card; int8 static quantisation calibrated on training frames.

The exported graph (``raw_heads`` layout, see :mod:`services.camera.detector`):

* input ``images``: float32 (1, 3, H, W), RGB, 0-1, letterboxed (centred, grey 114 padding);
* outputs ``head_s8``, ``head_s16``, ``head_s32``: float32 (1, 3*(5+C), H/s, W/s), raw
  (tx, ty, tw, th, objectness logit, class logits) per anchor, anchors in the card.

The model card (same stem, ``.json``) holds everything the runtime needs (classes, input,
layout, anchors, strides, thresholds) and the provenance: training data seed and size,
epochs / steps, and the held-out metrics when given.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from services.detector.model import STRIDES
from services.detector.train import load_checkpoint

__all__ = ["OPSET", "balanced_calibration_frames", "export_onnx", "quantise_int8", "sensitive_nodes", "write_card"]

OPSET = 17


def build_card(ck: dict, onnx_name: str, input_hw=None) -> dict:
    cfg = ck["config"]
    classes = list(cfg.get("classes") or ("helicopter", "quadrotor", "bird"))
    H, W = input_hw or cfg["input_size_hw"]
    per_epoch = ck.get("crops_per_epoch") or (ck["steps_total"] * cfg["batch"] // max(cfg["epochs"], 1)
                                              if ck.get("steps_total") else cfg["train_frames"] * cfg["crops_per_frame"])
    return {
        "format": "uavfuse-yolov3-card/1",
        "model_file": onnx_name,
        "architecture": f"YOLOv3 ({cfg['backbone']} backbone), heads at strides {list(STRIDES)}",
        "backbone": cfg["backbone"],
        "widths": list(cfg.get("widths") or []),
        "classes": classes,
        "modality": "thermal" if cfg.get("real_sensor") == "ir" else "visible",  # the cameras it is for
        "input": {"name": "images", "shape": [1, 3, H, W], "size_hw": [H, W], "dtype": "float32", "layout": "NCHW",
                  "color": "RGB", "range": [0.0, 1.0], "letterbox": "centred", "pad_value": 114,
                  "source_scale_note": "a 1280x720 frame is letterboxed at scale 0.5 (the training scale)"},
        "outputs": {"layout": "raw_heads", "names": ["head_s8", "head_s16", "head_s32"], "strides": list(STRIDES),
                    "anchors_per_scale": 3, "anchors_px": ck["anchors"],
                    "per_anchor": ["tx", "ty", "tw", "th", "objectness_logit"] + [f"logit_{c}" for c in classes]},
        "thresholds": {"score": 0.25, "nms_iou": 0.45, "nms_class_agnostic": True},
        "training": {"train_frames": cfg["train_frames"], "train_seed": cfg["train_seed"],
                     "heldout_frames": cfg["eval_frames"], "heldout_seed": cfg["eval_seed"],
                     "steps": ck["step"], "batch": cfg["batch"], "crop_px": cfg["crop_px"],
                     "epochs": round(ck["step"] * cfg["batch"] / max(per_epoch, 1), 2),
                     "crops_per_epoch": per_epoch,
                     "wall_minutes": round(float(ck.get("elapsed_s", 0.0)) / 60, 1),
                     "data_scale": cfg["data_scale"], "labels": "rendered: targets with contrast-to-noise >= 1 and "
                     ">= 3 px tall are positives, fainter drawn targets are ignore regions; real video and imported "
                     "sets: every labelled box, as labelled",
                     "weights": "ema" if ck.get("ema") is not None else "last", "run_dir": cfg["out_dir"],
                     "data_dirs": ck.get("data_dirs") or [], "real_root": cfg.get("real_root") or "",
                     "real_split": cfg.get("real_split") or "", "real_every": cfg.get("real_every"),
                     "init_onnx": cfg.get("init_onnx") or "", "classes": classes,
                     "recipe": {k: cfg[k] for k in ("lr", "weight_decay", "warmup_steps", "max_minutes", "ema_decay",
                                                    "target_fraction", "hard_fraction", "mine_at", "mine_frames")
                                if k in cfg}},
        "metrics": {},
    }


def write_card(card: dict, onnx_path: str | Path) -> Path:
    p = Path(onnx_path).with_suffix(".json")
    p.write_text(json.dumps(card, indent=1))
    return p


def export_onnx(checkpoint: str | Path, out_path: str | Path, metrics: dict | None = None,
                input_hw: tuple[int, int] | None = None, dynamic_hw: bool = True, notes: str | None = None) -> Path:
    """Export a checkpoint; returns the card path.

    ``input_hw``: the nominal input (multiples of 32; default the training config's, the
    letterbox of a 1280x720 frame at the training scale). ``dynamic_hw``: leave height and
    width free in the graph (``height``, ``width``) and say so in the card with the training
    scale, so the runtime can run larger frames at that scale instead of shrinking them.
    ``notes``: free-text provenance stored in the card's training section.
    """
    model, ck = load_checkpoint(checkpoint)
    H, W = input_hw or ck["config"]["input_size_hw"]
    if H % 32 or W % 32:
        raise ValueError(f"input size must be a multiple of 32, got {H}x{W}")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    x = torch.zeros(1, 3, H, W)
    with torch.no_grad():
        heads = ["head_s8", "head_s16", "head_s32"]
        axes = {"images": {2: "height", 3: "width"}, **{h: {2: f"{h}_h", 3: f"{h}_w"} for h in heads}}
        torch.onnx.export(model, x, str(out), opset_version=OPSET, input_names=["images"], output_names=heads,
                          dynamic_axes=axes if dynamic_hw else None, dynamo=False)
    card = build_card(ck, out.name, (H, W))
    if dynamic_hw:
        card["input"].update({"dynamic_hw": True, "source_scale": float(ck["config"]["data_scale"]),
                              "fit": "pad32",
                              "source_scale_note": "a frame runs at the largest scale <= 1 that fits size_hw, but "
                              "never below source_scale, padded to multiples of 32 (640x512: 640x512 at 1; "
                              "1280x720: 640x384 at 0.5; 1920x1080: 960x544 at 0.5)"})
    if notes:
        card["training"]["notes"] = notes
    if metrics:
        card["metrics"] = metrics
    return write_card(card, out)


def _training_caches(card: dict, data_dir: str | Path | None) -> list[Path]:
    t = card["training"]
    run_dir = Path(t.get("run_dir") or "runs/detector")  # the training run's own dataset caches
    return [Path(data_dir)] if data_dir else [Path(d) for d in t.get("data_dirs") or
                                              [run_dir / "data" / f"train_seed{t['train_seed']}_n{t['train_frames']}"]]


def _calibration_frames(card: dict, n_frames: int, data_dir: str | Path | None) -> np.ndarray:
    """Letterboxed training-set frames (never the held-out set), (n, 3, H, W) float32."""
    from services.camera.detector import letterbox

    H, W = card["input"]["size_hw"]
    dirs = _training_caches(card, data_dir)
    out = []
    for j, d in enumerate(dirs):  # an equal share from each training cache
        frames = np.load(d / "frames.npy", mmap_mode="r")
        n = n_frames // len(dirs) + (1 if j < n_frames % len(dirs) else 0)
        idx = np.random.default_rng(7).choice(len(frames), min(n, len(frames)), replace=False)
        for k in np.sort(idx):
            img, _, _ = letterbox(np.ascontiguousarray(frames[k]), (H, W))
            out.append(img[..., ::-1].transpose(2, 0, 1).astype(np.float32) / 255.0)
    return np.stack(out)


def balanced_calibration_frames(onnx_path: str | Path, card: dict, n_frames: int,
                                data_dir: str | Path | None = None, seed: int = 7) -> list[np.ndarray]:
    """Real training-video frames, an equal share per labelled class, preprocessed as the runtime does.

    Reads the training caches of kind ``video`` (never held-out or tune videos); frames are
    drawn round-robin over the classes present (at most one frame per video per round, each
    with at least one label), and each becomes the blob the runtime detector would feed
    (:meth:`services.camera.detector.OnnxDetector.preprocess`: its input size and letterbox).
    Returns a list of (1, 3, H, W) float32 blobs.
    """
    from services.camera.detector import OnnxDetector

    det = OnnxDetector(onnx_path, threads=1, verifier=False)  # only its input size and letterbox are used
    pools: dict[str, list[tuple[Path, int, str]]] = {}
    for d in _training_caches(card, data_dir):
        meta = json.loads((d / "meta.json").read_text())
        if meta.get("kind") != "video":
            continue
        for k, lab in enumerate(json.loads((d / "labels.json").read_text())):
            names = sorted({b["cls"] for b in lab.get("labels", [])})
            if len(names) == 1:
                pools.setdefault(names[0], []).append((d, k, lab.get("video", "")))
    if not pools:
        raise ValueError("balanced calibration needs a real-video training cache (kind 'video') with labels")
    rng = np.random.default_rng(seed)
    order = {c: [pools[c][i] for i in rng.permutation(len(pools[c]))] for c in sorted(pools)}
    picked: list[tuple[Path, int]] = []
    used: dict[str, set] = {c: set() for c in order}
    while len(picked) < n_frames and any(order.values()):
        for c in sorted(order):
            if len(picked) >= n_frames or not order[c]:
                continue
            seen = used[c] if len(used[c]) < len({v for _, _, v in pools[c]}) else set()
            j = next((i for i, (_, _, v) in enumerate(order[c]) if v not in seen), 0)
            d, k, v = order[c].pop(j)
            used[c] = seen | {v}
            picked.append((d, k))
    caches = {d: np.load(d / "frames.npy", mmap_mode="r") for d in {d for d, _ in picked}}
    blobs = []
    for d, k in picked:
        frame = np.ascontiguousarray(caches[d][k])
        blobs.append(det.preprocess(frame)[0].astype(np.float32))
    return blobs


def sensitive_nodes(onnx_path: str | Path, first: bool = True, heads: bool = True) -> list[str]:
    """Names of the Conv nodes int8 hurts most: the one reading the image and those writing the outputs.

    The first conv sees the raw 0-1 image (three channels, every later feature depends on it);
    the head convs write raw logits and box offsets whose useful range is wide and whose
    steps (objectness, centre offsets) matter at fine resolution.
    """
    import onnx

    g = onnx.load(str(onnx_path)).graph
    ins, outs = {i.name for i in g.input}, {o.name for o in g.output}
    names = []
    for n in g.node:
        if n.op_type != "Conv":
            continue
        if (first and n.input[0] in ins) or (heads and any(o in outs for o in n.output)):
            names.append(n.name)
    return names


def quantise_int8(onnx_path: str | Path, n_frames: int = 64, data_dir: str | Path | None = None,
                  calibrate_method: str = "minmax", exclude_nodes: list[str] | None = None,
                  dst_path: str | Path | None = None, weights: str = "s8", reduce_range: bool = False,
                  percentile: float = 99.999, calib_set: str = "mixed", calib_seed: int = 7,
                  percentile_tails: str = "abs", bias_frames: int = 0, bias_seed: int = 5) -> Path:
    """Static int8 quantisation (QDQ, per-channel symmetric int8 weights, asymmetric uint8 activations).

    Calibrated on ``n_frames`` *training* frames (never the held-out set) with
    ``calibrate_method`` (``minmax``, ``entropy`` or ``percentile`` at ``percentile``);
    ``calib_set``: ``mixed`` (an equal share of every training cache, letterboxed to the
    nominal input) or ``balanced`` (real training-video frames, equal per class, at the input
    the runtime uses: :func:`balanced_calibration_frames`). ``exclude_nodes`` stay in float
    (see :func:`sensitive_nodes`). ``weights``: ``s8`` (symmetric int8) or ``u8``;
    ``reduce_range``: 7-bit weights (the AVX2 u8s8 saturation work-around). Writes
    ``dst_path`` (default ``<stem>-int8.onnx`` beside the fp32 model, sharing its model card).

    ``percentile_tails``: ``abs`` (onnxruntime's default: the percentile of |x|, range
    [max(-t, min), t]) or ``both`` (each tail of the raw values cut by (100 - percentile) / 2).
    ``bias_frames`` > 0: after quantising, the float head convs' biases absorb int8's mean
    class-logit shift on that many frames of the same calibration set drawn with ``bias_seed``
    (:mod:`services.detector.int8_bias`; needs the head convs in ``exclude_nodes``).

    ``calib_seed`` draws the balanced frames. Measured on the real tune videos for
    runs/detector-real2 (percentile 99.999, first conv and heads in float; AP50 >= 16 px /
    class accuracy at the card rule's threshold): ``balanced`` over three draws 0.812 / 0.909,
    0.824 / 0.925, 0.793 / 0.888, ``mixed`` 0.760 / 0.866 (fp32 0.798 / 0.891). The draw
    alone moves int8 by +-1.5 points; 7-bit weights gave 0.805 / 0.909 mixed, 0.808 / 0.902
    balanced; uint8 weights 0.758 / 0.878. BENCHMARKS.md "int8 calibration on real video".
    """
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    methods = {"minmax": CalibrationMethod.MinMax, "entropy": CalibrationMethod.Entropy,
               "percentile": CalibrationMethod.Percentile}
    if calibrate_method not in methods:
        raise ValueError(f"unknown calibration method {calibrate_method!r} ({', '.join(methods)})")
    src = Path(onnx_path)
    card = json.loads(src.with_suffix(".json").read_text())
    if percentile_tails not in ("abs", "both"):
        raise ValueError(f"unknown percentile tails {percentile_tails!r} (abs, both)")
    if bias_frames and not set(sensitive_nodes(src, first=False)) <= set(exclude_nodes or []):
        raise ValueError("class-logit bias correction needs the head convs in float (exclude_nodes)")
    if calib_set == "mixed":
        calib = [x[None] for x in _calibration_frames(card, n_frames, data_dir)]
    elif calib_set == "balanced":
        calib = balanced_calibration_frames(src, card, n_frames, data_dir, seed=calib_seed)
    else:
        raise ValueError(f"unknown calibration set {calib_set!r} (mixed, balanced)")

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(calib)

        def get_next(self):
            x = next(self.it, None)
            return None if x is None else {"images": x}

    dst = Path(dst_path) if dst_path else src.with_name(src.stem + "-int8.onnx")
    pre = dst.with_name(dst.stem + "-pre.onnx")
    quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
    if weights not in ("s8", "u8"):
        raise ValueError(f"unknown weight type {weights!r} (s8, u8)")
    extra = {"ActivationSymmetric": False, "WeightSymmetric": weights == "s8"}
    if calibrate_method == "percentile":
        extra["CalibPercentile"] = float(percentile)
        extra["CalibTensorRangeSymmetric"] = percentile_tails == "abs"
    quantize_static(str(pre), str(dst), Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    reduce_range=reduce_range, activation_type=QuantType.QUInt8,
                    weight_type=QuantType.QInt8 if weights == "s8" else QuantType.QUInt8,
                    calibrate_method=methods[calibrate_method], nodes_to_exclude=list(exclude_nodes or []),
                    extra_options=extra)
    pre.unlink(missing_ok=True)
    shift = None
    if bias_frames:
        from services.detector.int8_bias import correct_class_bias

        blobs = (balanced_calibration_frames(src, card, bias_frames, data_dir, seed=bias_seed) if calib_set == "balanced"
                 else [x[None] for x in _calibration_frames(card, bias_frames, data_dir)])
        shift = correct_class_bias(src, dst, blobs, len(card["classes"]))
    data = ("training set (never held-out)" if calib_set == "mixed" else
            "real training-video frames (never tune or val), an equal share per class, preprocessed as the runtime")
    card["quantisation"] = {"file": dst.name, "format": "QDQ",
                            "weights": f"{'int8' if weights == 's8' else 'uint8'} per-channel "
                                       f"{'symmetric' if weights == 's8' else 'asymmetric'}"
                                       + (" (7-bit range)" if reduce_range else ""),
                            "activations": "uint8 asymmetric", "calibrate_method": calibrate_method,
                            "calibration_set": calib_set, "calibration_frames": len(calib),
                            "calibration_data": data, "float_nodes": list(exclude_nodes or [])}
    if calibrate_method == "percentile":
        card["quantisation"]["percentile"] = float(percentile)
        card["quantisation"]["percentile_tails"] = percentile_tails
    if shift is not None:
        card["quantisation"]["class_bias_correction"] = {
            "frames": len(blobs), "seed": bias_seed if calib_set == "balanced" else None, "obj_prob": 0.3,
            "rule": "the float head convs' class-logit biases minus the mean int8 - fp32 class logit where the fp32 "
                    "objectness >= 0.3, on these calibration-set frames",
            "max_abs_shift": round(float(max(np.abs(v).max() for v in shift.values())), 3)}
    write_card(card, src)
    return dst
