// Live tracks: the page's copy (with trails) and their drawing: glyph, id, confidence, altitude,
// velocity vector, 2-sigma uncertainty ellipse, trail; lost tracks fade out.

import { CLASS_COLOURS, CLASS_SHORT, drawGlyph } from "./glyphs.js";

const SIGMA2 = 2.4477;  // sqrt(chi2(2 dof, 95 %)): the ellipse holds 95 % of the position belief
const VELOCITY_LOOKAHEAD_S = 10;

export class TrackStore {
  constructor(trailS = 30, fadeS = 10) {
    this.trailNs = trailS * 1e9; this.fadeMs = fadeS * 1000;
    this.tracks = new Map();  // id -> {rec, trail: [[t_ns, e, n]], lostAtMs}
    this.drawn = {};          // id -> what was last drawn (read by tests and the detail panel)
  }

  clear() { this.tracks.clear(); this.drawn = {}; }

  apply(rec, nowMs = performance.now()) {
    let t = this.tracks.get(rec.id);
    if (!t) { t = { rec, trail: [], lostAtMs: null }; this.tracks.set(rec.id, t); } else { Object.assign(t.rec, rec); }
    if (rec.trail) { t.trail = rec.trail.slice(); delete t.rec.trail; }
    if (rec.p && rec.t_ns !== undefined) {
      const last = t.trail[t.trail.length - 1];
      if (!last || rec.t_ns > last[0]) t.trail.push([rec.t_ns, rec.p[0], rec.p[1]]);
      const oldest = rec.t_ns - this.trailNs;
      let k = 0; while (k < t.trail.length && t.trail[k][0] < oldest) k++;
      if (k) t.trail.splice(0, k);
    }
    if (t.rec.state === "lost") {
      if (t.lostAtMs === null) t.lostAtMs = nowMs - 1000 * (rec.lost_age_s || 0);
    } else {
      t.lostAtMs = null;
    }
    return t;
  }

  remove(ids) { for (const id of ids) { this.tracks.delete(id); delete this.drawn[id]; } }

  // true while something on the map changes by itself (a fade)
  animating() { for (const t of this.tracks.values()) if (t.lostAtMs !== null) return true; return false; }

  hit(view, x, y, radiusPx = 14) {
    let best = null, bestD = radiusPx;
    for (const [id, d] of Object.entries(this.drawn)) {
      const dist = Math.hypot(d.x - x, d.y - y);
      if (dist < bestD) { best = Number(id); bestD = dist; }
    }
    return best;
  }

  draw(ctx, view, nowMs, selectedId) {
    const drawn = {};
    ctx.font = "11px system-ui";
    for (const [id, t] of this.tracks) {
      let alpha = 1;
      if (t.lostAtMs !== null) {
        const age = nowMs - t.lostAtMs;
        if (age > this.fadeMs) { continue; }
        alpha = Math.max(0.12, 0.6 * (1 - age / this.fadeMs));
      }
      const r = t.rec;
      if (!r.p) { if (r.ray) this._ray(ctx, view, r, alpha); continue; }
      const col = CLASS_COLOURS[r.label] || CLASS_COLOURS.unknown;
      ctx.globalAlpha = alpha;
      this._trail(ctx, view, t.trail, col);
      const [x, y] = view.toScreen(r.p[0], r.p[1]);
      if (r.cov) this._ellipse(ctx, view, x, y, r.cov, col);
      if (r.v) this._velocity(ctx, view, x, y, r.v, col);
      ctx.strokeStyle = ctx.fillStyle = col; ctx.lineWidth = 2;
      if (t.lostAtMs !== null) ctx.setLineDash([3, 3]);
      drawGlyph(ctx, r.label, x, y, 9);
      ctx.setLineDash([]);
      if (id === selectedId) { ctx.strokeStyle = "#fff"; ctx.lineWidth = 1; ctx.strokeRect(x - 14, y - 14, 28, 28); }
      ctx.fillStyle = "#e8eaed";
      const lost = t.lostAtMs !== null ? " lost" : "";
      ctx.fillText(`#${id} ${CLASS_SHORT[r.label] || r.label} ${r.conf.toFixed(2)} ${Math.round(r.p[2])}m${lost}`,
                   x + 13, y - 6);
      ctx.globalAlpha = 1;
      drawn[id] = { label: r.label, conf: r.conf, e: r.p[0], n: r.p[1], u: r.p[2], x, y, alpha,
                    state: t.lostAtMs !== null ? "lost" : r.state };
    }
    this.drawn = drawn;
  }

  _trail(ctx, view, trail, col) {
    if (trail.length < 2) return;
    // the view transform inlined (no array per point), points closer than 1.5 px to the last kept dropped
    const s = view.pxPerM, cx = view.widthPx / 2 - view.centerE_m * s, cy = view.heightPx / 2 + view.centerN_m * s;
    ctx.beginPath();
    let lx = cx + trail[0][1] * s, ly = cy - trail[0][2] * s;
    ctx.moveTo(lx, ly);
    for (let i = 1; i < trail.length; i++) {
      const x = cx + trail[i][1] * s, y = cy - trail[i][2] * s;
      if (Math.abs(x - lx) + Math.abs(y - ly) < 1.5 && i < trail.length - 1) continue;
      ctx.lineTo(x, y); lx = x; ly = y;
    }
    ctx.strokeStyle = col; ctx.lineWidth = 1.2; ctx.globalAlpha *= 0.55; ctx.stroke(); ctx.globalAlpha /= 0.55;
  }

  _ellipse(ctx, view, x, y, cov, col) {
    const [a, b, c] = cov;  // var_e, cov_en, var_n (m^2)
    const mid = (a + c) / 2, d = Math.sqrt(((a - c) / 2) ** 2 + b * b);
    const l1 = Math.max(mid + d, 0), l2 = Math.max(mid - d, 0);
    const theta = 0.5 * Math.atan2(2 * b, a - c);  // major axis from east, counter-clockwise
    const rx = SIGMA2 * Math.sqrt(l1) * view.pxPerM, ry = SIGMA2 * Math.sqrt(l2) * view.pxPerM;
    if (rx < 1.5) return;
    ctx.beginPath(); ctx.ellipse(x, y, rx, Math.max(ry, 1), -theta, 0, 2 * Math.PI);
    ctx.strokeStyle = col; ctx.lineWidth = 1; ctx.setLineDash([2, 2]); ctx.stroke(); ctx.setLineDash([]);
  }

  _velocity(ctx, view, x, y, v, col) {
    const dx = v[0] * VELOCITY_LOOKAHEAD_S * view.pxPerM, dy = -v[1] * VELOCITY_LOOKAHEAD_S * view.pxPerM;
    if (Math.hypot(dx, dy) < 3) return;
    ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(x + dx, y + dy);
    const a = Math.atan2(dy, dx);
    ctx.moveTo(x + dx, y + dy); ctx.lineTo(x + dx - 6 * Math.cos(a - 0.4), y + dy - 6 * Math.sin(a - 0.4));
    ctx.moveTo(x + dx, y + dy); ctx.lineTo(x + dx - 6 * Math.cos(a + 0.4), y + dy - 6 * Math.sin(a + 0.4));
    ctx.strokeStyle = col; ctx.lineWidth = 1.3; ctx.stroke();
  }

  _ray(ctx, view, r, alpha) {  // a single-camera track: its bearing, 300 m along the horizontal
    const [o, d] = r.ray, h = Math.hypot(d[0], d[1]) || 1;
    const [x0, y0] = view.toScreen(o[0], o[1]), [x1, y1] = view.toScreen(o[0] + 300 * d[0] / h, o[1] + 300 * d[1] / h);
    ctx.globalAlpha = alpha; ctx.setLineDash([6, 4]);
    ctx.strokeStyle = CLASS_COLOURS[r.label] || CLASS_COLOURS.unknown; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
    ctx.setLineDash([]); ctx.fillStyle = "#e8eaed"; ctx.font = "11px system-ui";
    ctx.fillText(`#${r.id} ${CLASS_SHORT[r.label] || r.label} bearing only`, x1 + 4, y1);
    ctx.globalAlpha = 1;
  }
}
