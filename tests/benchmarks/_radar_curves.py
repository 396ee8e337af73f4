"""Curves over SNR for the radar robustness benchmark: accuracy per class and motion state, calibration.

:func:`snr_curves` bins detected dwells by SNR (:data:`CURVE_EDGES_DB`) and gives, per
group (all, each class, each motion state), the accuracy, the mean top score and the count
per bin; :func:`draw_curves` draws them with OpenCV into one PNG (three panels: per class,
per motion state, accuracy against mean confidence). No matplotlib on the edge box.
"""

from __future__ import annotations

import itertools

import cv2
import numpy as np

__all__ = ["CURVE_EDGES_DB", "draw_curves", "snr_curves"]

CURVE_EDGES_DB = (2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 20.0, 25.0, 30.0, 40.0, 60.0)
COLOURS = [(200, 80, 0), (0, 140, 0), (0, 0, 200), (160, 0, 160), (0, 150, 200), (90, 90, 90)]
W, H = 760, 300


def snr_curves(snr_db: np.ndarray, right: np.ndarray, conf: np.ndarray, groups: dict[str, np.ndarray]) -> dict:
    """{group: {"snr_mid_db", "accuracy", "confidence", "n"}} per SNR bin (None where the bin is empty)."""
    edges = np.asarray(CURVE_EDGES_DB)
    out = {}
    for name, m in groups.items():
        acc, cf, n, mid = [], [], [], []
        for lo, hi in itertools.pairwise(edges):
            sel = m & (snr_db >= lo) & (snr_db < hi)
            mid.append(round(float(0.5 * (lo + hi)), 2))
            n.append(int(sel.sum()))
            acc.append(round(float(right[sel].mean()), 3) if sel.any() else None)
            cf.append(round(float(conf[sel].mean()), 3) if sel.any() else None)
        out[name] = {"snr_mid_db": mid, "accuracy": acc, "confidence": cf, "n": n}
    return out


def _panel(title: str, series: list[tuple[str, list, list]], x_range=(0.0, 50.0), y_range=(0.0, 1.0)) -> np.ndarray:
    img = np.full((H, W, 3), 255, np.uint8)
    x0, x1, y0, y1 = 60, W - 170, 30, H - 40
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)

    def px(x, y):
        return (int(x0 + (x - x_range[0]) / (x_range[1] - x_range[0]) * (x1 - x0)),
                int(y1 - (y - y_range[0]) / (y_range[1] - y_range[0]) * (y1 - y0)))

    for yv in np.arange(y_range[0], y_range[1] + 1e-9, 0.1):
        p = px(x_range[0], yv)
        cv2.line(img, (x0, p[1]), (x1, p[1]), (225, 225, 225), 1)
        cv2.putText(img, f"{yv:.1f}", (20, p[1] + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    for xv in range(int(x_range[0]), int(x_range[1]) + 1, 10):
        p = px(xv, y_range[0])
        cv2.putText(img, f"{xv}", (p[0] - 8, y1 + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    for i, (name, xs, ys) in enumerate(series):
        col = COLOURS[i % len(COLOURS)]
        pts = [px(x, min(max(y, y_range[0]), y_range[1])) for x, y in zip(xs, ys) if y is not None]
        if len(pts) > 1:
            cv2.polylines(img, [np.array(pts, np.int32)], False, col, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 3, col, -1)
        cv2.putText(img, name, (x1 + 10, y0 + 15 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1, cv2.LINE_AA)
    cv2.putText(img, title, (x0, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "SNR, dB", (W // 2 - 60, H - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def draw_curves(curves: dict, classes: tuple[str, ...], motions: tuple[str, ...], path: str, title: str) -> None:
    """One PNG: accuracy over SNR per class, per motion state, and accuracy vs mean confidence."""
    c = curves
    p1 = _panel(f"{title}: accuracy per class", [(k, c[k]["snr_mid_db"], c[k]["accuracy"])
                                                 for k in ("all", *classes) if k in c])
    p2 = _panel("accuracy per motion state", [(k, c[k]["snr_mid_db"], c[k]["accuracy"]) for k in motions if k in c])
    p3 = _panel("all dwells: accuracy and mean top score (calibration)",
                [("accuracy", c["all"]["snr_mid_db"], c["all"]["accuracy"]),
                 ("mean score", c["all"]["snr_mid_db"], c["all"]["confidence"])])
    if not cv2.imwrite(str(path), np.vstack([p1, p2, p3])):
        raise OSError(f"cannot write {path}")
