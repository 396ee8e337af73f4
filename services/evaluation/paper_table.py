"""The paper's Tables 1-3 layout from this system's own measurements.

One column per target (the paper's "group" x "UAV type"), rows::

    UAV type | Coordinate in the image | Recognition accuracy by YOLOv3 | Coordinate by radar |
    Transformed coordinate | Recognition accuracy by radar |
    Recognition accuracy by the proposed system | Improved accuracy

"Coordinate in the image" is the mean matched camera detection centre; "transformed
coordinate" is the mean radar position projected into the same camera with the shared
camera model (:meth:`PinholeCamera.project`); accuracies are mean scores given to the
true class (the paper's "recognition accuracy"); "improved accuracy" is
``(fused - weaker) / weaker`` (:func:`common.decision.improvement`) when both sensors
produced a score. A sensor that matched nothing prints "Failed".
"""

from __future__ import annotations

import numpy as np

from common.config import SiteConfig
from common.decision import improvement
from common.sensors import build_cameras

__all__ = ["PAPER_NAMES", "format_paper_table", "paper_columns", "paper_table"]

PAPER_NAMES = {"helicopter": "Helicopter", "quadrotor": "4-rotor drone", "bird": "Bird"}
ROWS = ("UAV type", "Coordinate in the image", "Recognition accuracy by YOLOv3", "Coordinate by radar",
        "Transformed coordinate", "Recognition accuracy by radar", "Recognition accuracy by the proposed system",
        "Improved accuracy")


def paper_columns(score: dict, site: SiteConfig) -> list[dict]:
    """Per-target table columns from :func:`services.evaluation.score.score_run` output."""
    cams = build_cameras(site)
    kinds = {c.id: "camera" for c in site.cameras} | {r.id: "radar" for r in site.radars}
    cols = []
    for tid, t in sorted(score["per_target"].items(), key=lambda kv: int(kv[0])):
        cam = next((s for s in t["sensors"] if kinds.get(s) == "camera" and t["sensors"][s]["uv"]), None)
        rad = next((s for s in t["sensors"] if kinds.get(s) == "radar" and t["sensors"][s]["p"]), None)
        col = {"target_id": int(tid), "cls": t["cls"], "image_px": None, "camera_score": None, "radar_enu_m": None,
               "transformed_px": None, "radar_score": None, "fused_score": None, "improvement": None}
        if cam:
            col["image_px"] = [float(x) for x in np.mean(t["sensors"][cam]["uv"], axis=0)]
            col["camera_score"] = float(np.mean(t["sensors"][cam]["scores"]))
        if rad:
            p = np.mean(t["sensors"][rad]["p"], axis=0)
            col["radar_enu_m"] = [float(x) for x in p]
            cam_for_proj = cam or next((c for c in cams), None)
            if cam_for_proj is not None:
                uv, front = cams[cam_for_proj].project(p[None])
                if front[0]:
                    col["transformed_px"] = [float(x) for x in uv[0]]
            col["radar_score"] = float(np.mean(t["sensors"][rad]["scores"]))
        if t["fused_true_scores"]:
            col["fused_score"] = float(np.mean(t["fused_true_scores"]))
        singles = [s for s in (col["camera_score"], col["radar_score"]) if s is not None]
        if col["fused_score"] is not None and len(singles) == 2 and min(singles) > 0:
            col["improvement"] = improvement(col["fused_score"], min(singles))
        cols.append(col)
    return cols


def _fmt(v, kind: str) -> str:
    if v is None:
        return "Failed" if kind != "pct" else "-"
    if kind == "px":
        return f"({v[0]:.0f}, {v[1]:.0f})"
    if kind == "m":
        return f"({v[0]:.1f}, {v[1]:.1f}, {v[2]:.1f})"
    if kind == "pct":
        return f"{100 * v:.1f}%"
    return f"{v:.2f}"


def format_paper_table(title: str, columns: list[dict]) -> str:
    """The paper's layout as fixed-width text (rows = quantities, columns = targets)."""
    cells = [[PAPER_NAMES.get(c["cls"], c["cls"]) for c in columns],
             [_fmt(c["image_px"], "px") for c in columns],
             [_fmt(c["camera_score"], "s") for c in columns],
             [_fmt(c["radar_enu_m"], "m") for c in columns],
             [_fmt(c["transformed_px"], "px") for c in columns],
             [_fmt(c["radar_score"], "s") for c in columns],
             [_fmt(c["fused_score"], "s") for c in columns],
             [_fmt(c["improvement"], "pct") for c in columns]]
    w0 = max(len(r) for r in ROWS)
    widths = [max(len(cells[r][i]) for r in range(len(ROWS))) for i in range(len(columns))]
    lines = [title]
    for name, row in zip(ROWS, cells):
        lines.append(f"{name:<{w0}}  " + "  ".join(f"{v:>{w}}" for v, w in zip(row, widths)))
    return "\n".join(lines)


def paper_table(score: dict, site: SiteConfig, title: str) -> str:
    """:func:`paper_columns` then :func:`format_paper_table`: the table text for one scenario."""
    return format_paper_table(title, paper_columns(score, site))
