// Console page: wires the map, the live feed and the panels; draws on animation frames.

import { AlertList } from "./alerts.js";
import { TrackDetail } from "./detail.js";
import { CLASS_SHORT, glyphIcon } from "./glyphs.js";
import { HealthPanel } from "./health.js";
import { HistoryMode } from "./history.js";
import { LiveLink, bannerText } from "./live.js";
import { PerfProbe } from "./perf.js";
import { PlanLayer } from "./plan.js";
import { TileLayer } from "./tiles.js";
import { TrackStore } from "./tracks.js";
import { View } from "./view.js";

const DETAIL_REFRESH_MS = 2000;

const IDLE_REDRAW_MS = 500;

async function getJson(url) {
  const res = await fetch(url, { credentials: "same-origin" });
  if (res.status === 401) { location.href = "/login"; throw new Error("login required"); }
  if (!res.ok) throw new Error(`${url}: ${res.status}`);
  return res.json();
}

function legend(el) {
  for (const cls of ["quadrotor", "helicopter", "bird", "airplane", "unknown"]) {
    const row = document.createElement("div"); row.append(glyphIcon(cls, 16), `${cls} (${CLASS_SHORT[cls]})`); el.append(row);
  }
  const note = document.createElement("div");
  note.textContent = "blue fans: cameras, orange dashed: radars; ellipse: 95 %; arrow: 10 s of travel";
  el.append(note);
}

async function boot() {
  const [session, plan] = await Promise.all([getJson("/api/session"), getJson("/api/site")]);
  document.getElementById("site-name").textContent = plan.site;
  document.getElementById("who").textContent = `${session.user} (${session.role})`;
  document.getElementById("logout").addEventListener("click", async () => {
    await fetch("/logout", { method: "POST", credentials: "same-origin", headers: { "X-CSRF-Token": session.csrf } });
    location.href = "/login";
  });
  legend(document.getElementById("legend"));
  const canvas = document.getElementById("map"), ctx = canvas.getContext("2d");
  const view = new View(canvas);
  let dirty = true;
  const tiles = plan.tiles ? new TileLayer(plan, () => { dirty = true; }) : null;
  const planLayer = new PlanLayer(view, plan, tiles);
  const live = new TrackStore(), perf = new PerfProbe();
  const detail = new TrackDetail(document.getElementById("detail"), document.getElementById("detail-id"),
                                 document.getElementById("belief-chart"));
  let selected = null, health = null, lastDraw = 0;
  const select = (id) => { selected = id; dirty = true; detail.show(id); };
  const alerts = new AlertList(document.getElementById("alerts"), session, plan, select);
  const healthPanel = new HealthPanel(document.querySelector("#health tbody"));
  const history = new HistoryMode(alerts, () => { dirty = true; });
  // the open detail also follows a track no alert is about (a quiet label such as airplane): its
  // sensors, scores and camera crop every few seconds, besides after each alert about it
  setInterval(() => {
    if (selected !== null && !history.active && document.visibilityState === "visible") detail.show(selected);
  }, DETAIL_REFRESH_MS);
  const banner = document.getElementById("banner"), linkPill = document.getElementById("link-state");

  let bannerShown = false;
  function showBanner(linkState) {
    const b = bannerText(linkState, health);
    banner.hidden = !b; if (b) { banner.className = b[0]; banner.textContent = b[1]; }
    linkPill.textContent = linkState === "open" ? (b && b[0] === "bad" ? "degraded" : "live") : "offline";
    linkPill.className = `pill ${linkState === "open" && !(b && b[0] === "bad") ? "ok" : "bad"}`;
    // the banner takes room from the map only when it appears or goes: resize then, not on every
    // health message (a resize reallocates the canvas and rebuilds every cached layer: a long frame each second)
    if (bannerShown !== !!b) { bannerShown = !!b; requestAnimationFrame(() => view.resize() || (dirty = true)); }
  }

  function onMessage(m) {
    const now = performance.now();
    switch (m.type) {
      case "snapshot":
        live.clear();
        for (const t of m.tracks) live.apply(t, now);
        alerts.set(m.alerts); health = m.health; healthPanel.render(health); showBanner(link.state);
        break;
      case "tracks": for (const t of m.tracks) live.apply(t, now); break;
      case "alert":
        if (m.track) live.apply(m.track, now);
        alerts.add(m.alert); perf.alertArrived(m.alert.published_ns, m.queued_ns);
        if (m.alert.event === "ack" && m.alert.about_alert_id != null) {
          alerts.acked(m.alert.about_alert_id, { by: m.alert.ack_by, note: m.alert.ack_note });
        }
        if (selected === m.alert.track_id) detail.show(selected);
        break;
      case "gone": live.remove(m.ids); break;
      case "ack": alerts.acked(m.alert_id, m.ack); break;
      case "health": health = m.health; healthPanel.render(health); showBanner(link.state); break;
      default: break;
    }
    dirty = true;
  }

  const link = new LiveLink(onMessage, (s) => { showBanner(s); });
  view.resize(); view.fit(plan.extent_enu_m);
  view.attach(() => { dirty = true; });
  window.addEventListener("resize", () => { view.resize(); dirty = true; });
  canvas.addEventListener("click", (ev) => {
    if (view.dragged) return;
    const store = history.active ? history.store : live;
    const id = store.hit(view, ev.offsetX, ev.offsetY);
    if (id !== null) select(id);
  });

  function frame(t) {
    perf.frame(t);
    const store = history.active ? history.store : live;
    if (dirty || store.animating() || t - lastDraw > IDLE_REDRAW_MS || window.__uavfuse.forceDraw) {
      const t0 = performance.now();
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.clearRect(0, 0, canvas.width, canvas.height);
      ctx.drawImage(planLayer.get(), 0, 0);  // the static plan, redrawn only when the view changes
      ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
      store.draw(ctx, view, t0, selected);
      if (alerts.dirty) alerts.render();
      perf.drew(performance.now() - t0);
      dirty = false; lastDraw = t;
    }
    requestAnimationFrame(frame);
  }
  window.__uavfuse = { live, view, perf, plan, session, history, alerts, link, tiles, forceDraw: false,
                       get drawn() { return (history.active ? history.store : live).drawn; },
                       get banner() { return banner.hidden ? null : banner.textContent; } };
  requestAnimationFrame(frame);
}

boot().catch((err) => { document.getElementById("banner").hidden = false; document.getElementById("banner").textContent = String(err); });
