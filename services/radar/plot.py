"""``radar analyze --plot``: range profile, Gabor spectrogram and cepstrum drawn with OpenCV.

Every target the chain reported is drawn (at most ``detection.max_targets``, 8 by default).
:func:`check_plot_path` refuses, before any dwell is processed, a path OpenCV could not
write: a folder that does not exist, or a name that is not ``.png``/``.jpg``/``.jpeg``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from services.radar.chain import ChainResult

__all__ = ["PLOT_SUFFIXES", "PlotPathError", "check_plot_path", "render_analysis"]

W, H = 900, 260
PLOT_SUFFIXES = (".png", ".jpg", ".jpeg")


class PlotPathError(ValueError):
    """A ``--plot`` path that cannot be written: its folder is missing or its suffix is not an image's."""


def check_plot_path(path: str | Path) -> Path:
    """``path`` if a plot can be written there, else :class:`PlotPathError` saying why."""
    p = Path(path)
    if p.suffix.lower() not in PLOT_SUFFIXES:
        raise PlotPathError(f"--plot {p}: the name must end in {', '.join(PLOT_SUFFIXES)} "
                            f"(got {p.suffix or 'no suffix'!r})")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise PlotPathError(f"--plot {p}: folder {folder} does not exist (create it first)")
    return p


def _line_plot(y: np.ndarray, x: np.ndarray, title: str, xlabel: str, marks=()) -> np.ndarray:
    img = np.full((H, W, 3), 255, np.uint8)
    x0, x1, y0, y1 = 60, W - 20, 30, H - 40
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    if y.size > 1 and np.isfinite(y).any():
        lo, hi = np.nanmin(y), np.nanmax(y)
        hi = hi if hi > lo else lo + 1
        px = x0 + (x - x[0]) / max(x[-1] - x[0], 1e-12) * (x1 - x0)
        py = y1 - (y - lo) / (hi - lo) * (y1 - y0)
        pts = np.column_stack([px, py]).astype(np.int32)
        cv2.polylines(img, [pts], False, (160, 60, 0), 1, cv2.LINE_AA)
        for m in marks:
            mx = int(x0 + (m - x[0]) / max(x[-1] - x[0], 1e-12) * (x1 - x0))
            cv2.line(img, (mx, y0), (mx, y1), (0, 0, 220), 1)
        cv2.putText(img, f"{hi:.3g}", (4, y0 + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
        cv2.putText(img, f"{lo:.3g}", (4, y1), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
        cv2.putText(img, f"{x[0]:.3g}", (x0, y1 + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
        cv2.putText(img, f"{x[-1]:.3g}", (x1 - 40, y1 + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    cv2.putText(img, title, (x0, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (W // 2 - 40, H - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _spectrogram(power: np.ndarray, f_hz: np.ndarray, t_s: np.ndarray, title: str) -> np.ndarray:
    db = 10 * np.log10(np.maximum(power, 1e-30))
    hi = db.max()
    img8 = np.clip((db - (hi - 50)) / 50 * 255, 0, 255).astype(np.uint8)[::-1]  # +Doppler up
    img = cv2.applyColorMap(cv2.resize(img8, (W - 80, H * 2 - 70), interpolation=cv2.INTER_NEAREST),
                            cv2.COLORMAP_VIRIDIS)
    canvas = np.full((H * 2, W, 3), 255, np.uint8)
    canvas[30: 30 + img.shape[0], 60: 60 + img.shape[1]] = img
    cv2.putText(canvas, title, (60, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(canvas, f"{f_hz[-1] / 1e3:+.1f} kHz", (2, 40), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1)
    cv2.putText(canvas, f"{f_hz[0] / 1e3:+.1f} kHz", (2, 30 + img.shape[0]), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                (0, 0, 0), 1)
    cv2.putText(canvas, f"time 0 .. {t_s[-1] * 1e3:.0f} ms", (W // 2 - 60, H * 2 - 15), cv2.FONT_HERSHEY_SIMPLEX,
                0.4, (0, 0, 0), 1)
    return canvas


def render_analysis(result: ChainResult, path: str) -> None:
    """Write a PNG: range profile, then per target its Gabor spectrogram and cepstrum."""
    panels = [_line_plot(10 * np.log10(np.maximum(result.profile, 1e-30)), result.range_axis_m,
                         "range profile (clutter suppressed, integrated), dB", "range, m",
                         [t.detection.range_m for t in result.targets])]
    for i, t in enumerate(result.targets):
        s = t.spectrogram
        panels.append(_spectrogram(s.power, s.f_hz, s.t_s, f"target {i}: Gabor spectrogram at "
                                   f"{t.detection.range_m:.1f} m ({t.label})"))
        f = t.features
        sel = (f.cepstrum_q_s > 1e-3) & (f.cepstrum_q_s < 0.05)
        marks = [1.0 / f.flash_rate_hz] if f.flash_rate_hz else []
        panels.append(_line_plot(f.cepstrum[sel], f.cepstrum_q_s[sel] * 1e3 if sel.any() else np.zeros(0),
                                 f"target {i}: cepstrum of the flash envelope (flash rate "
                                 f"{f.flash_rate_hz or 0:.1f} Hz)", "quefrency, ms",
                                 [m * 1e3 for m in marks]))
    if not cv2.imwrite(str(path), np.vstack(panels)):
        raise OSError(f"cannot write {path}")
