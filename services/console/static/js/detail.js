// Track detail panel: what sees the track, per-sensor class scores, the latest camera crop with its
// box (from the camera agents' snapshots; the console picks the crop, services/console/crops.py),
// and the class belief over time.

import { CLASS_COLOURS, glyphIcon } from "./glyphs.js";

const CLASSES = ["helicopter", "quadrotor", "bird", "airplane"];

function cell(tr, text, tag = "td") { const c = document.createElement(tag); c.textContent = text; tr.append(c); return c; }

export class TrackDetail {
  constructor(root, idEl, chart) { this.root = root; this.idEl = idEl; this.chart = chart; this.trackId = null; }

  async show(trackId) {
    this.trackId = trackId;
    this.idEl.textContent = `#${trackId}`;
    const res = await fetch(`/api/track/${trackId}`, { credentials: "same-origin" });
    if (this.trackId !== trackId) return;
    if (!res.ok) { this.root.textContent = res.status === 404 ? "No longer tracked." : `error ${res.status}`; return; }
    this.render(await res.json());
  }

  render(d) {
    const t = d.track || {}, a = (d.alerts || [])[0] || {};
    const label = t.label || a.label || "unknown";
    const frag = document.createDocumentFragment();
    const head = document.createElement("p");
    const p = t.p || a.p, v = t.v || a.v;
    const speed = v ? Math.hypot(v[0], v[1], v[2]).toFixed(1) : "-";
    head.append(glyphIcon(label, 18), ` ${label} ${(t.conf ?? a.confidence ?? 0).toFixed(2)}  ` +
      (p ? `E ${p[0].toFixed(0)} N ${p[1].toFixed(0)} m, alt ${p[2].toFixed(0)} m, ${speed} m/s` : "bearing only") +
      `  ${t.state || a.event || ""}`);
    frag.append(head);
    const sensorScores = a.sensor_scores || {};
    const table = document.createElement("table");
    const hr = document.createElement("tr"); cell(hr, "sensor", "th");
    for (const c of CLASSES) cell(hr, c.slice(0, 5), "th");
    table.append(hr);
    for (const s of t.sensors || a.sensors || []) {
      const tr = document.createElement("tr"); cell(tr, s);
      for (const c of CLASSES) { const x = (sensorScores[s] || {})[c]; cell(tr, x === undefined ? "–" : x.toFixed(2)); }
      table.append(tr);
    }
    frag.append(table);
    if ((a.degraded || []).length) { const dg = document.createElement("p"); dg.textContent = `degraded: ${a.degraded.join(", ")}`; frag.append(dg); }
    frag.append(cropFigure(d.crop));
    this.root.replaceChildren(frag);
    this._chart(d.belief_history || []);
  }

  _chart(hist) {
    const c = this.chart, ctx = c.getContext("2d");
    ctx.clearRect(0, 0, c.width, c.height);
    if (hist.length < 2) { ctx.fillStyle = "#9aa0a6"; ctx.fillText("class belief: not enough history yet", 6, 16); return; }
    const t0 = hist[0][0], t1 = hist[hist.length - 1][0];
    const xOf = (t) => 4 + (c.width - 8) * (t - t0) / Math.max(1, t1 - t0), yOf = (p) => c.height - 4 - (c.height - 8) * p;
    CLASSES.forEach((cls, k) => {
      ctx.beginPath(); ctx.strokeStyle = CLASS_COLOURS[cls]; ctx.lineWidth = 1.5;
      ctx.setLineDash([[], [5, 2], [2, 2], [8, 2, 2, 2]][k]);  // dash pattern per class, not colour alone
      hist.forEach(([t, b], i) => { const y = yOf(b[cls] || 0); if (i) ctx.lineTo(xOf(t), y); else ctx.moveTo(xOf(t), y); });
      ctx.stroke();
      ctx.fillStyle = CLASS_COLOURS[cls]; ctx.fillText(cls, 6 + 68 * k, 11);
    });
    ctx.setLineDash([]);
  }
}

// The crop image with the detection's box drawn over it (box and crop region: full-frame pixels).
function cropFigure(c) {
  const fig = document.createElement("figure"); fig.className = "crop";
  if (!c) { fig.textContent = "no camera crop of this track (no snapshot from a camera that sees it)"; return fig; }
  const frame = document.createElement("div"); frame.className = "crop-frame";
  const img = document.createElement("img"); img.id = "track-crop"; img.src = c.jpeg_data_url;
  img.alt = `${c.camera_id}: ${c.label} ${c.score.toFixed(2)}`;
  const [x0, y0, x1, y1] = c.crop_uv_px, [bx0, by0, bx1, by1] = c.bbox_uv_px, cw = x1 - x0, ch = y1 - y0;
  const box = document.createElement("div"); box.className = "crop-box";
  Object.assign(box.style, { left: `${100 * (bx0 - x0) / cw}%`, top: `${100 * (by0 - y0) / ch}%`,
                             width: `${100 * (bx1 - bx0) / cw}%`, height: `${100 * (by1 - by0) / ch}%` });
  frame.append(img, box);
  const cap = document.createElement("figcaption");
  const tid = c.camera_track_id == null ? "" : ` track ${c.camera_track_id}`;
  cap.textContent = `${c.camera_id}${tid}: ${c.label} ${c.score.toFixed(2)}, ${c.age_s.toFixed(1)} s ago`;
  fig.append(frame, cap);
  return fig;
}
