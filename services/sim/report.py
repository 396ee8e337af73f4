"""The run report: summary JSON + Markdown, a top-down map and per-camera snapshots (OpenCV).

* ``map.png`` -- rooftops, camera fields of view and radar beams (from the shared sensor
  models), the site's protected zones, the true target paths (from the scenario) and the
  fused tracks (alert positions by track id);
* ``snapshot-<camera>.png`` -- the camera's frame (re-rendered: playback is deterministic)
  with the camera agent's boxes and the radar detections of the same moment projected with
  the same camera model (the paper's Figures 10-11), and a zoom on the first target.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from common.sensors import build_cameras, build_radars
from simulators.truth import radar_max_range_m

__all__ = ["draw_map", "draw_rooftops", "draw_scale", "draw_sensors", "draw_snapshot", "plan_canvas", "write_report"]

CLASS_BGR = {"helicopter": (40, 40, 220), "quadrotor": (200, 90, 20), "bird": (30, 160, 30), "airplane": (160, 60, 160),
             "unknown": (128, 128, 128)}


def _palette(i: int) -> tuple[int, int, int]:
    hsv = np.uint8([[[(i * 47) % 180, 200, 220]]])
    return tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])


def plan_canvas(pts_enu_m: np.ndarray, size_px: tuple[int, int], margin: float = 0.12):
    """A blank top-down canvas fitting ``pts_enu_m`` (N, 2): ``(img, px, scale_px_per_m, span_m)``;
    ``px(p)`` maps an ENU point (east right, north up) to pixel coordinates."""
    pts = np.asarray(pts_enu_m, float).reshape(-1, 2)
    lo, hi = pts.min(0), pts.max(0)
    span = max(float((hi - lo).max()), 1.0)
    lo, hi = lo - margin * span, hi + margin * span
    w, h = size_px
    scale = min((w - 40) / max(hi[0] - lo[0], 1e-9), (h - 80) / max(hi[1] - lo[1], 1e-9))

    def px(p) -> tuple[int, int]:
        return (int(20 + (p[0] - lo[0]) * scale), int(h - 60 - (p[1] - lo[1]) * scale))

    return np.full((h, w, 3), 250, np.uint8), px, scale, span


def draw_sensors(img: np.ndarray, site, px, reach_m: float, camera_labels: bool = True) -> np.ndarray:
    """Radar beams (shaded, to the radar's range or ``reach_m``), camera fields of view (grey lines),
    rooftops (squares); returns the image."""
    cams, rads = build_cameras(site), build_radars(site)
    for rc in site.radars:
        g = rads[rc.id]
        rng = min(radar_max_range_m(rc), reach_m)
        half = np.radians(rc.link.beamwidth_az_deg) / 2
        a = np.linspace(rc.yaw_rad - half, rc.yaw_rad + half, 40)
        poly = [g.position_enu_m[:2]] + [g.position_enu_m[:2] + rng * np.array([np.sin(x), np.cos(x)]) for x in a]
        over = img.copy()
        cv2.fillPoly(over, [np.array([px(p) for p in poly], np.int32)], (235, 215, 200))
        img = cv2.addWeighted(over, 0.5, img, 0.5, 0)
    for cc in site.cameras:
        cam = cams[cc.id]
        half = np.arctan(cam.image_size_px[0] / 2 / cam.K[0, 0])
        o = cam.position_enu_m[:2]
        for sgn in (-1, 1):
            a = cc.yaw_rad + sgn * half
            cv2.line(img, px(o), px(o + reach_m * np.array([np.sin(a), np.cos(a)])), (170, 170, 170), 1, cv2.LINE_AA)
        if camera_labels:
            a = cc.yaw_rad
            cv2.putText(img, cc.id, px(o + 0.08 * reach_m * np.array([np.sin(a), np.cos(a)])),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    return img


def draw_rooftops(img: np.ndarray, site, px) -> None:
    from common.sensors import rooftop_enu_m

    for roof in site.rooftops:
        p = px(rooftop_enu_m(site, roof.id)[:2])
        cv2.rectangle(img, (p[0] - 6, p[1] - 6), (p[0] + 6, p[1] + 6), (60, 60, 60), -1)
        cv2.putText(img, roof.id, (p[0] + 8, p[1] + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (40, 40, 40), 1, cv2.LINE_AA)


def draw_scale(img: np.ndarray, span_m: float, scale: float, text: str = "") -> None:
    """A scale bar (1, 2 or 5 x a power of ten metres) and ``text`` along the bottom edge."""
    h = img.shape[0]
    mag = 10 ** np.floor(np.log10(max(span_m / 4, 1e-3)))
    bar_m = max(m * mag for m in (1, 2, 5) if m * mag <= max(span_m / 4, 1e-3))
    cv2.line(img, (10, h - 12), (10 + int(bar_m * scale), h - 12), (0, 0, 0), 2)
    cv2.putText(img, f"{bar_m:g} m   {text}".rstrip(), (16 + int(bar_m * scale), h - 8), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (0, 0, 0), 1, cv2.LINE_AA)


def draw_map(scenario, alerts: list[dict], size_px: tuple[int, int] = (1000, 800)) -> np.ndarray:
    """Top-down map (BGR) of the site frame: x east to the right, y north up."""
    site = scenario.site
    cams, rads = build_cameras(site), build_radars(site)
    ts = np.arange(0.0, scenario.duration_s, 0.25)
    paths: dict[int, list] = {}
    for t in ts:
        for s in scenario.states_at(float(t)):
            paths.setdefault(s.target_id, []).append((s.p_enu_m[:2].copy(), s.cls))
    pts = [p for v in paths.values() for p, _ in v] + [c.position_enu_m[:2] for c in cams.values()] + \
          [r.position_enu_m[:2] for r in rads.values()]
    pts = np.array(pts, float).reshape(-1, 2)
    img, px, scale, span = plan_canvas(pts, size_px)
    h = size_px[1]
    reach = 1.3 * max(float(np.max(np.linalg.norm(pts[:, None] - pts[None], axis=2))), 1.0)
    img = draw_sensors(img, site, px, reach)
    from common.zones_config import prism_enu

    for zone in site.zones:  # protected zones (issue 16): outline and name
        poly = np.array([px(p) for p in prism_enu(zone, site.site.origin)[0]], np.int32)
        cv2.polylines(img, [poly], True, (40, 40, 160), 2, cv2.LINE_AA)
        cv2.putText(img, f"zone {zone.name}", tuple(int(x) for x in poly.min(0) + [4, 14]), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (40, 40, 160), 1, cv2.LINE_AA)
    draw_rooftops(img, site, px)
    for tid, v in paths.items():
        line = np.array([px(p) for p, _ in v], np.int32)
        col = CLASS_BGR.get(v[0][1], (0, 0, 0))
        cv2.polylines(img, [line], False, col, 2, cv2.LINE_AA)
        cv2.putText(img, f"T{tid} {v[0][1]}", tuple(line[0] + [4, -4]), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1,
                    cv2.LINE_AA)
    by_track: dict[int, list] = {}
    for a in alerts:
        if a.get("p_enu_m") is not None:
            by_track.setdefault(a["track_id"], []).append(a)
    for tid, seq in by_track.items():
        seq.sort(key=lambda a: a["stamp_ns"])
        col = _palette(tid)
        line = np.array([px(a["p_enu_m"][:2]) for a in seq], np.int32)
        if len(line) > 1:
            cv2.polylines(img, [line], False, col, 1, cv2.LINE_AA)
        for p in line:
            cv2.circle(img, tuple(int(x) for x in p), 3, col, -1, cv2.LINE_AA)
        cv2.putText(img, f"#{tid} {seq[-1]['label']}", tuple(line[-1] + [5, 12]), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    col, 1, cv2.LINE_AA)
    legend = "true paths: helicopter red, quadrotor blue, bird green | dots: fused tracks (#id label) | " \
             "shaded: radar beams | grey lines: camera fields of view | dark red: zones"
    cv2.putText(img, legend, (10, h - 30), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (30, 30, 30), 1, cv2.LINE_AA)
    draw_scale(img, span, scale, f"scenario {scenario.name}")
    return img


def draw_snapshot(player, camera_id: str, tick, t0_ns: int, cam_msg: dict | None, radar_msgs: list[dict]) -> np.ndarray:
    """The camera frame at ``tick`` with camera boxes (green) and projected radar detections (red)."""
    states = player.scenario.states_at(tick.t_s)
    bgr, labels = player.render_camera(tick, states)
    img = bgr.copy()
    cam = player.cameras[camera_id]
    focus = None
    for d in (cam_msg or {}).get("detections", []):
        x1, y1, x2, y2 = (int(round(v)) for v in d["bbox_px"])
        cv2.rectangle(img, (x1 - 3, y1 - 3), (x2 + 3, y2 + 3), (0, 220, 0), 2)
        best = max(d["class_scores"].items(), key=lambda kv: kv[1]) if d["class_scores"] else ("?", 0.0)
        cv2.putText(img, f"{best[0][:4]} {best[1]:.2f}", (x1, max(12, y1 - 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 220, 0), 1, cv2.LINE_AA)
        focus = focus or (d["center_uv_px"][0], d["center_uv_px"][1])
    for m in radar_msgs:
        for d in m["detections"]:
            uv, front = cam.project(np.array([d["p_enu_m"]]))
            if not front[0] or not np.all(np.isfinite(uv[0])):
                continue
            u, v = (int(round(x)) for x in uv[0])
            cv2.drawMarker(img, (u, v), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 16, 2)
            best = max(d["class_scores"].items(), key=lambda kv: kv[1]) if d["class_scores"] else ("?", 0.0)
            cv2.putText(img, f"{best[0][:4]} {best[1]:.2f}", (u + 8, v + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (0, 0, 255), 1, cv2.LINE_AA)
            focus = focus or (u, v)
    if focus is None and labels:
        focus = labels[0].center_uv_px
    h, w = img.shape[:2]
    if focus is not None:  # zoom inset, top left
        r = max(40, min(w, h) // 10)
        cx, cy = int(np.clip(focus[0], r, w - r)), int(np.clip(focus[1], r, h - r))
        crop = img[cy - r:cy + r, cx - r:cx + r]
        z = cv2.resize(crop, (min(w, h) // 3, min(w, h) // 3), interpolation=cv2.INTER_NEAREST)
        img[5:5 + z.shape[0], 5:5 + z.shape[1]] = z
        cv2.rectangle(img, (5, 5), (5 + z.shape[1], 5 + z.shape[0]), (255, 255, 255), 1)
    radars = ", ".join(sorted({m["radar_id"] for m in radar_msgs})) or "none"
    cv2.putText(img, f"{camera_id}  t={tick.t_s:.1f} s  green: camera detections (class, score), red: radar "
                f"detections projected ({radars})",
                (10, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _snapshots(scenario, result, recorded: list[dict], out: Path) -> dict[str, str]:
    from simulators.playback import Player

    player = Player(scenario)
    if "camera" in player.missing:
        return {}
    cams = {}
    radar_msgs = [r["msg"] for r in recorded if r.get("type") == "radar_detections"]
    cam_msgs: dict[tuple[str, int], dict] = {}
    for r in recorded:
        if r.get("type") == "camera_detections":
            cam_msgs[(r["msg"]["camera_id"], r["msg"]["stamp_ns"])] = r["msg"]
    t0 = result.t0_ns or 0
    speed = float(getattr(result, "speed", 1.0) or 1.0)
    for cc in scenario.site.cameras:
        ticks = [t for t in player.ticks if t.sensor_id == cc.id]
        if not ticks:
            continue

        def richness(t, cc=cc):
            m = cam_msgs.get((cc.id, t0 + int(round(t.t_s / speed * 1e9))))
            return (len(m["detections"]) if m else 0, -abs(t.t_s - scenario.duration_s / 2))

        tick = max(ticks, key=richness)
        stamp = t0 + int(round(tick.t_s / speed * 1e9))
        near = [m for m in radar_msgs if abs(m["stamp_ns"] - stamp) < 0.6e9]
        best: dict[str, dict] = {}
        for m in near:  # the dwell of each radar closest in time
            if m["radar_id"] not in best or abs(m["stamp_ns"] - stamp) < abs(best[m["radar_id"]]["stamp_ns"] - stamp):
                best[m["radar_id"]] = m
        img = draw_snapshot(player, cc.id, tick, t0, cam_msgs.get((cc.id, stamp)), list(best.values()))
        path = out / f"snapshot-{cc.id}.png"
        cv2.imwrite(str(path), img)
        cams[cc.id] = path.name
    return cams


def _marked(img, summary: dict):
    """``img`` with an INTERRUPTED banner when the run was interrupted (else unchanged)."""
    if summary["run"].get("interrupted"):
        cv2.putText(img, "INTERRUPTED RUN: partial", (10, img.shape[0] - 14), cv2.FONT_HERSHEY_SIMPLEX, 0.8,
                    (0, 0, 255), 2, cv2.LINE_AA)
    return img


def write_report(summary: dict, scenario, result, out_dir: Path) -> dict:
    """Write summary.json, summary.md, map.png and snapshots; returns their paths."""
    from services.sim.run_cmd import load_jsonl, summary_lines

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    recorded = load_jsonl(result.recorded) if result.recorded else []
    alerts = [r["msg"] for r in recorded if r.get("type") == "alert"]
    cv2.imwrite(str(out / "map.png"), _marked(draw_map(scenario, alerts), summary))
    snaps = _snapshots(scenario, result, recorded, out)
    for name in snaps.values():  # an interrupted run says so on every picture too
        img = cv2.imread(str(out / name))
        if img is not None and summary["run"].get("interrupted"):
            cv2.imwrite(str(out / name), _marked(img, summary))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    title = f"# uavfuse run: {scenario.name}" + (" (INTERRUPTED: partial)" if summary["run"].get("interrupted") else "")
    md = [title, "", scenario.spec.scenario.description, "", "```",
          *summary_lines(summary), "```", "", "![map](map.png)", ""]
    for cid, name in snaps.items():
        md += [f"## {cid}", "", f"![{cid}]({name})", ""]
    (out / "summary.md").write_text("\n".join(md))
    return {"json": str(out / "summary.json"), "markdown": str(out / "summary.md"), "map": str(out / "map.png"),
            "snapshots": {k: str(out / v) for k, v in snaps.items()}}
