// In-page measurements read by the tests and benchmarks: draw time per frame, frame intervals
// (Performance API) and alert published -> drawn latency (wall clock, the fusion host's), split at
// the console's queueing for the pages (queued_ns) and the page's handling of the message.

const KEEP = 20000;

export class PerfProbe {
  constructor() {
    this.drawMs = []; this.frameMs = []; this.alertLatencyMs = []; this.arrivalLatencyMs = [];
    this.queuedLatencyMs = []; this.queuedToPageMs = []; this.pageToDrawnMs = [];
    this.pending = []; this.lastFrame = null;
  }

  frame(t) { if (this.lastFrame !== null) this._push(this.frameMs, t - this.lastFrame); this.lastFrame = t; }

  drew(ms) {
    this._push(this.drawMs, ms);
    if (!this.pending.length) return;
    const nowMs = performance.timeOrigin + performance.now();
    for (const [publishedNs, arrivedMs] of this.pending) {
      this._push(this.alertLatencyMs, nowMs - publishedNs / 1e6);
      this._push(this.pageToDrawnMs, nowMs - arrivedMs);
    }
    this.pending.length = 0;
  }

  alertArrived(publishedNs, queuedNs) {
    const nowMs = performance.timeOrigin + performance.now();
    this.pending.push([publishedNs, nowMs]);
    this._push(this.arrivalLatencyMs, nowMs - publishedNs / 1e6);
    if (queuedNs !== undefined) {
      this._push(this.queuedLatencyMs, (queuedNs - publishedNs) / 1e6);
      this._push(this.queuedToPageMs, nowMs - queuedNs / 1e6);
    }
  }

  _push(arr, x) { if (arr.length >= KEEP) arr.splice(0, KEEP / 2); arr.push(x); }

  reset() {
    for (const a of [this.drawMs, this.frameMs, this.alertLatencyMs, this.arrivalLatencyMs, this.queuedLatencyMs,
                     this.queuedToPageMs, this.pageToDrawnMs]) a.length = 0;
    this.lastFrame = null;
  }
}
