// In-page measurements read by the tests and benchmarks: draw time per frame, frame intervals
// (Performance API) and alert published -> drawn latency (wall clock, the fusion host's).

const KEEP = 20000;

export class PerfProbe {
  constructor() {
    this.drawMs = []; this.frameMs = []; this.alertLatencyMs = []; this.arrivalLatencyMs = [];
    this.pending = []; this.lastFrame = null;
  }

  frame(t) { if (this.lastFrame !== null) this._push(this.frameMs, t - this.lastFrame); this.lastFrame = t; }

  drew(ms) {
    this._push(this.drawMs, ms);
    if (!this.pending.length) return;
    const nowMs = performance.timeOrigin + performance.now();
    for (const publishedNs of this.pending) this._push(this.alertLatencyMs, nowMs - publishedNs / 1e6);
    this.pending.length = 0;
  }

  alertArrived(publishedNs) {
    this.pending.push(publishedNs);
    this._push(this.arrivalLatencyMs, performance.timeOrigin + performance.now() - publishedNs / 1e6);
  }

  _push(arr, x) { if (arr.length >= KEEP) arr.splice(0, KEEP / 2); arr.push(x); }

  reset() {
    for (const a of [this.drawMs, this.frameMs, this.alertLatencyMs, this.arrivalLatencyMs]) a.length = 0;
    this.lastFrame = null;
  }
}
