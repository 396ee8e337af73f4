// History mode: a time slider over the fusion history (alerts and stored track lists from the
// SQLite store via fusion's queryables). The map shows the tracks of the stored track list at the
// slider's time (every track, alerted or not); before the oldest kept list, or where fusion keeps
// none, each alerted track where its alerts put it. The label says which.

import { TrackStore } from "./tracks.js";

const STALE_NS = 5e9;   // a track with no alert for this long at the slider time is not drawn
const TRAIL_NS = 30e9;

// the tracks at time t_ns from alerts sorted by published_ns (pure: used by the tests too)
export function tracksAt(byTrack, t_ns, fadeNs = 10e9) {
  const out = [];
  for (const [id, list] of byTrack) {
    let k = -1;
    for (let i = 0; i < list.length && list[i].published_ns <= t_ns; i++) k = i;
    if (k < 0) continue;
    const a = list[k], age = t_ns - a.published_ns;
    const lost = a.event === "lost";
    if ((lost && age > fadeNs) || (!lost && age > STALE_NS)) continue;
    let p = a.p;
    const b = list[k + 1];
    if (!lost && p && b && b.p && b.published_ns > a.published_ns) {
      const f = (t_ns - a.published_ns) / (b.published_ns - a.published_ns);
      p = a.p.map((x, j) => x + f * (b.p[j] - x));
    }
    const trail = list.slice(0, k + 1).filter((x) => x.p && x.published_ns >= t_ns - TRAIL_NS)
      .map((x) => [x.published_ns, x.p[0], x.p[1]]);
    out.push({ id, label: a.label, conf: a.confidence, state: lost ? "lost" : "confirmed", t_ns, p, v: a.v,
               cov: a.cov, sensors: a.sensors, trail, lost_age_s: lost ? age / 1e9 : 0 });
  }
  return out;
}

// index of the last list with t_ns <= t, -1 if none (lists sorted by t_ns)
function lastAtOrBefore(lists, t) {
  let lo = 0, hi = lists.length - 1, k = -1;
  while (lo <= hi) { const m = (lo + hi) >> 1; if (lists[m].t_ns <= t) { k = m; lo = m + 1; } else hi = m - 1; }
  return k;
}

// the tracks at time t_ns from stored track lists [{t_ns, tracks}] sorted by t_ns; null when no
// list is within maxGapNs before t_ns (pure)
export function tracksAtLists(lists, t_ns, maxGapNs) {
  const k = lastAtOrBefore(lists, t_ns);
  if (k < 0 || t_ns - lists[k].t_ns > maxGapNs) return null;
  const a = lists[k], b = lists[k + 1] && lists[k + 1].t_ns - a.t_ns <= maxGapNs ? lists[k + 1] : null;
  const next = b ? new Map(b.tracks.map((r) => [r.id, r])) : new Map();
  const trails = new Map();
  for (let j = k; j >= 0 && lists[j].t_ns >= t_ns - TRAIL_NS; j--) {
    for (const r of lists[j].tracks) {
      if (!r.p) continue;
      if (!trails.has(r.id)) trails.set(r.id, []);
      trails.get(r.id).push([lists[j].t_ns, r.p[0], r.p[1]]);
    }
  }
  return a.tracks.map((r) => {
    const lost = r.state === "lost", n = next.get(r.id);
    let p = r.p;
    if (!lost && p && n && n.p) {
      const f = (t_ns - a.t_ns) / (b.t_ns - a.t_ns);
      p = p.map((x, j) => x + f * (n.p[j] - x));
    }
    return { ...r, t_ns, p, trail: (trails.get(r.id) || []).reverse(), lost_age_s: lost ? (t_ns - a.t_ns) / 1e9 : 0 };
  });
}

export class HistoryMode {
  constructor(alertList, onChange) {
    this.alertList = alertList; this.onChange = onChange;
    this.active = false; this.store = new TrackStore();
    this.slider = document.getElementById("history-slider");
    this.label = document.getElementById("history-time");
    this.button = document.getElementById("history-toggle");
    this.button.addEventListener("click", () => (this.active ? this.exit() : this.enter()));
    this.slider.addEventListener("input", () => this.seek(this._sliderNs()));
  }

  async enter() {
    const span = Number(document.getElementById("history-span").value);
    const res = await fetch(`/api/history?since_s=${span}`, { credentials: "same-origin" });
    if (!res.ok) { this.label.textContent = `history unavailable (${res.status})`; return; }
    const body = await res.json();
    this.alerts = body.alerts;
    this.lists = (body.track_lists || []).slice().sort((x, y) => x.t_ns - y.t_ns);
    this.stepNs = Math.round(1e9 * (body.track_step_s || 1));
    // fusion may keep lists further apart than the step, or thin a long answer: the spacing it has
    const gaps = this.lists.slice(1).map((l, i) => l.t_ns - this.lists[i].t_ns).sort((x, y) => x - y);
    const spacingNs = Math.max(this.stepNs, gaps.length ? gaps[gaps.length >> 1] : 0);
    this.listGapNs = Math.max(3e9, 2.5 * spacingNs);
    this.listsNote = this.lists.length ? `track lists every ${(spacingNs / 1e9).toFixed(0)} s`
      : body.track_lists ? "alerts only (fusion keeps no track lists for this span)"
      : `alerts only (${body.track_lists_error || "no track lists"})`;
    this.byTrack = new Map();
    for (const a of this.alerts) {
      if (!this.byTrack.has(a.track_id)) this.byTrack.set(a.track_id, []);
      this.byTrack.get(a.track_id).push(a);
    }
    for (const l of this.byTrack.values()) l.sort((x, y) => x.published_ns - y.published_ns);
    const firsts = [...this.alerts.map((a) => a.published_ns), ...(this.lists.length ? [this.lists[0].t_ns] : [])];
    this.t0 = firsts.length ? Math.min(...firsts) : body.now_ns - span * 1e9;
    this.t1 = body.now_ns;
    this.active = true; this.button.textContent = "Live"; this.slider.disabled = false;
    document.getElementById("mode-state").textContent = "history";
    this.liveAlerts = [...this.alertList.alerts.values()];
    this.alertList.set(this.alerts);
    this.slider.value = this.slider.max;
    this.seek(this.t1);
  }

  exit() {
    this.active = false; this.button.textContent = "History"; this.slider.disabled = true; this.label.textContent = "";
    document.getElementById("mode-state").textContent = "live";
    this.alertList.until_ns = null; this.alertList.set(this.liveAlerts || []); this.alertList.render();
    this.onChange();
  }

  _sliderNs() { return this.t0 + (this.t1 - this.t0) * Number(this.slider.value) / Number(this.slider.max); }

  seek(t_ns) {
    this.t_ns = t_ns;
    const fromLists = this.lists.length ? tracksAtLists(this.lists, t_ns, this.listGapNs) : null;
    this.source = fromLists ? "track lists" : "alerts";
    this.label.textContent = `${new Date(t_ns / 1e6).toLocaleString([], { hour12: false })} · positions from ` +
      (fromLists ? this.listsNote : this.lists.length ? "alerts (no track list kept for this time)" : this.listsNote);
    this.store.clear();
    const now = performance.now();
    for (const rec of fromLists || tracksAt(this.byTrack, t_ns)) this.store.apply(rec, now);
    this.alertList.until_ns = t_ns; this.alertList.render();
    this.onChange();
  }
}
