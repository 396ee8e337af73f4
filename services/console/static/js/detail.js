// Track detail panel: what sees the track, per-sensor class scores, and the class belief over time.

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
