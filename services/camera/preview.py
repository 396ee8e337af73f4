"""Annotated preview frames, as the paper's Figure 10 shows them: box, class, score, track id."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from common.messages import CameraDetections

__all__ = ["PreviewWriter", "annotate"]

_COLOURS = {"helicopter": (0, 165, 255), "quadrotor": (0, 0, 255), "bird": (255, 160, 0), "airplane": (200, 200, 200)}


def annotate(bgr: np.ndarray, msg: CameraDetections) -> np.ndarray:
    """A copy of ``bgr`` with every detection of ``msg`` drawn on it."""
    out = bgr.copy()
    for d in msg.detections:
        cls = max(d.class_scores, key=d.class_scores.get)
        colour = _COLOURS.get(cls, (0, 255, 0))
        x1, y1, x2, y2 = (round(v) for v in d.bbox_px)
        cv2.rectangle(out, (x1, y1), (x2, y2), colour, 2)
        label = f"{cls} {d.score:.2f}" + ("" if d.track_id is None else f" id {d.track_id}")
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
        y_text = y1 - 4 if y1 - th - 6 >= 0 else y2 + th + 4
        cv2.rectangle(out, (x1, y_text - th - 3), (x1 + tw + 2, y_text + 3), colour, -1)
        cv2.putText(out, label, (x1 + 1, y_text), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    stamp = f"{msg.camera_id} seq {msg.seq} {len(msg.detections)} det {msg.processing_ms:.1f} ms"
    cv2.putText(out, stamp, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class PreviewWriter:
    """Writes ``<dir>/<camera>_<seq>.jpg`` for each published frame (JPEG quality 85)."""

    def __init__(self, directory: str | Path):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.written = 0

    def write(self, bgr: np.ndarray, msg: CameraDetections) -> Path:
        path = self.dir / f"{msg.camera_id}_{msg.seq:08d}.jpg"
        cv2.imwrite(str(path), annotate(bgr, msg), [cv2.IMWRITE_JPEG_QUALITY, 85])
        self.written += 1
        return path
