// Map tiles under the site plan (the site file's [console] tile_url, fetched through the console's
// /tiles/z/x/y): Web Mercator tiles placed in the site frame by a local flat-earth approximation
// around the site origin (within a few km of it, well under a pixel at the zooms a site uses).
// A tile that does not come (no network, server down) is simply not drawn: the plan needs none.

const R_M = 6378137;  // the Web Mercator sphere's radius, metres
const KEEP = 300;     // tile images kept

export class TileLayer {
  constructor(plan, onLoad) {
    this.cfg = plan.tiles; this.onLoad = onLoad;
    this.lat0 = plan.origin.lat_deg; this.lon0 = plan.origin.lon_deg;
    this.cosLat0 = Math.cos(this.lat0 * Math.PI / 180);
    this.images = new Map(); this.version = 0; this.drawnCount = 0; this.loaded = 0; this.failed = 0;
  }

  // the zoom whose tiles are about 256 screen pixels wide at the site's latitude
  zoom(view) {
    const z = Math.round(Math.log2(2 * Math.PI * R_M * this.cosLat0 * view.pxPerM / 256));
    return Math.max(0, Math.min(this.cfg.max_zoom, z));
  }

  toLonLat(e_m, n_m) {
    return [this.lon0 + (e_m / (R_M * this.cosLat0)) * 180 / Math.PI, this.lat0 + (n_m / R_M) * 180 / Math.PI];
  }

  toEN(lon_deg, lat_deg) {
    return [(lon_deg - this.lon0) * Math.PI / 180 * R_M * this.cosLat0, (lat_deg - this.lat0) * Math.PI / 180 * R_M];
  }

  static tileXY(lon_deg, lat_deg, z) {
    const k = 2 ** z, lat = lat_deg * Math.PI / 180;
    return [(lon_deg + 180) / 360 * k, (1 - Math.log(Math.tan(lat) + 1 / Math.cos(lat)) / Math.PI) / 2 * k];
  }

  static tileLonLat(x, y, z) {
    const k = 2 ** z;
    return [x / k * 360 - 180, Math.atan(Math.sinh(Math.PI * (1 - 2 * y / k))) * 180 / Math.PI];
  }

  draw(ctx, view) {
    const z = this.zoom(view), k = 2 ** z;
    const [e0, n1] = view.toWorld(0, 0), [e1, n0] = view.toWorld(view.widthPx, view.heightPx);
    const [xa, ya] = TileLayer.tileXY(...this.toLonLat(e0, n1), z);
    const [xb, yb] = TileLayer.tileXY(...this.toLonLat(e1, n0), z);
    let count = 0;
    ctx.globalAlpha = 0.5;  // dimmed under the plan's lines
    for (let x = Math.max(0, Math.floor(xa)); x <= Math.min(k - 1, Math.floor(xb)); x++) {
      for (let y = Math.max(0, Math.floor(ya)); y <= Math.min(k - 1, Math.floor(yb)); y++) {
        const img = this._image(z, x, y);
        if (!img) continue;
        const [sx0, sy0] = view.toScreen(...this.toEN(...TileLayer.tileLonLat(x, y, z)));
        const [sx1, sy1] = view.toScreen(...this.toEN(...TileLayer.tileLonLat(x + 1, y + 1, z)));
        ctx.drawImage(img, sx0, sy0, sx1 - sx0, sy1 - sy0);
        count++;
      }
    }
    ctx.globalAlpha = 1;
    this.drawnCount = count;
    if (count && this.cfg.attribution) {
      ctx.font = "10px system-ui"; ctx.fillStyle = "#c9d1d9";
      ctx.fillText(this.cfg.attribution, view.widthPx - 8 - ctx.measureText(this.cfg.attribution).width, view.heightPx - 6);
    }
  }

  _image(z, x, y) {
    const key = `${z}/${x}/${y}`;
    let t = this.images.get(key);
    if (!t) {
      if (this.images.size >= KEEP) this.images.delete(this.images.keys().next().value);
      t = { img: new Image(), ok: false };
      this.images.set(key, t);
      t.img.onload = () => { t.ok = true; this.loaded++; this.version++; this.onLoad(); };
      t.img.onerror = () => { this.failed++; };
      t.img.src = `/tiles/${key}`;
    }
    return t.ok ? t.img : null;
  }
}
