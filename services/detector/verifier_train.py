"""Offline training of the crop verifier (:mod:`services.camera.verifier`) from a shipped detector's boxes.

Samples, from training caches only (the real training videos' cache and rendered frames):

* the detector's own boxes at ``floor`` and above, each labelled by the label box that
  contains its centre (that box's class), ``background`` when no label box contains it and
  it overlaps none (IoU < 0.1), and left out otherwise (a box beside a target, or on an
  ignore region of a rendered frame);
* every label box, and ``jitter`` copies of it shifted by N(0, 0.12) of its size and
  rescaled by exp(N(0, 0.25)), as targets (the verifier must also pass boxes the detector
  places loosely).

With ``box_head`` each target sample also carries its label box relative to the sample's box
(:func:`services.camera.verifier.box_targets`: centre offset over the box's width and height,
log width and height ratios), fitted by a box head (output ``box``) with a Huber loss.

Crops and shape features are taken in the detector's input pixels, exactly as at run time.
The network (4 stride-2 stages of two 3x3 convs, widths 24/48/96/128, global mean, a
64-unit layer with dropout, K+1 logits; with ``box_head`` 4 box terms) is fitted with
class-weighted cross-entropy (weights sqrt(N / (K+1) n_k), label smoothing 0.05), AdamW, a
one-cycle schedule, flips and exposure / colour gain jitter; then exported to ONNX with its card.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from services.camera.detector import OnnxDetector, letterbox
from services.camera.verifier import box_targets, crop_boxes, shape_features, to_blob
from services.detector.evaluate import _iou
from services.detector.real_eval import _similarity
from simulators.frame_dataset import load_labels

log = logging.getLogger("uavfuse.detector.verifier")

__all__ = ["VerifierConfig", "collect_samples", "train_verifier"]

CARD_FORMAT = "uavfuse-verifier-card/1"


@dataclass
class VerifierConfig:
    detector: str = "deploy/models/uavfuse-yolov3-tiny-int8.onnx"
    caches: tuple = ()  # training caches (real-video cache, rendered train set)
    max_frames_per_cache: int = 0  # 0: all; else an even subsample
    out: str = "deploy/models/uavfuse-verifier.onnx"
    floor: float = 0.05
    jitter: int = 3
    size_px: int = 64
    context: float = 2.0
    min_side_px: float = 32.0
    widths: tuple = (24, 48, 96, 128)
    epochs: int = 10
    batch: int = 128
    lr: float = 2e-3
    weight_decay: float = 5e-4
    seed: int = 0
    threads: int = 2
    max_boxes: int = 32
    box_head: bool = False  # tried on the tune videos, not shipped (deploy/models/README.md)
    box_weight: float = 4.0  # Huber loss of the box terms (beta 0.1) beside the cross-entropy


def _centre_label(box: np.ndarray, gt: np.ndarray, gt_cls: np.ndarray, bg: int) -> tuple[int, int]:
    """(class, label index) of the label box holding the box's centre (the nearest such); (``bg``, -1) off
    every label; (-1, -1) beside one."""
    if len(gt) == 0:
        return bg, -1
    centre = _similarity(box[None], gt, "centre")[0]  # > 0 where the centre lies inside, larger when nearer
    if centre.max() > 0:
        j = int(np.argmax(centre))
        return int(gt_cls[j]), j
    return (bg if _iou(box[None], gt)[0].max() < 0.1 else -1), -1


def _jittered(gt: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    w, h = gt[2] - gt[0], gt[3] - gt[1]
    cx = 0.5 * (gt[0] + gt[2]) + rng.normal(0, 0.12, n) * w
    cy = 0.5 * (gt[1] + gt[3]) + rng.normal(0, 0.12, n) * h
    jw, jh = w * np.exp(rng.normal(0, 0.25, n)), h * np.exp(rng.normal(0, 0.25, n))
    return np.column_stack([cx - jw / 2, cy - jh / 2, cx + jw / 2, cy + jh / 2])


def collect_samples(detector: OnnxDetector, cache_dir: str | Path, cfg: VerifierConfig,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One training cache -> (crops (N, S, S, 3) uint8, shape features (N, 2), labels (N,) int (K = background),
    box targets (N, 4) float32 (:func:`services.camera.verifier.box_targets`), zero for background)."""
    cache = Path(cache_dir)
    meta, recs = load_labels(cache)
    frames = np.load(cache / "frames.npy", mmap_mode="r")
    scale = float(meta.get("scale", 1.0))
    classes = list(detector.classes)
    bg = len(classes)
    ks = np.arange(len(recs))
    if cfg.max_frames_per_cache and len(ks) > cfg.max_frames_per_cache:
        ks = np.linspace(0, len(recs) - 1, cfg.max_frames_per_cache).round().astype(int)
    crops, shapes, labels, targets = [], [], [], []
    for k in ks:
        bgr = np.ascontiguousarray(frames[k])
        img, s, (dx, dy) = letterbox(bgr, detector.input_size_for(bgr.shape[:2]), detector.pad_value)
        off = np.array([dx, dy, dx, dy], float)
        labs = [lab for lab in recs[k]["labels"] if lab["cls"] in classes]
        gt = np.array([lab["bbox_px"] for lab in labs], float).reshape(-1, 4) * scale * s + off
        gt_cls = np.array([classes.index(lab["cls"]) for lab in labs], int)
        det_ok = np.array([bool(lab.get("detectable", True)) for lab in labs], bool)
        det = detector.detect(bgr, score_threshold=cfg.floor)
        boxes = [det.boxes_px * s + off]
        cj = [_centre_label(b, gt, np.where(det_ok, gt_cls, -1), bg) for b in boxes[0]]
        lab_k = [np.array([c for c, _ in cj], int).reshape(-1)]
        # each box's label box (a background box gets any stand-in: its targets are zeroed below)
        gt_k = [gt[[max(j, 0) for _, j in cj]] if len(gt) else boxes[0].copy()]
        for g, c in zip(gt[det_ok], gt_cls[det_ok]):
            boxes.append(np.vstack([g[None], _jittered(g, cfg.jitter, rng)]))
            lab_k.append(np.full(cfg.jitter + 1, c))
            gt_k.append(np.repeat(g[None], cfg.jitter + 1, 0))
        b, y, gb = np.vstack(boxes), np.concatenate(lab_k), np.vstack(gt_k)
        keep = (y >= 0) & ((b[:, 2] - b[:, 0]) >= 1) & ((b[:, 3] - b[:, 1]) >= 1)
        if keep.any():
            crops.append(crop_boxes(img, b[keep], cfg.size_px, cfg.context, cfg.min_side_px))
            shapes.append(shape_features(b[keep]))
            labels.append(y[keep])
            t = box_targets(b[keep], gb[keep])
            t[y[keep] == bg] = 0.0
            targets.append(t)
    if not labels:
        raise ValueError(f"no verifier samples in {cache}")
    return np.concatenate(crops), np.concatenate(shapes), np.concatenate(labels), np.concatenate(targets)


def _net(cfg: VerifierConfig, n_out: int):
    import torch
    from torch import nn

    class Verifier(nn.Module):
        def __init__(self):
            super().__init__()
            layers, c = [], 3
            for o in cfg.widths:
                layers += [nn.Conv2d(c, o, 3, 2, 1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True),
                           nn.Conv2d(o, o, 3, 1, 1, bias=False), nn.BatchNorm2d(o), nn.ReLU(inplace=True)]
                c = o
            self.features = nn.Sequential(*layers)
            self.head = nn.Sequential(nn.Linear(c + 2, 64), nn.ReLU(), nn.Dropout(0.3), nn.Linear(64, n_out))
            self.box = nn.Sequential(nn.Linear(c + 2, 64), nn.ReLU(), nn.Linear(64, 4)) if cfg.box_head else None

        def forward(self, crops, shape):
            f = torch.cat([self.features(crops).mean((2, 3)), shape], 1)
            return (self.head(f), self.box(f)) if self.box is not None else self.head(f)

    return Verifier()


def _augment(x: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(B, S, S, 3) uint8 BGR -> ((B, 3, S, S) float32 RGB 0-1: flips, exposure and colour gains; (B,) flipped)."""
    x = to_blob(x)
    n = len(x)
    flip = rng.random(n) < 0.5
    x[flip] = x[flip, :, :, ::-1]
    x = x * rng.uniform(0.6, 1.4, (n, 1, 1, 1)) + rng.uniform(-0.15, 0.15, (n, 1, 1, 1))
    x = x * rng.uniform(0.85, 1.15, (n, 3, 1, 1))
    return np.clip(x, 0, 1).astype(np.float32), flip


def train_verifier(cfg: VerifierConfig) -> Path:
    """Collect, fit and export; returns the ONNX path (its card beside it)."""
    import torch
    import torch.nn.functional as F

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    rng = np.random.default_rng(cfg.seed)
    t0 = time.time()
    detector = OnnxDetector(cfg.detector, threads=cfg.threads, verifier=False)
    parts = [collect_samples(detector, c, cfg, rng) for c in cfg.caches]
    X = np.concatenate([p[0] for p in parts])
    G = np.concatenate([p[1] for p in parts])
    y = np.concatenate([p[2] for p in parts])
    T = np.concatenate([p[3] for p in parts])
    K = len(detector.classes) + 1
    counts = np.bincount(y, minlength=K)
    log.info("verifier samples n=%d per_class=%s collect_s=%.0f", len(y), counts.tolist(), time.time() - t0)
    net = _net(cfg, K)
    opt = torch.optim.AdamW(net.parameters(), cfg.lr, weight_decay=cfg.weight_decay)
    per_epoch = len(y) // cfg.batch
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=max(cfg.epochs * per_epoch, 1))
    weights = torch.tensor(np.sqrt(counts.sum() / (K * np.maximum(counts, 1))), dtype=torch.float32)
    history = []
    for ep in range(cfg.epochs):
        net.train()
        perm = rng.permutation(len(y))
        total = 0.0
        for i in range(per_epoch):
            idx = np.sort(perm[i * cfg.batch:(i + 1) * cfg.batch])
            x, flipped = _augment(X[idx], rng)
            x = torch.from_numpy(x)
            g = torch.from_numpy(G[idx] + rng.normal(0, 0.03, G[idx].shape).astype(np.float32))
            yb = torch.from_numpy(y[idx]).long()
            out, box = net(x, g) if cfg.box_head else (net(x, g), None)
            loss = F.cross_entropy(out, yb, weight=weights, label_smoothing=0.05)
            pos = yb < K - 1
            if box is not None and pos.any():
                t = T[idx].copy()
                t[flipped, 0] *= -1.0  # a mirrored crop mirrors the label's offset
                loss = loss + cfg.box_weight * F.smooth_l1_loss(box[pos], torch.from_numpy(t)[pos], beta=0.1)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += loss.item()
        history.append(round(total / max(per_epoch, 1), 4))
        log.info("verifier epoch %d/%d loss=%.4f elapsed_s=%.0f", ep + 1, cfg.epochs, history[-1], time.time() - t0)
    return _export(net, cfg, list(detector.classes), counts, history, time.time() - t0)


def _export(net, cfg: VerifierConfig, classes: list[str], counts: np.ndarray, history: list, wall_s: float) -> Path:
    import torch

    out = Path(cfg.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    net.eval()
    dummy = (torch.zeros(2, 3, cfg.size_px, cfg.size_px), torch.zeros(2, 2))
    names = ["logits", "box"] if cfg.box_head else ["logits"]
    torch.onnx.export(net, dummy, str(out), input_names=["crops", "shape"], output_names=names,
                      dynamic_axes={"crops": {0: "n"}, "shape": {0: "n"}, **{k: {0: "n"} for k in names}},
                      opset_version=17, dynamo=False)
    card = {"format": CARD_FORMAT, "model_file": out.name, "classes": classes + ["background"],
            "crop": {"size_px": cfg.size_px, "context": cfg.context, "min_side_px": cfg.min_side_px},
            "max_boxes": cfg.max_boxes,
            **({"box_head": {"output": "box", "terms": ["dcx_over_w", "dcy_over_h", "log_w_ratio", "log_h_ratio"]}}
               if cfg.box_head else {}),
            "training": {**asdict(cfg), "samples_per_class": counts.tolist(),
                         "loss_per_epoch": history, "wall_minutes": round(wall_s / 60, 1)}}
    out.with_suffix(".json").write_text(json.dumps(card, indent=1))
    return out
