// Alert list panel: newest first, severity colours (with the severity as text), filters by
// zone / severity / class, and acknowledgement with a note (operators only; the server checks too).

import { glyphIcon } from "./glyphs.js";

const ICONS = {};  // class -> data URL of its glyph (one canvas per class, not per list item)
function iconImg(label) {
  if (!ICONS[label]) ICONS[label] = glyphIcon(label, 16).toDataURL();
  const img = document.createElement("img");
  img.src = ICONS[label]; img.width = img.height = 16; img.alt = label;
  return img;
}

const MAX_KEPT = 1000, MAX_SHOWN = 200;

function fmtTime(ns) { return new Date(ns / 1e6).toLocaleTimeString([], { hour12: false }); }

export class AlertList {
  constructor(root, session, plan, onSelect) {
    this.root = root; this.session = session; this.onSelect = onSelect;
    this.alerts = new Map();  // alert_id -> record
    this.nodes = new Map();   // alert_id -> [record it was made from, its <li>]: unchanged items are reused
    this.dirty = false; this.until_ns = null;  // history mode shows alerts up to a time
    this.filters = { zone: "", severity: "", cls: "" };
    const zoneSel = document.getElementById("f-zone");
    for (const z of plan.zones || []) { const o = document.createElement("option"); o.textContent = z.name; zoneSel.append(o); }
    for (const [id, key] of [["f-zone", "zone"], ["f-severity", "severity"], ["f-class", "cls"]]) {
      document.getElementById(id).addEventListener("change", (ev) => { this.filters[key] = ev.target.value; this.render(); });
    }
    root.addEventListener("click", (ev) => this._click(ev));
    this._setupDialog();
  }

  set(alerts) { this.alerts.clear(); for (const a of alerts) this.alerts.set(a.alert_id, a); this.dirty = true; }

  add(a) {
    this.alerts.set(a.alert_id, a);
    if (this.alerts.size > MAX_KEPT) this.alerts.delete(this.alerts.keys().next().value);
    this.dirty = true;
  }

  acked(alertId, ack) {
    const a = this.alerts.get(alertId);
    if (a) { this.alerts.set(alertId, { ...a, acknowledged: ack }); this.dirty = true; }
  }

  _pass(a) {
    const f = this.filters;
    if (this.until_ns !== null && a.published_ns > this.until_ns) return false;
    if (f.cls && a.label !== f.cls) return false;
    if (f.severity && (a.severity || "") !== f.severity) return false;
    if (f.zone && !(a.zones || []).concat(a.zone ? [a.zone] : []).includes(f.zone)) return false;
    return true;
  }

  render() {
    this.dirty = false;
    const shown = [...this.alerts.values()].filter((a) => this._pass(a))
      .sort((x, y) => y.alert_id - x.alert_id).slice(0, MAX_SHOWN);
    const frag = document.createDocumentFragment(), nodes = new Map(), history = this.until_ns !== null;
    for (const a of shown) {
      const old = this.nodes.get(a.alert_id);
      const li = old && old[0] === a && old[2] === history ? old[1] : this._item(a);
      nodes.set(a.alert_id, [a, li, history]);
      frag.append(li);
    }
    this.nodes = nodes;
    this.root.replaceChildren(frag);
    document.getElementById("alert-count").textContent = `(${this.alerts.size})`;
  }

  _item(a) {
    const li = document.createElement("li");
    const sev = a.severity || "";
    li.className = `sev-${sev || "none"}${a.event === "lost" ? " lost" : ""}`;
    li.dataset.alertId = a.alert_id; li.dataset.trackId = a.track_id; li.dataset.event = a.event;
    li.dataset.label = a.label;
    const s = document.createElement("span"); s.className = "sev"; s.textContent = sev || a.event;
    const icon = iconImg(a.label);
    const what = document.createElement("span"); what.className = "what";
    const zones = a.zone || (a.zones || []).join(",");
    what.textContent = `${fmtTime(a.published_ns)} #${a.track_id} ${a.label} ${a.confidence.toFixed(2)} ` +
      `${a.event}${zones ? " in " + zones : ""}${a.p ? ` @${Math.round(a.p[0])},${Math.round(a.p[1])} m` : ""}`;
    li.append(s, icon, what);
    if (a.acknowledged) {
      const k = document.createElement("span"); k.className = "acked";
      k.textContent = `ack ${a.acknowledged.by || ""}`; k.title = a.acknowledged.note || "";
      li.append(k);
    } else if (this.until_ns === null && !["lost", "ack", "zone_exit"].includes(a.event)) {  // not in history mode
      const b = document.createElement("button"); b.type = "button"; b.className = "ack"; b.textContent = "Ack";
      b.disabled = !(this.session.can_ack && this.session.ack_available);
      b.title = !this.session.can_ack ? "only operators acknowledge" :
        !this.session.ack_available ? "this site's fusion service takes no acknowledgements" : "acknowledge with a note";
      li.append(b);
    }
    return li;
  }

  _click(ev) {
    const li = ev.target.closest("li"); if (!li) return;
    const id = Number(li.dataset.alertId);
    if (ev.target.classList.contains("ack")) { if (!ev.target.disabled) this._openAck(id); return; }
    this.onSelect(Number(li.dataset.trackId));
  }

  _setupDialog() {
    this.dialog = document.getElementById("ack-dialog");
    document.getElementById("ack-cancel").addEventListener("click", () => this.dialog.close());
    document.getElementById("ack-form").addEventListener("submit", async (ev) => {
      ev.preventDefault();
      const err = document.getElementById("ack-error");
      err.textContent = "";
      const res = await fetch("/api/ack", {
        method: "POST", credentials: "same-origin",
        headers: { "Content-Type": "application/json", "X-CSRF-Token": this.session.csrf },
        body: JSON.stringify({ alert_id: this.ackId, note: document.getElementById("ack-note").value }),
      });
      const body = await res.json().catch(() => ({}));
      if (!res.ok) { err.textContent = body.error || `refused (${res.status})`; return; }
      this.acked(this.ackId, body.ack); this.render(); this.dialog.close();
    });
  }

  _openAck(id) {
    this.ackId = id;
    document.getElementById("ack-id").textContent = `#${id}`;
    document.getElementById("ack-note").value = "";
    document.getElementById("ack-error").textContent = "";
    this.dialog.showModal();
  }
}
