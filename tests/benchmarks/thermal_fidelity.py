"""Thermal renderer against real thermal video: how targets look, class by class, at equal blob size.

Real: every 18th frame of the ir split's ``train`` videos (the detector's training videos; val
and tune are never read). Rendered: 600 random thermal frames with scenery (seed 4242, not a
training or held-out seed), rendered in this run by :func:`simulators.frame_dataset.build_dataset`.
Per target, on the 8-bit grey frame: the surround's median and robust spread (a ring around the
label box), the hot blob (pixels over the surround by max(4 sigma, 8 DN), the components with
>= 20 % of the largest's area), and of that blob its width / height, fill (blob pixels over its
bounding box), mean and peak contrast (DN), the 10th percentile of a 2-pixel ring around it (a
dark rim: negative), and the label's height over the blob's (real labels are hand-drawn and
loose; rendered ones are the drawn shape's box). Grouped by class and blob height band.
Writes ``results/thermal_fidelity.{json,md}``; skipped (with a note) without ``../shared``.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a script, as make bench does

from services.detector.real_video import (
    DEFAULT_ROOT,
    iter_labelled_frames,
    load_split,
    load_video_labels,
)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SPLIT = ROOT / "services" / "detector" / "splits" / "drone-videos-ir-v1.json"
BANDS_PX = ((4, 7), (7, 12), (12, 24), (24, 80))
CLASSES = ("quadrotor", "helicopter", "bird", "airplane")
KEYS = ("aspect", "fill", "mean_dn", "peak_dn", "rim_dn", "label_over_blob_h")


def blob_stats(grey: np.ndarray, box) -> dict | None:
    """The hot blob inside one label box of an (H, W) uint8 white-hot frame (see the module doc)."""
    x1, y1, x2, y2 = box
    w, h = x2 - x1, y2 - y1
    H, W = grey.shape
    m = int(max(6, 0.8 * max(w, h)))
    X1, Y1, X2, Y2 = int(max(0, x1 - m)), int(max(0, y1 - m)), int(min(W, x2 + m)), int(min(H, y2 + m))
    if X2 - X1 < w + 4 or Y2 - Y1 < h + 4:
        return None
    patch = grey[Y1:Y2, X1:X2].astype(np.float32)
    ix1, iy1, ix2, iy2 = int(np.floor(x1)) - X1, int(np.floor(y1)) - Y1, int(np.ceil(x2)) - X1, int(np.ceil(y2)) - Y1
    inside = np.zeros(patch.shape, bool)
    inside[max(0, iy1 - 2):iy2 + 2, max(0, ix1 - 2):ix2 + 2] = True
    ring = patch[~inside]
    if ring.size < 20:
        return None
    med = float(np.median(ring))
    sigma = float(1.4826 * np.median(np.abs(ring - med))) + 0.5
    d = patch[iy1:iy2, ix1:ix2] - med
    hot = d > max(4 * sigma, 8.0)
    if not hot.any():
        return None
    n, lab, st, _ = cv2.connectedComponentsWithStats(hot.astype(np.uint8), connectivity=8)
    big = int(st[1:, cv2.CC_STAT_AREA].max())
    blob = np.isin(lab, [i for i in range(1, n) if st[i, cv2.CC_STAT_AREA] >= 0.2 * big])
    ys, xs = np.nonzero(blob)
    bw, bh = xs.max() - xs.min() + 1, ys.max() - ys.min() + 1
    full = np.zeros(patch.shape, np.uint8)
    full[iy1:iy2, ix1:ix2] = blob
    around = (cv2.dilate(full, np.ones((5, 5), np.uint8)) > 0) & (full == 0)
    return {"blob_h": float(bh), "aspect": float(bw / bh), "fill": float(blob.sum() / (bw * bh)),
            "mean_dn": float(d[blob].mean()), "peak_dn": float(d.max()),
            "rim_dn": float(np.percentile(patch[around] - med, 10)) if around.any() else 0.0,
            "label_over_blob_h": float(h / bh)}


def _targets(frames_and_labels) -> list[dict]:
    out = []
    for bgr, labels in frames_and_labels:
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        for cls, box in labels:
            if 3 <= box[3] - box[1] <= 120 and (s := blob_stats(grey, box)) is not None:
                out.append({"cls": cls, **s})
    return out


def real_targets(every: int = 18) -> list[dict]:
    def frames():
        for name in load_split(SPLIT)["train"]:
            video = load_video_labels(DEFAULT_ROOT / "ir" / f"{name}.json")
            for i, bgr in iter_labelled_frames(video, every=every):
                yield bgr, list(zip(video.classes[i], video.boxes[i].tolist()))
    return _targets(frames())


def rendered_targets(n_frames: int = 600, seed: int = 4242) -> list[dict]:
    from simulators.frame_dataset import build_dataset

    with tempfile.TemporaryDirectory() as tmp:
        d = build_dataset(Path(tmp) / "r", n_frames, seed, store="array", scale=1.0, frames_per_camera=4,
                          scenery=True, modality="thermal")
        recs = json.loads((d / "labels.json").read_text())
        arr = np.load(d / "frames.npy")
        return _targets((arr[i], [(lab["cls"], lab["bbox_px"]) for lab in r["labels"] if lab["detectable"]])
                        for i, r in enumerate(recs))


def summarise(rows: list[dict]) -> dict:
    out = {}
    for cls in CLASSES:
        for lo, hi in BANDS_PX:
            r = [x for x in rows if x["cls"] == cls and lo <= x["blob_h"] < hi]
            if len(r) >= 5:
                out[f"{cls} {lo}-{hi}"] = {"n": len(r), **{k: round(float(np.median([x[k] for x in r])), 2) for k in KEYS}}
    return out


def main() -> int:
    if not (DEFAULT_ROOT / "ir").is_dir():
        print(f"no thermal videos at {DEFAULT_ROOT / 'ir'}: skipped")
        return 0
    t0 = time.time()
    real, rendered = summarise(real_targets()), summarise(rendered_targets())
    res = {"written": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "real": real, "rendered": rendered,
           "wall_s": round(time.time() - t0, 1)}
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "thermal_fidelity.json").write_text(json.dumps(res, indent=1))
    lines = ["## thermal fidelity\n",
             (f"Rendered thermal targets against the real thermal training videos (`tests/benchmarks/thermal_fidelity.py`; "
             f"{res['written']}): medians per class and blob height band (px). aspect = blob width / height; fill = "
             "blob pixels / its box; mean, peak: contrast over the surround, DN; rim: 10th percentile of a 2-px ring "
             "around the blob less the surround, DN (a dark halo is negative); label/blob: label height over blob "
             "height (real labels are hand-drawn, loose).\n"),
             "| class, blob px | n real / rendered | aspect | fill | mean DN | peak DN | rim DN | label/blob h |",
             "|---|---|---|---|---|---|---|---|"]
    def order(key: str) -> tuple:
        cls, band = key.split()
        return CLASSES.index(cls), int(band.split("-")[0])

    def cell(a: dict | None, b: dict | None, k: str) -> str:
        return f"{a[k] if a else '-'} / {b[k] if b else '-'}"

    for key in sorted(set(real) | set(rendered), key=order):
        a, b = real.get(key), rendered.get(key)
        lines.append(f"| {key} | {a['n'] if a else 0} / {b['n'] if b else 0} | "
                     + " | ".join(cell(a, b, k) for k in KEYS) + " |")
    lines.append("\nEach cell: real / rendered.")
    (HERE / "results" / "thermal_fidelity.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
