// Sensor health panel: each sensor online / stale / offline with its rate, late count and clock skew.

export class HealthPanel {
  constructor(tbody) { this.tbody = tbody; }

  render(h) {
    const frag = document.createDocumentFragment();
    for (const [id, s] of Object.entries(h.sensors || {})) {
      const tr = document.createElement("tr"); tr.dataset.sensor = id;
      const state = h.router_connected === false ? "unknown" : s.state;
      for (const [text, cls] of [[`${id} (${s.kind})`, ""], [state, state],
        [s.rate_hz != null ? `${Number(s.rate_hz).toFixed(1)}/s` : "–", ""],
        [s.rejected != null ? String(s.rejected) : "–", ""], [String(s.late ?? 0), ""],
        [s.skew_s != null ? `${(1000 * s.skew_s).toFixed(0)} ms` : "–", ""]]) {
        const td = document.createElement("td"); td.textContent = text; if (cls) td.className = cls; tr.append(td);
      }
      frag.append(tr);
    }
    this.tbody.replaceChildren(frag);
  }
}
