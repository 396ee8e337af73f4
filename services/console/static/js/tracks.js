// Live tracks: the page's copy (with trails) and their drawing: glyph, id, confidence, altitude,
// velocity vector, 2-sigma uncertainty ellipse, trail; lost tracks fade out.

import { CLASS_COLOURS, CLASS_SHORT, drawGlyph } from "./glyphs.js";

const SIGMA2 = 2.4477;  // sqrt(chi2(2 dof, 95 %)): the ellipse holds 95 % of the position belief
const VELOCITY_LOOKAHEAD_S = 10;
const TRAIL_REBUILD_MS = 2000;
// trail colours: the class colours at 80 % over the map's background (no alpha blending per segment)
const TRAIL_COLOURS = Object.fromEntries(Object.entries(CLASS_COLOURS).map(([k, c]) => {
  const v = [1, 3, 5].map((i) => Math.round(0.8 * parseInt(c.slice(i, i + 2), 16) + 0.2 * 11));
  return [k, `rgb(${v.join(",")})`];
}));

export class TrackStore {
  constructor(trailS = 30, fadeS = 10) {
    this.trailNs = trailS * 1e9; this.fadeMs = fadeS * 1000;
    this.tracks = new Map();  // id -> {rec, trail: [[t_ns, e, n]], lostAtMs}
    this.drawn = {};          // id -> what was last drawn (read by tests and the detail panel)
    this.version = 0;         // bumps on every change: the live tracks' layer is redrawn only then
    this.layer = document.createElement("canvas"); this.layerKey = null; this.liveDrawn = {};
    this.trails = document.createElement("canvas"); this.trailsView = -1; this.trailsBuiltMs = 0;
    this.newSegments = [];  // [label, e0, n0, e1, n1] added since the trail layer was drawn
  }

  clear() { this.tracks.clear(); this.drawn = {}; this.version++; this.trailsBuiltMs = -1e12; }

  apply(rec, nowMs = performance.now()) {
    this.version++;
    let t = this.tracks.get(rec.id);
    if (!t) { t = { rec, trail: [], lostAtMs: null }; this.tracks.set(rec.id, t); }
    else if (rec.t_ns !== undefined && t.rec.t_ns !== undefined && rec.t_ns < t.rec.t_ns) {
      if (rec.state) t.rec.state = rec.state;  // older than what is drawn (an ack's copy of its alert): no move back
      rec = { state: rec.state };
    } else { Object.assign(t.rec, rec); }
    if (rec.trail) { t.trail = rec.trail.slice(); delete t.rec.trail; }
    if (rec.p && rec.t_ns !== undefined) {
      const last = t.trail[t.trail.length - 1];
      if (!last || rec.t_ns > last[0]) {
        t.trail.push([rec.t_ns, rec.p[0], rec.p[1]]);
        if (last && t.lostAtMs === null) this.newSegments.push([t.rec.label, last[1], last[2], rec.p[0], rec.p[1]]);
      }
      const oldest = rec.t_ns - this.trailNs;
      let k = 0; while (k < t.trail.length && t.trail[k][0] < oldest) k++;
      if (k) t.trail.splice(0, k);
    }
    if (t.rec.state === "lost") {
      if (t.lostAtMs === null) { t.lostAtMs = nowMs - 1000 * (rec.lost_age_s || 0); this.trailsBuiltMs = -1e12; }
    } else {
      if (t.lostAtMs !== null || rec.trail) this.trailsBuiltMs = -1e12;  // back, or a whole trail: rebuild
      t.lostAtMs = null;
    }
    return t;
  }

  remove(ids) { this.version++; this.trailsBuiltMs = -1e12; for (const id of ids) { this.tracks.delete(id); delete this.drawn[id]; } }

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

  // the live tracks' trails on a layer of their own: each update only adds its new segments; the
  // layer is rebuilt (one path per class) when the view changes and every TRAIL_REBUILD_MS (old ends, lost tracks)
  _trailLayer(view, nowMs) {
    const layer = this.trails, lc = layer.getContext("2d");
    if (this.trailsView !== view.version || nowMs - this.trailsBuiltMs > TRAIL_REBUILD_MS) {
      layer.width = view.canvas.width; layer.height = view.canvas.height;
      lc.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
      for (const [label, col] of Object.entries(CLASS_COLOURS)) {
        lc.beginPath();
        let any = false;
        for (const t of this.tracks.values()) {
          const lbl = CLASS_COLOURS[t.rec.label] ? t.rec.label : "unknown";
          if (t.lostAtMs === null && lbl === label && t.rec.p && t.trail.length > 1) { this._path(lc, view, t.trail); any = true; }
        }
        if (any) { lc.strokeStyle = TRAIL_COLOURS[label]; lc.lineWidth = 1.5; lc.stroke(); }
      }
      this.trailsView = view.version; this.trailsBuiltMs = nowMs; this.newSegments.length = 0;
    } else if (this.newSegments.length) {
      lc.setTransform(view.dpr, 0, 0, view.dpr, 0, 0); lc.lineWidth = 1.5;
      for (const [label, col] of Object.entries(TRAIL_COLOURS)) {
        lc.beginPath();
        for (const [l, e0, n0, e1, n1] of this.newSegments) {
          if ((CLASS_COLOURS[l] ? l : "unknown") !== label) continue;
          const [x0, y0] = view.toScreen(e0, n0), [x1, y1] = view.toScreen(e1, n1);
          lc.moveTo(x0, y0); lc.lineTo(x1, y1);
        }
        lc.strokeStyle = col; lc.stroke();
      }
      this.newSegments.length = 0;
    }
    return layer;
  }

  // the live (not fading) tracks' symbols, drawn offscreen only when the tracks, the view or the
  // selection change: ellipse, velocity, glyph; labels where they do not overlap one already placed
  _liveLayer(view, selectedId) {
    const key = `${this.version}:${view.version}:${selectedId}`, layer = this.layer;
    if (key === this.layerKey) return layer;
    layer.width = view.canvas.width; layer.height = view.canvas.height;
    const lc = layer.getContext("2d");
    lc.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
    lc.font = "11px system-ui";
    this.liveDrawn = {}; this.labelCells = new Set();
    if (selectedId !== null && this.tracks.has(selectedId)) this._track(lc, view, selectedId, this.tracks.get(selectedId), 1, true, this.liveDrawn);
    for (const [id, t] of this.tracks) {
      if (t.lostAtMs === null && id !== selectedId) this._track(lc, view, id, t, 1, false, this.liveDrawn);
    }
    this.layerKey = key;
    return layer;
  }

  // whether a label at (x, y) finds its cells free (a 100 x 14 px grid); claims them when it does
  _placeLabel(x, y) {
    const cx = Math.floor(x / 100), cy = Math.floor(y / 14), cells = [`${cx}:${cy}`, `${cx + 1}:${cy}`];
    if (cells.some((c) => this.labelCells.has(c))) return false;
    for (const c of cells) this.labelCells.add(c);
    return true;
  }

  draw(ctx, view, nowMs, selectedId) {
    const trails = this._trailLayer(view, nowMs), layer = this._liveLayer(view, selectedId);
    ctx.save(); ctx.setTransform(1, 0, 0, 1, 0, 0); ctx.drawImage(trails, 0, 0); ctx.drawImage(layer, 0, 0); ctx.restore();
    const drawn = { ...this.liveDrawn };
    ctx.font = "11px system-ui";
    for (const [id, t] of this.tracks) {  // fading tracks: their alpha changes every frame
      if (t.lostAtMs === null) continue;
      const age = nowMs - t.lostAtMs;
      if (age > this.fadeMs) continue;
      const alpha = Math.max(0.12, 0.6 * (1 - age / this.fadeMs));
      if (t.rec.p && t.trail.length > 1) {
        ctx.globalAlpha = alpha * 0.55; ctx.beginPath(); this._path(ctx, view, t.trail);
        ctx.strokeStyle = CLASS_COLOURS[t.rec.label] || CLASS_COLOURS.unknown; ctx.lineWidth = 1.2; ctx.stroke();
      }
      this._track(ctx, view, id, t, alpha, id === selectedId, drawn);
    }
    ctx.globalAlpha = 1;
    this.drawn = drawn;
  }

  _track(ctx, view, id, t, alpha, selected, drawn) {
    const r = t.rec, lost = t.lostAtMs !== null;
    if (!r.p) { if (r.ray) this._ray(ctx, view, r, alpha); return; }
    const col = CLASS_COLOURS[r.label] || CLASS_COLOURS.unknown;
    ctx.globalAlpha = alpha;
    const [x, y] = view.toScreen(r.p[0], r.p[1]);
    if (r.cov) this._ellipse(ctx, view, x, y, r.cov, col);
    if (r.v) this._velocity(ctx, view, x, y, r.v, col);
    ctx.strokeStyle = ctx.fillStyle = col; ctx.lineWidth = 2;
    if (lost) ctx.setLineDash([3, 3]);
    drawGlyph(ctx, r.label, x, y, 9);
    ctx.setLineDash([]);
    if (selected) { ctx.strokeStyle = "#fff"; ctx.lineWidth = 1; ctx.strokeRect(x - 14, y - 14, 28, 28); }
    ctx.fillStyle = "#e8eaed";
    const fading = drawn !== this.liveDrawn;
    if (selected || fading || this._placeLabel(x + 13, y - 6)) ctx.fillText(`#${id} ${CLASS_SHORT[r.label] || r.label} ${r.conf.toFixed(2)} ${Math.round(r.p[2])}m${lost ? " lost" : ""}`,
                 x + 13, y - 6);
    ctx.globalAlpha = 1;
    drawn[id] = { label: r.label, conf: r.conf, e: r.p[0], n: r.p[1], u: r.p[2], t_ns: r.t_ns, x, y, alpha,
                  state: lost ? "lost" : r.state };
  }

  _path(ctx, view, trail) {  // add a trail polyline to the current path
    // the view transform inlined (no array per point), points closer than 1.5 px to the last kept dropped
    const s = view.pxPerM, cx = view.widthPx / 2 - view.centerE_m * s, cy = view.heightPx / 2 + view.centerN_m * s;
    let lx = cx + trail[0][1] * s, ly = cy - trail[0][2] * s;
    ctx.moveTo(lx, ly);
    for (let i = 1; i < trail.length; i++) {
      const x = cx + trail[i][1] * s, y = cy - trail[i][2] * s;
      if (Math.abs(x - lx) + Math.abs(y - ly) < 1.5 && i < trail.length - 1) continue;
      ctx.lineTo(x, y); lx = x; ly = y;
    }
  }

  _ellipse(ctx, view, x, y, cov, col) {
    const [a, b, c] = cov;  // var_e, cov_en, var_n (m^2)
    const mid = (a + c) / 2, d = Math.sqrt(((a - c) / 2) ** 2 + b * b);
    const l1 = Math.max(mid + d, 0), l2 = Math.max(mid - d, 0);
    const theta = 0.5 * Math.atan2(2 * b, a - c);  // major axis from east, counter-clockwise
    const rx = SIGMA2 * Math.sqrt(l1) * view.pxPerM, ry = SIGMA2 * Math.sqrt(l2) * view.pxPerM;
    if (rx < 1.5) return;
    ctx.beginPath(); ctx.ellipse(x, y, rx, Math.max(ry, 1), -theta, 0, 2 * Math.PI);
    ctx.strokeStyle = col; ctx.lineWidth = 0.8; ctx.globalAlpha *= 0.6; ctx.stroke(); ctx.globalAlpha /= 0.6;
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
