"""Class-logit bias correction of an int8 detector: its float head convs absorb int8's mean class-logit shift.

Static int8 shifts the class logits the heads write by up to 1-2 logits at the targets
(measured on the real training videos for runs/detector-real2: the shipped export called
airplanes and birds ``quadrotor``), a shift of mean that a constant per channel removes.
With the head convs kept in float (:func:`services.detector.export.sensitive_nodes`) their
biases are float initialisers, so the correction costs nothing at run time.

Shapes: each head output is (1, A*(5+C), h, w): per anchor (tx, ty, tw, th, objectness
logit, C class logits). The shift of a class channel is the mean of (int8 - fp32) over the
positions where the fp32 model's objectness of that anchor is >= ``obj_prob``, over the
given frames (blobs as the runtime feeds them); box and objectness channels are left alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["class_logit_shift", "correct_class_bias"]


def _session(path: Path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def class_logit_shift(fp32_path: str | Path, int8_path: str | Path, blobs: list[np.ndarray], n_classes: int,
                      obj_prob: float = 0.3, input_name: str = "images") -> dict[str, np.ndarray]:
    """Per head output name: (A*(5+C),) mean int8 - fp32 of the class channels at fp32's objects (0 elsewhere)."""
    sf, sq = _session(Path(fp32_path)), _session(Path(int8_path))
    outs = [o.name for o in sf.get_outputs()]
    per = 5 + int(n_classes)
    logit = float(np.log(obj_prob / (1.0 - obj_prob))) if 0.0 < obj_prob < 1.0 else (-np.inf if obj_prob <= 0 else np.inf)
    num: dict[str, np.ndarray] = {}
    den: dict[str, np.ndarray] = {}
    for x in blobs:
        yf = dict(zip(outs, sf.run(outs, {input_name: x})))
        yq = dict(zip(outs, sq.run(outs, {input_name: x})))
        for o in outs:
            f, q = yf[o][0], yq[o][0]
            a = f.shape[0] // per
            if a * per != f.shape[0]:
                raise ValueError(f"{o}: {f.shape[0]} channels is not anchors x (5 + {n_classes})")
            w = np.repeat((f.reshape(a, per, *f.shape[1:])[:, 4] >= logit).astype(np.float64), per, axis=0)
            num[o] = num.get(o, 0.0) + (w * (q - f)).sum(axis=(1, 2))
            den[o] = den.get(o, 0.0) + w.sum(axis=(1, 2))
    shift = {}
    for o in outs:
        d = np.where(den[o] > 0, num[o] / np.maximum(den[o], 1.0), 0.0).reshape(-1, per)
        d[:, :5] = 0.0  # box offsets and objectness stay as quantised
        shift[o] = d.reshape(-1).astype(np.float32)
    return shift


def correct_class_bias(fp32_path: str | Path, int8_path: str | Path, blobs: list[np.ndarray], n_classes: int,
                       obj_prob: float = 0.3) -> dict[str, np.ndarray]:
    """Subtract :func:`class_logit_shift` from the float head convs' biases of ``int8_path`` (rewritten in place).

    Raises ValueError when a head conv is quantised (its bias is no float initialiser) or has no bias.
    Returns the shifts applied, per head output name.
    """
    import onnx
    from onnx import numpy_helper

    shift = class_logit_shift(fp32_path, int8_path, blobs, n_classes, obj_prob)
    m = onnx.load(str(int8_path))
    inits = {t.name: t for t in m.graph.initializer}
    for o, d in shift.items():
        conv = next((n for n in m.graph.node if n.op_type == "Conv" and o in n.output), None)
        if conv is None or len(conv.input) < 3 or conv.input[2] not in inits:
            raise ValueError(f"head {o}: no float conv with a bias writes it (keep the head convs in float)")
        b = inits[conv.input[2]]
        arr = numpy_helper.to_array(b)
        if arr.dtype != np.float32 or arr.shape != d.shape:
            raise ValueError(f"head {o}: bias {b.name} is {arr.dtype} {arr.shape}, expected float32 {d.shape}")
        b.CopyFrom(numpy_helper.from_array((arr - d).astype(np.float32), b.name))
    onnx.save(m, str(int8_path))
    return shift
