// The site plan layer: grid, rooftops, coverage fans, zones, scale bar, north arrow (no network needed),
// over the optional map tiles (tiles.js).

import { SEVERITY_COLOURS } from "./glyphs.js";
import { View } from "./view.js";

const NICE = [1, 2, 5];

// a round grid spacing in metres giving lines about `targetPx` apart
export function niceStep_m(pxPerM, targetPx) {
  const raw = targetPx / pxPerM;
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const k of NICE) if (k * p >= raw) return k * p;
  return 10 * p;
}

function drawGrid(ctx, view) {
  const step = niceStep_m(view.pxPerM, 80);
  const [e0, n1] = view.toWorld(0, 0), [e1, n0] = view.toWorld(view.widthPx, view.heightPx);
  ctx.strokeStyle = "#1e252d"; ctx.lineWidth = 1; ctx.beginPath();
  for (let e = Math.ceil(e0 / step) * step; e <= e1; e += step) {
    const [x] = view.toScreen(e, 0); ctx.moveTo(x, 0); ctx.lineTo(x, view.heightPx);
  }
  for (let n = Math.ceil(n0 / step) * step; n <= n1; n += step) {
    const [, y] = view.toScreen(0, n); ctx.moveTo(0, y); ctx.lineTo(view.widthPx, y);
  }
  ctx.stroke();
  const [ox, oy] = view.toScreen(0, 0);  // the site origin
  ctx.strokeStyle = "#3a4450"; ctx.beginPath();
  ctx.moveTo(ox - 8, oy); ctx.lineTo(ox + 8, oy); ctx.moveTo(ox, oy - 8); ctx.lineTo(ox, oy + 8); ctx.stroke();
}

function fan(ctx, view, s, widthRad, nearM, farM, fill, stroke, dash) {
  const [x, y] = view.toScreen(s.e_m, s.n_m);
  const a0 = View.screenAngle(s.yaw_rad - widthRad / 2), a1 = View.screenAngle(s.yaw_rad + widthRad / 2);
  ctx.beginPath();
  ctx.arc(x, y, farM * view.pxPerM, a0, a1);
  ctx.arc(x, y, nearM * view.pxPerM, a1, a0, true);
  ctx.closePath();
  ctx.fillStyle = fill; ctx.fill();
  ctx.setLineDash(dash); ctx.strokeStyle = stroke; ctx.lineWidth = 1; ctx.stroke(); ctx.setLineDash([]);
}

function drawZones(ctx, view, zones) {
  for (const z of zones) {
    const col = SEVERITY_COLOURS[z.severity] || SEVERITY_COLOURS.info;
    ctx.beginPath();
    z.polygon_enu_m.forEach(([e, n], i) => {
      const [x, y] = view.toScreen(e, n); if (i) ctx.lineTo(x, y); else ctx.moveTo(x, y);
    });
    ctx.closePath();
    ctx.globalAlpha = 0.12; ctx.fillStyle = col; ctx.fill(); ctx.globalAlpha = 1;
    ctx.lineWidth = z.severity === "critical" ? 2.5 : 1.5;
    ctx.setLineDash(z.severity === "critical" ? [] : z.severity === "warning" ? [8, 4] : [2, 4]);
    ctx.strokeStyle = col; ctx.stroke(); ctx.setLineDash([]);
    const [x, y] = view.toScreen(z.polygon_enu_m[0][0], z.polygon_enu_m[0][1]);
    ctx.fillStyle = col; ctx.font = "12px system-ui"; ctx.fillText(`${z.name} (${z.severity})`, x + 4, y - 4);
  }
}

function drawScaleBar(ctx, view) {
  const len_m = niceStep_m(view.pxPerM, 120), len_px = len_m * view.pxPerM;
  const x = 16, y = view.heightPx - 18;
  ctx.strokeStyle = ctx.fillStyle = "#e8eaed"; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(x, y - 5); ctx.lineTo(x, y); ctx.lineTo(x + len_px, y); ctx.lineTo(x + len_px, y - 5);
  ctx.stroke();
  ctx.font = "12px system-ui"; ctx.fillText(len_m >= 1000 ? `${len_m / 1000} km` : `${len_m} m`, x + 4, y - 7);
}

function drawNorthArrow(ctx, view) {
  const x = view.widthPx - 28, y = 34;
  ctx.fillStyle = "#e8eaed"; ctx.beginPath();
  ctx.moveTo(x, y - 18); ctx.lineTo(x + 8, y + 6); ctx.lineTo(x, y); ctx.lineTo(x - 8, y + 6); ctx.closePath(); ctx.fill();
  ctx.font = "bold 12px system-ui"; ctx.fillText("N", x - 4, y + 20);
}

// draw every static layer of `plan` (from /api/site) for the current view
export function drawPlan(ctx, view, plan, tiles = null) {
  if (tiles) tiles.draw(ctx, view);
  drawGrid(ctx, view);
  drawZones(ctx, view, plan.zones || []);
  for (const r of plan.radars) {
    fan(ctx, view, r, r.beam_az_rad, r.min_range_m, r.max_range_m, "rgba(230,159,0,0.06)", "rgba(230,159,0,0.5)", [6, 3]);
  }
  for (const c of plan.cameras) {
    fan(ctx, view, c, c.hfov_rad, 0, c.range_m, "rgba(86,180,233,0.07)", "rgba(86,180,233,0.55)", []);
  }
  ctx.font = "12px system-ui";
  for (const r of plan.rooftops) {
    const [x, y] = view.toScreen(r.e_m, r.n_m);
    ctx.fillStyle = "#3b4654"; ctx.fillRect(x - 7, y - 7, 14, 14);
    ctx.strokeStyle = "#c9d1d9"; ctx.lineWidth = 1.5; ctx.strokeRect(x - 7, y - 7, 14, 14);
    ctx.fillStyle = "#c9d1d9"; ctx.fillText(`${r.id} (${Math.round(r.u_m)} m)`, x + 10, y + 4);
  }
  drawScaleBar(ctx, view);
  drawNorthArrow(ctx, view);
}

// the plan drawn once per view (pan, zoom, resize) on an offscreen canvas, copied into each frame
export class PlanLayer {
  constructor(view, plan, tiles = null) {
    this.view = view; this.plan = plan; this.tiles = tiles; this.canvas = document.createElement("canvas"); this.key = null;
  }

  get() {
    const v = this.view, key = `${v.version}:${this.tiles ? this.tiles.version : 0}`;  // a tile came: redraw
    if (this.key !== key) {
      this.canvas.width = v.canvas.width; this.canvas.height = v.canvas.height;
      const ctx = this.canvas.getContext("2d");
      ctx.setTransform(v.dpr, 0, 0, v.dpr, 0, 0);
      drawPlan(ctx, v, this.plan, this.tiles);
      this.key = key;
    }
    return this.canvas;
  }
}
