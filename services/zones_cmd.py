"""``uavfuse zones check --site S``: the zones over the site plan (PNG) and each zone's sensor coverage by altitude.

For every zone of the site's ``[[zones]]`` and each altitude (``--altitudes``, metres above
the zone's ``heights_above`` reference; default five levels from the floor to the ceiling,
capped at ``MAX_DEFAULT_ALT_M``), a grid of points inside the polygon (``--grid-m`` spacing)
is tested against every sensor's field of view with the shared sensor models
(:class:`services.fusion.observations.SensorSuite`: camera image bounds, radar beam and
instrumented range). Per level it reports the share of the zone's area seen by each sensor,
by a *ranged* combination (a radar, or cameras on two rooftops: a 3D fix), by one rooftop's
cameras only (bearing-only: zone events are ``possible`` there), and by nothing.

Findings: a level with more than ``GAP_SHARE`` of its area seen by no sensor is a
coverage gap; one where more than that is bearing-only is weak coverage. The PNG shows the
rooftops, camera fields of view, radar beams and the zones (outline, name, floor-ceiling),
each zone shaded by its ranged coverage at its lowest checked level.

Exit codes: 0 (findings are printed, not fatal), 5 with ``--fail-on-gaps`` when a gap is
found, 2 bad site file or arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from common import exitcodes

__all__ = ["GAP_SHARE", "add_arguments", "coverage", "draw_plan", "run"]

GAP_SHARE = 0.05
MAX_DEFAULT_ALT_M = 150.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", choices=["check"], help="check: draw the zones and list their coverage")
    p.add_argument("--site", default=os.environ.get("UAVFUSE_SITE"), help="site TOML (env UAVFUSE_SITE)")
    p.add_argument("--out", default=None, help="PNG to write (default: zones-<site>.png here)")
    p.add_argument("--altitudes", default=None, metavar="M,M,...", help="levels above each zone's reference, m")
    p.add_argument("--grid-m", type=float, default=5.0, help="grid spacing inside each zone, metres")
    p.add_argument("--json", action="store_true", help="print the coverage as JSON")
    p.add_argument("--fail-on-gaps", action="store_true", help="exit 5 when a zone has a coverage gap")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def _levels(zone, floor_z: float, ceil_z: float, given: list[float] | None) -> list[tuple[float, float]]:
    """(altitude above the zone's reference m, ENU z m) per level."""
    base = floor_z - zone.floor_m
    if given:
        return [(a, base + a) for a in given if zone.floor_m <= a <= zone.ceiling_m]
    top = min(zone.ceiling_m, zone.floor_m + MAX_DEFAULT_ALT_M)
    lo = zone.floor_m + min(10.0, 0.1 * (top - zone.floor_m))
    return [(float(a), base + float(a)) for a in np.linspace(lo, top, 5)]


def coverage(site, altitudes: list[float] | None = None, grid_m: float = 5.0) -> list[dict]:
    """Per zone and level: shares of the zone's area seen per sensor, ranged, bearing-only, none; findings."""
    from common.zones_config import inside_polygon, prism_enu
    from services.fusion.observations import SensorSuite

    suite = SensorSuite(site)
    out = []
    for zone in site.zones:
        poly, floor_z, ceil_z = prism_enu(zone, site.site.origin)
        lo, hi = poly.min(0), poly.max(0)
        xs, ys = np.arange(lo[0], hi[0] + grid_m, grid_m), np.arange(lo[1], hi[1] + grid_m, grid_m)
        grid = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        grid = grid[inside_polygon(poly, grid)]
        if len(grid) == 0:
            grid = poly.mean(0, keepdims=True)
        levels, findings = [], []
        for alt_m, z in _levels(zone, floor_z, ceil_z, altitudes):
            p = np.column_stack([grid, np.full(len(grid), z)])
            seen = {s: suite.sees_many(s, p) for s in suite.sensor_ids}
            radar = np.zeros(len(p), bool)
            roofs_with_cam: dict[str, np.ndarray] = {}
            for s, v in seen.items():
                if suite.kind_of[s] == "radar":
                    radar |= v
                else:
                    r = suite.rooftop_of[s]
                    roofs_with_cam[r] = roofs_with_cam.get(r, np.zeros(len(p), bool)) | v
            n_roofs = np.sum(list(roofs_with_cam.values()), axis=0) if roofs_with_cam else np.zeros(len(p))
            ranged = radar | (n_roofs >= 2)
            bearing_only = ~ranged & (n_roofs == 1)
            none = ~ranged & ~bearing_only
            lvl = {"alt_m": round(alt_m, 1), "enu_z_m": round(z, 1), "points": int(len(p)),
                   "sensors": {s: round(float(v.mean()), 3) for s, v in seen.items() if v.any()},
                   "ranged": round(float(ranged.mean()), 3), "bearing_only": round(float(bearing_only.mean()), 3),
                   "none": round(float(none.mean()), 3)}
            levels.append(lvl)
            if lvl["none"] > GAP_SHARE:
                findings.append(f"coverage gap: {lvl['none']:.0%} of zone {zone.name} at {alt_m:.0f} m is seen by "
                                "no sensor (no zone event can come from there)")
            if lvl["bearing_only"] > GAP_SHARE:
                findings.append(f"weak coverage: {lvl['bearing_only']:.0%} of zone {zone.name} at {alt_m:.0f} m is "
                                "seen by one rooftop's cameras only (bearing-only: events there are 'possible')")
        out.append({"zone": zone.name, "floor_m": zone.floor_m, "ceiling_m": zone.ceiling_m,
                    "heights_above": zone.heights_above, "levels": levels, "findings": findings,
                    "polygon_enu_m": poly.round(2).tolist()})
    return out


def draw_plan(site, cov: list[dict], size_px: tuple[int, int] = (1000, 800)) -> np.ndarray:
    """Top-down site plan (BGR): rooftops, camera fields of view, radar beams, zones shaded by ranged coverage."""
    import cv2

    from common.sensors import rooftop_enu_m
    from services.sim.report import draw_rooftops, draw_scale, draw_sensors, plan_canvas

    pts = np.concatenate([np.asarray(c["polygon_enu_m"]) for c in cov]
                         + [np.array([rooftop_enu_m(site, r.id)[:2]]) for r in site.rooftops])
    img, px, scale, span = plan_canvas(pts, size_px, margin=0.15)
    img = draw_sensors(img, site, px, 1.5 * span, camera_labels=False)
    for c in cov:
        poly = np.array([px(p) for p in c["polygon_enu_m"]], np.int32)
        ranged = c["levels"][0]["ranged"] if c["levels"] else 0.0
        col = (60, int(80 + 150 * ranged), int(220 - 170 * ranged))  # red (no 3D fix) .. green (all ranged)
        over = img.copy()
        cv2.fillPoly(over, [poly], col)
        img = cv2.addWeighted(over, 0.35, img, 0.65, 0)
        cv2.polylines(img, [poly], True, (40, 40, 160), 2, cv2.LINE_AA)
        label = f"{c['zone']} {c['floor_m']:g}-{c['ceiling_m']:g} m ({c['heights_above']}), ranged {ranged:.0%}"
        cv2.putText(img, label, tuple(int(x) for x in poly.mean(0)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (20, 20, 120),
                    1, cv2.LINE_AA)
    draw_rooftops(img, site, px)
    legend = (f"site {site.site.name}: zones shaded by the share with a 3D fix (radar or 2 rooftops) at their lowest "
              "checked level | blue: radar beams | grey: camera fields of view")
    cv2.putText(img, legend, (10, img.shape[0] - 30), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (30, 30, 30), 1, cv2.LINE_AA)
    draw_scale(img, span, scale)
    return img


def run(args: argparse.Namespace) -> int:
    import cv2

    from common.config import ConfigError, load_site
    from common.logs import setup_logging

    setup_logging(args.log_level)
    try:
        if not args.site:
            raise ValueError("give --site FILE (or UAVFUSE_SITE)")
        site = load_site(args.site)
        alts = [float(x) for x in args.altitudes.split(",")] if args.altitudes else None
        if args.grid_m <= 0:
            raise ValueError("--grid-m must be positive")
    except (ConfigError, ValueError) as err:
        print(f"uavfuse zones check: {err}", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    if not site.zones:
        print(f"uavfuse zones check: site {site.site.name!r} has no [[zones]]", file=sys.stderr)
        return exitcodes.OK
    cov = coverage(site, alts, args.grid_m)
    out = Path(args.out or f"zones-{site.site.name}.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), draw_plan(site, cov))
    if args.json:
        print(json.dumps({"site": site.site.name, "png": str(out), "zones": cov}))
    else:
        for c in cov:
            print(f"zone {c['zone']} ({c['floor_m']:g}-{c['ceiling_m']:g} m above {c['heights_above']}):")
            for lvl in c["levels"]:
                who = ", ".join(f"{s} {v:.0%}" for s, v in sorted(lvl["sensors"].items())) or "nobody"
                print(f"  {lvl['alt_m']:6.1f} m: ranged {lvl['ranged']:.0%}, bearing-only {lvl['bearing_only']:.0%}, "
                      f"none {lvl['none']:.0%}  ({who})")
            for f in c["findings"]:
                print(f"  [FINDING] {f}")
        print(f"plan: {out}")
    gaps = any(f.startswith("coverage gap") for c in cov for f in c["findings"])
    return exitcodes.CHECK_FAILED if gaps and args.fail_on_gaps else exitcodes.OK
