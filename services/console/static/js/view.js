// Map view: site ENU metres <-> canvas pixels (east right, north up), pan and zoom.

export class View {
  constructor(canvas) {
    this.canvas = canvas;
    this.centerE_m = 0; this.centerN_m = 0;
    this.pxPerM = 2;
    this.widthPx = 1; this.heightPx = 1; this.dpr = 1;
    this.version = 0;  // bumps on every change: layers cache on it
  }

  resize() {
    const r = this.canvas.getBoundingClientRect();
    this.dpr = window.devicePixelRatio || 1;
    this.widthPx = Math.max(1, r.width); this.heightPx = Math.max(1, r.height);
    this.canvas.width = Math.round(this.widthPx * this.dpr);
    this.canvas.height = Math.round(this.heightPx * this.dpr);
    this.version++;
  }

  fit(extent) {  // extent: [minE, minN, maxE, maxN] metres
    const [e0, n0, e1, n1] = extent;
    this.centerE_m = (e0 + e1) / 2; this.centerN_m = (n0 + n1) / 2;
    this.pxPerM = 0.95 * Math.min(this.widthPx / Math.max(1, e1 - e0), this.heightPx / Math.max(1, n1 - n0));
    this.version++;
  }

  toScreen(e_m, n_m) {
    return [this.widthPx / 2 + (e_m - this.centerE_m) * this.pxPerM,
            this.heightPx / 2 - (n_m - this.centerN_m) * this.pxPerM];
  }

  toWorld(x_px, y_px) {
    return [this.centerE_m + (x_px - this.widthPx / 2) / this.pxPerM,
            this.centerN_m - (y_px - this.heightPx / 2) / this.pxPerM];
  }

  // canvas angle (radians, clockwise from +x on screen) of a site azimuth (clockwise from north)
  static screenAngle(az_rad) { return az_rad - Math.PI / 2; }

  attach(onChange) {
    let drag = null;
    this.canvas.addEventListener("pointerdown", (ev) => { drag = [ev.offsetX, ev.offsetY, false]; });
    this.canvas.addEventListener("pointermove", (ev) => {
      if (!drag) return;
      const dx = ev.offsetX - drag[0], dy = ev.offsetY - drag[1];
      if (Math.abs(dx) + Math.abs(dy) > 2) drag[2] = true;
      if (!drag[2]) return;
      this.centerE_m -= dx / this.pxPerM; this.centerN_m += dy / this.pxPerM;
      drag[0] = ev.offsetX; drag[1] = ev.offsetY;
      this.version++; onChange();
    });
    window.addEventListener("pointerup", () => { this.dragged = drag && drag[2]; drag = null; });
    this.canvas.addEventListener("wheel", (ev) => {
      ev.preventDefault();
      const [e, n] = this.toWorld(ev.offsetX, ev.offsetY);
      this.pxPerM = Math.min(200, Math.max(0.05, this.pxPerM * Math.exp(-ev.deltaY * 0.0015)));
      const [e2, n2] = this.toWorld(ev.offsetX, ev.offsetY);
      this.centerE_m += e - e2; this.centerN_m += n - n2;
      this.version++; onChange();
    }, { passive: false });
  }
}
