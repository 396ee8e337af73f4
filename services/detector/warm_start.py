"""Warm start: a torch detector initialised from an exported ONNX model (fine-tuning).

The exported graph has each conv's batch norm folded into it (weight ``W``, bias ``b``).
Loading it back sets the conv weight to ``W`` and chooses the batch norm so that it
reproduces ``y + b`` in eval mode *and*, to first order, in train mode: the running mean
``mu`` and variance ``var`` of the conv output are measured on a few training crops, then
``gamma = sqrt(var + eps)`` and ``beta = mu + b``. Head convs keep their rows; a class the
ONNX model lacks gets a fresh logit row (small weights, bias ``NEW_CLASS_BIAS``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from services.detector.model import YoloV3

__all__ = ["NEW_CLASS_BIAS", "load_onnx_weights"]

NEW_CLASS_BIAS = -2.0


def _onnx_convs(onnx_path: Path) -> dict[tuple[str, ...], tuple[np.ndarray, np.ndarray | None]]:
    import onnx
    from onnx import numpy_helper

    m = onnx.load(str(onnx_path))
    init = {t.name: numpy_helper.to_array(t) for t in m.graph.initializer}
    out = {}
    for node in m.graph.node:
        if node.op_type != "Conv":
            continue
        # scope "/backbone/stem/stem.0/stem.0.0/Conv" is module backbone.stem.0.0, "/out8/out8.1/Conv" out8.1
        parts = [p for p in node.name.split("/") if p and p != "Conv"]
        name = (parts[-1], f"{parts[0]}.{parts[-1]}")  # candidate module paths
        w = init[node.input[1]]
        b = init[node.input[2]] if len(node.input) > 2 else None
        out[name] = (w, b)
    return out


def _remap_head(w: np.ndarray, b: np.ndarray, old_classes: list[str], new_classes: list[str],
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    per_old, per_new = 5 + len(old_classes), 5 + len(new_classes)
    A = w.shape[0] // per_old
    w_new = rng.normal(0.0, 0.01, (A * per_new,) + w.shape[1:]).astype(np.float32)
    b_new = np.full(A * per_new, NEW_CLASS_BIAS, np.float32)
    for a in range(A):
        src, dst = a * per_old, a * per_new
        w_new[dst:dst + 5], b_new[dst:dst + 5] = w[src:src + 5], b[src:src + 5]
        for j, c in enumerate(new_classes):
            if c in old_classes:
                i = old_classes.index(c)
                w_new[dst + 5 + j], b_new[dst + 5 + j] = w[src + 5 + i], b[src + 5 + i]
    return w_new, b_new


@torch.no_grad()
def load_onnx_weights(model: YoloV3, onnx_path: str | Path, old_classes: list[str], new_classes: list[str],
                      calib_batches: list[torch.Tensor], seed: int = 0) -> int:
    """Copy an exported model's weights into ``model`` (same backbone and widths); returns convs loaded.

    ``calib_batches`` : a few (B, 3, h, w) training crops used to measure the batch-norm statistics.
    Raises ValueError when a conv's shape or name does not match.
    """
    convs = _onnx_convs(Path(onnx_path))
    rng = np.random.default_rng(seed)
    mods = dict(model.named_modules())
    bn_of: dict[str, tuple[nn.Conv2d, nn.BatchNorm2d, np.ndarray]] = {}
    loaded = 0
    for candidates, (w, b) in convs.items():
        name = next((c for c in candidates if isinstance(mods.get(c), nn.Conv2d)), None)
        if name is None:
            raise ValueError(f"ONNX conv {candidates[0]!r} has no counterpart in the torch model")
        conv = mods[name]
        if conv.bias is not None:  # a head output conv
            if w.shape[0] != conv.weight.shape[0]:
                w, b = _remap_head(w, b, old_classes, new_classes, rng)
            conv.bias.copy_(torch.from_numpy(np.array(b, np.float32)))
        else:
            parent = mods[name.rsplit(".", 1)[0]]
            bn = parent[1]
            bn.weight.fill_(1.0)
            bn.bias.zero_()
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            bn_of[name] = (conv, bn, np.zeros(w.shape[0], np.float32) if b is None else b)
        if tuple(w.shape) != tuple(conv.weight.shape):
            raise ValueError(f"conv {name}: ONNX shape {w.shape} != torch {tuple(conv.weight.shape)}")
        conv.weight.copy_(torch.from_numpy(np.array(w, np.float32)))
        loaded += 1
    # BN = identity + bias for now (eval mode): the fused model exactly; measure each conv's output stats
    for _conv, bn, b in bn_of.values():
        bn.bias.copy_(torch.from_numpy(np.array(b, np.float32)))
    sums: dict[str, list] = {k: [0.0, 0.0, 0] for k in bn_of}
    hooks = []
    for k, (conv, _bn, _b) in bn_of.items():
        def hook(_m, _i, y, k=k):
            s = sums[k]
            s[0] = s[0] + y.sum((0, 2, 3))
            s[1] = s[1] + (y * y).sum((0, 2, 3))
            s[2] += y.numel() // y.shape[1]
        hooks.append(conv.register_forward_hook(hook))
    model.eval()
    for x in calib_batches:
        model(x)
    for h in hooks:
        h.remove()
    for k, (_conv, bn, b) in bn_of.items():
        s0, s1, n = sums[k]
        if n == 0:
            continue
        mu = s0 / n
        var = torch.clamp(s1 / n - mu * mu, min=1e-6)
        bn.running_mean.copy_(mu)
        bn.running_var.copy_(var)
        bn.weight.copy_(torch.sqrt(var + bn.eps))
        bn.bias.copy_(mu + torch.from_numpy(np.array(b, np.float32)))
    return loaded
