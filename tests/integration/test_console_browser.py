"""The operator console in a real browser (Debian's Chromium via Playwright) against a real
router, the real fusion service and the console, fed by synthetic camera and radar agents.

In order (one site for the module): a track appears on the map within 1 s of its first alert,
with the alert's label and position; a zone-entry alert appears in the list; the track detail
shows a camera agent's snapshot crop of the track with its box; acknowledgement
(a viewer cannot, an operator can; it lands in the fusion history); a lost track fades; a
router restart and a fusion restart are survived and shown (banner); a console restart is
survived by the page, which reconnects on its own; the history slider replays the history (the
stored track lists place the tracks).
Screenshots of the main views go to the test's temporary folder, or to ``reports/console/``
with ``UAVFUSE_REFRESH_REPORTS=1`` (a test run leaves the checkout as it found it).
"""

from __future__ import annotations

import itertools
import os
import time

import cv2
import msgpack
import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import BusSettings, load_site
from common.messages import Alert, TrackList
from services.evaluation.synthetic import SyntheticTarget
from tests.conftest import (
    ROOT,
    SITES,
    assert_stops_on_sigterm,
    free_port,
    start_router,
    stop_process,
)
from tests.integration.console_support import (
    Feed,
    add_account,
    launch_browser,
    start_console,
    start_fusion,
    wait_for,
)

pytestmark = pytest.mark.slow
SITE_PATH = SITES / "demo.toml"
REPORT_SHOTS = ROOT / "reports" / "console"
DRAWN = "(id) => { const u = window.__uavfuse; return u ? (u.drawn[id] || null) : null; }"


class Rig:
    """Router, fusion, console, feed, browser pages: the parts the tests restart."""

    def __init__(self, tmp):
        self.tmp, self.site = tmp, load_site(SITE_PATH)
        refresh = os.environ.get("UAVFUSE_REFRESH_REPORTS") == "1"
        self.shots = REPORT_SHOTS if refresh else tmp / "screenshots"
        self.shots.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.router = start_router(self.port)
        self.fusion = self.start_fusion()
        self.accounts = tmp / "accounts"
        add_account(self.accounts, "olga", "operator", "operator-password")
        add_account(self.accounts, "vic", "viewer", "viewer-password")
        self.metrics_port = free_port()
        self.console, self.base = start_console(SITE_PATH, self.endpoint, tmp / "console.log", "--accounts",
                                                str(self.accounts), "--loopback-role", "none", "--metrics-port",
                                                str(self.metrics_port))
        self.feed = Feed(self.site, self.endpoint, []).start()
        self.bus = Bus(BusSettings(connect=[self.endpoint], connect_timeout_ms=5000)).open()
        self.alerts = self.bus.subscribe(keys.fusion("demo", "alerts"))
        self.track_lists = self.bus.subscribe(keys.fusion("demo", "tracks"))
        self.seen: list[tuple[Alert, float]] = []
        self.fused: dict[tuple[int, int], list[float]] = {}  # (track id, stamp ns) -> fusion's p_enu_m

    def start_fusion(self):
        return start_fusion(SITE_PATH, self.endpoint, self.tmp / "history.sqlite", self.tmp / "fusion.log")

    def wait_alert(self, pred, timeout_s: float, what: str) -> tuple[Alert, float]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r = self.alerts.get(0.05)
            if r is None:
                continue
            a = decode(r.payload, Alert)
            self.seen.append((a, time.monotonic()))
            if pred(a):
                return a, time.monotonic()
        raise AssertionError(f"no {what} alert within {timeout_s} s; got {[(a.event, a.label) for a, _ in self.seen]}")

    def fused_at(self, track_id: int, t_ns: float) -> list[float] | None:
        """Fusion's own position of a track at stamp ``t_ns`` (its alerts and track lists seen so far;
        the page's stamps are JavaScript doubles: within 1 us)."""
        while (r := self.track_lists.get(0.0)) is not None:
            for t in decode(r.payload, TrackList).tracks:
                if t.p_enu_m is not None:
                    self.fused[(t.track_id, t.stamp_ns)] = t.p_enu_m
        for a, _ in self.seen:
            if a.p_enu_m is not None:
                self.fused.setdefault((a.track_id, a.stamp_ns), a.p_enu_m)
        near = [k for k in self.fused if k[0] == track_id and abs(k[1] - t_ns) < 1000]
        return self.fused[near[0]] if near else None

    def close(self):
        self.feed.stop()
        self.bus.close()
        for p in (self.console, self.fusion, self.router):
            stop_process(p)


def login(browser, base: str, user: str, password: str):
    page = browser.new_page(viewport={"width": 1400, "height": 850})
    page.goto(base + "/")
    assert page.url.endswith("/login")
    page.fill("input[name=user]", user)
    page.fill("input[name=password]", password)
    page.click("button[type=submit]")
    page.wait_for_function("() => window.__uavfuse && window.__uavfuse.link.state === 'open'", timeout=10000)
    return page


def banner(page) -> str | None:
    return page.evaluate("() => window.__uavfuse.banner")


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    from playwright.sync_api import sync_playwright

    assert os.path.exists("/usr/bin/chromium"), "Debian's chromium is needed (make sysdeps installs it)"
    r = Rig(tmp_path_factory.mktemp("console-browser"))
    with sync_playwright() as pw:
        r.browser = launch_browser(pw)
        try:
            r.op = login(r.browser, r.base, "olga", "operator-password")
            r.viewer = login(r.browser, r.base, "vic", "viewer-password")
            yield r
        finally:
            r.browser.close()
            r.close()
            for name in ("fusion.log", "console.log"):
                print(f"--- {name}\n" + (r.tmp / name).read_text()[-3000:])


def test_a_track_is_drawn_within_1s_of_its_first_alert_where_the_alert_says(rig):
    # a quadrotor west of the stadium flying east into it, seen by both cameras and the west radar
    target = SyntheticTarget(1, "quadrotor", np.array([40.0, 70.0, 60.0]), np.array([4.0, 0.0, 0.0]), time.time_ns())
    rig.feed.set_targets([target])
    rig.target = target
    a, t_alert = rig.wait_alert(lambda a: a.event == "new", 20, "new")
    drawn = wait_for(lambda: rig.op.evaluate(DRAWN, a.track_id), 1.0, f"track {a.track_id} on the map")
    print(f"track drawn {time.monotonic() - t_alert:.3f} s after its first alert reached this process")
    assert time.monotonic() - t_alert <= 1.0
    assert drawn["label"] == a.label == "quadrotor"
    # where fusion put the track at the instant the map shows (the target moves 4 m/s: the map may
    # already show a newer track list than the alert; comparing with the alert's place raced)
    p = rig.fused_at(a.track_id, drawn["t_ns"])
    assert p is not None, (drawn, sorted(k for k in rig.fused if k[0] == a.track_id))
    assert drawn["t_ns"] >= a.stamp_ns - 1000  # never an older place than the first alert's
    assert np.hypot(drawn["e"] - p[0], drawn["n"] - p[1]) < 0.1 and abs(drawn["u"] - p[2]) < 0.1, (drawn, p)
    print(f"the map showed fusion's place {(drawn['t_ns'] - a.stamp_ns) * 1e-9:.3f} s after the alert's, "
          f"{np.hypot(drawn['e'] - a.p_enu_m[0], drawn['n'] - a.p_enu_m[1]):.2f} m from it")
    x, y = rig.op.evaluate("([e, n]) => window.__uavfuse.view.toScreen(e, n)", [drawn["e"], drawn["n"]])
    assert abs(x - drawn["x"]) < 1 and abs(y - drawn["y"]) < 1  # drawn where the site frame puts it
    rig.op.wait_for_selector(f"#alerts li[data-alert-id='{a.alert_id}']", timeout=1000)
    rig.track_id = a.track_id


def test_a_zone_entry_alert_appears_in_the_list(rig):
    a, _ = rig.wait_alert(lambda a: a.event == "zone_enter" and a.track_id == rig.track_id, 20, "zone_enter")
    sel = f"#alerts li[data-alert-id='{a.alert_id}']"
    rig.op.wait_for_selector(sel, timeout=2000)
    li = rig.op.locator(sel)  # a locator: the list is re-rendered under it
    assert a.zone == "stadium" and f"sev-{a.severity}" in li.get_attribute("class")
    assert a.severity in li.inner_text().lower() and "stadium" in li.inner_text()
    # the target hovers from now on: a click at the glyph of a track moving 4 m/s (9 px/s here)
    # missed its 14 px hit radius whenever the browser took over 1.5 s to act on it under load
    now = time.time_ns()
    rig.feed.set_targets([SyntheticTarget(1, "quadrotor", rig.target.p_at(now), np.zeros(3), now)])

    def settled():  # the track's estimate has stopped too: its glyph moves < 2 px in 0.5 s
        d0 = rig.op.evaluate(DRAWN, rig.track_id)
        time.sleep(0.5)
        d1 = rig.op.evaluate(DRAWN, rig.track_id)
        return d1 if np.hypot(d1["x"] - d0["x"], d1["y"] - d0["y"]) < 2.0 else None

    d = wait_for(settled, 10, "the hovering track's glyph to settle")
    rig.op.click("#map", position={"x": d["x"], "y": d["y"]})  # the track's glyph: its detail panel opens
    rig.op.wait_for_function(f"() => document.getElementById('detail-id').textContent === '#{rig.track_id}'",
                             timeout=3000)
    rig.op.screenshot(path=str(rig.shots / "live.png"))
    rig.zone_alert = a


def test_the_track_detail_shows_the_camera_crop_with_its_box(rig):
    """A camera agent's snapshot (a synthetic frame cut by the agent's own cropper) reaches the open
    track detail panel: the image loads and the box is drawn where the snapshot puts it."""
    from common.messages import CameraCrop, CameraSnapshot
    from common.sensors import build_cameras
    from services.camera.snapshots import crop_jpeg, crop_region_px

    d = rig.op.evaluate(DRAWN, rig.track_id)
    p = np.array([d["e"], d["n"], d["u"]])
    cams = {c: m for c, m in build_cameras(rig.site).items() if c in rig.feed.cameras and m.in_view(p[None])[0]}
    assert cams, "the hovering target is in no feeding camera's view"
    puts = {}
    for cid, cam in cams.items():
        u, v = cam.project(p[None])[0][0] + 0.5  # camera-model pixel -> edge coordinates
        frame = np.full((720, 1280, 3), 170, np.uint8)
        cv2.ellipse(frame, (int(u), int(v)), (14, 6), 0, 0, 360, (40, 40, 40), -1)
        box = [u - 16.0, v - 8.0, u + 16.0, v + 8.0]
        region = crop_region_px(box, (1280, 720))
        x1, y1, x2, y2 = region
        crop = CameraCrop(bbox_uv_px=box, crop_uv_px=region, track_id=4242, label="quadrotor", score=0.87,
                          jpeg=crop_jpeg(frame[y1:y2, x1:x2]))
        roof = rig.site.camera(cid).rooftop
        puts[keys.snapshot("demo", roof, cid)] = (cid, roof, crop)
    seq = 0

    def shown():
        nonlocal seq
        for key, (cid, roof, crop) in puts.items():  # the agent's stream, faster: the panel refreshes on alerts
            rig.bus.put(key, encode(CameraSnapshot(site="demo", rooftop=roof, camera_id=cid,
                                                   stamp_ns=time.time_ns(), seq=seq, image_size_px=[1280, 720],
                                                   crops=[crop])))
        seq += 1
        return rig.op.evaluate("""() => { const i = document.getElementById('track-crop');
            return i && i.complete && i.naturalWidth > 0 ? [i.naturalWidth, i.naturalHeight,
              document.querySelector('#detail figcaption').textContent,
              [...['left', 'top', 'width', 'height']].map((k) => parseFloat(document.querySelector('.crop-box').style[k]))]
              : null; }""")

    t0 = time.monotonic()
    w, h, caption, box_pct = wait_for(lambda: shown() or time.sleep(0.25), 8, "the crop image in the track detail")
    print(f"crop shown {time.monotonic() - t0:.2f} s after the first snapshot: {caption!r}")
    assert "track 4242" in caption and "quadrotor 0.87" in caption and caption.split(" ")[0] in cams
    crop = next(c for cid, _, c in puts.values() if cid == caption.split(" ")[0])
    x1, y1, x2, y2 = crop.crop_uv_px
    assert (w, h) == (x2 - x1, y2 - y1)  # small crops travel unscaled
    assert abs(box_pct[0] - 100 * (crop.bbox_uv_px[0] - x1) / (x2 - x1)) < 0.5
    assert abs(box_pct[2] - 100 * 32 / (x2 - x1)) < 0.5
    rig.op.locator("#detail-panel").screenshot(path=str(rig.tmp / "detail-crop.png"))


def test_a_viewer_cannot_acknowledge_and_an_operator_can_and_it_is_in_the_history(rig):
    aid = rig.zone_alert.alert_id
    sel = f"#alerts li[data-alert-id='{aid}'] button.ack"
    rig.viewer.wait_for_selector(sel, timeout=3000)
    assert rig.viewer.locator(sel).is_disabled()
    status = rig.viewer.evaluate("""async (id) => (await fetch('/api/ack', {method: 'POST',
        headers: {'Content-Type': 'application/json', 'X-CSRF-Token': window.__uavfuse.session.csrf},
        body: JSON.stringify({alert_id: id, note: 'viewer'})})).status""", aid)
    assert status == 403
    if not rig.bus.query(f"{keys.fusion('demo', 'acks')}?alert_id={aid}", timeout_s=2.0):
        pytest.skip("this fusion service has no fusion/acks queryable yet (issue 16's ack, in progress)")
    rig.op.click(f"#alerts li[data-alert-id='{aid}'] button.ack")
    rig.op.fill("#ack-note", "seen from the console")
    rig.op.click("#ack-ok")
    rig.op.wait_for_selector(f"#alerts li[data-alert-id='{aid}'] .acked", timeout=5000)
    ack, _ = rig.wait_alert(lambda a: a.event == "ack" and a.about_alert_id == aid, 5, "ack")
    assert ack.ack_by == "olga" and ack.ack_note == "seen from the console"
    hist = rig.bus.query(f"{keys.fusion('demo', 'history')}?since_ns={rig.zone_alert.published_ns}", timeout_s=5)
    stored = [decode(x, Alert) for x in msgpack.unpackb(hist[0].payload, raw=False)]
    assert any(s.event == "ack" and s.about_alert_id == aid and s.ack_by == "olga" for s in stored)
    rig.viewer.wait_for_selector(f"#alerts li[data-alert-id='{aid}'] .acked", timeout=3000)  # every page sees it


def test_a_lost_track_fades(rig):
    rig.feed.set_targets([])
    wait_for(lambda: (rig.op.evaluate(DRAWN, rig.track_id) or {}).get("state") == "lost", 6, "the track lost")
    a1 = rig.op.evaluate(DRAWN, rig.track_id)["alpha"]
    time.sleep(0.5)
    a2 = rig.op.evaluate(DRAWN, rig.track_id)["alpha"]
    assert a1 < 1 and a2 < a1


def test_a_router_restart_is_shown_and_survived(rig):
    connects = rig.op.evaluate("() => window.__uavfuse.link.connects")
    stop_process(rig.router)
    t0 = time.monotonic()
    wait_for(lambda: "router unreachable" in (banner(rig.op) or ""), 4, "the router banner")
    print(f"router banner {time.monotonic() - t0:.2f} s after the router stopped")
    rig.op.screenshot(path=str(rig.shots / "router-down.png"))
    rig.router = start_router(rig.port)
    t0 = time.monotonic()
    wait_for(lambda: banner(rig.op) is None, 15, "the banner to clear")
    print(f"router banner cleared {time.monotonic() - t0:.2f} s after the router was back")
    t = SyntheticTarget(2, "helicopter", np.array([100.0, 60.0, 70.0]), np.array([0.0, 2.0, 0.0]), time.time_ns())
    rig.feed.set_targets([t])
    a, _ = rig.wait_alert(lambda a: a.event == "new" and a.label == "helicopter", 20, "new after the restart")
    wait_for(lambda: rig.op.evaluate(DRAWN, a.track_id), 2, "the new track on the map")
    assert rig.op.evaluate("() => window.__uavfuse.link.connects") == connects  # the page never lost the console


def test_a_fusion_restart_is_shown_and_survived(rig):
    stop_process(rig.fusion)
    t0 = time.monotonic()
    wait_for(lambda: "Fusion service not running" in (banner(rig.op) or ""), 4, "the fusion banner")
    print(f"fusion banner {time.monotonic() - t0:.2f} s after fusion stopped")
    rig.fusion = rig.start_fusion()
    t0 = time.monotonic()
    wait_for(lambda: banner(rig.op) is None, 20, "the banner to clear")
    print(f"fusion banner cleared {time.monotonic() - t0:.2f} s after fusion was started")
    a, _ = rig.wait_alert(lambda a: a.event in ("new", "update"), 20, "an alert from the restarted fusion")
    wait_for(lambda: rig.op.evaluate(DRAWN, a.track_id), 2, "its track on the map")


def test_the_page_reconnects_by_itself_after_a_console_restart(rig):
    port = free_port()
    console, base = start_console(SITE_PATH, rig.endpoint, rig.tmp / "console2.log", "--loopback-role", "viewer",
                                  port=port)
    page = rig.browser.new_page(viewport={"width": 1200, "height": 700})
    try:
        page.goto(base + "/")
        page.wait_for_function("() => window.__uavfuse && window.__uavfuse.link.state === 'open'", timeout=10000)
        assert_stops_on_sigterm(console)  # exits 0 within 2 s with a page connected
        wait_for(lambda: "Console connection lost" in (banner(page) or ""), 4, "the lost-console banner")
        console, _ = start_console(SITE_PATH, rig.endpoint, rig.tmp / "console2.log", "--loopback-role", "viewer",
                                   port=port)
        t0 = time.monotonic()
        wait_for(lambda: page.evaluate("() => window.__uavfuse.link.connects") == 2, 10, "the page to reconnect")
        print(f"page reconnected {time.monotonic() - t0:.2f} s after the console answered again")
        wait_for(lambda: banner(page) is None, 5, "the banner to clear")
        wait_for(lambda: page.evaluate("() => Object.keys(window.__uavfuse.drawn).length"), 5, "tracks again")
    finally:
        page.close()
        stop_process(console)


def test_the_history_slider_replays_the_fusion_history(rig):
    # the lost track of the first test has left the live map (faded out over 10 s)
    wait_for(lambda: rig.op.evaluate(DRAWN, rig.track_id) is None, 10, "the lost track to leave the map")
    # the 15 min span replays at 1 s steps (1 h: 3 s, longer than this module's tracks may live when
    # its tests run fast: a track then sits in one list only and no two lists share it)
    rig.op.select_option("#history-span", "900")
    rig.op.click("#history-toggle")
    rig.op.wait_for_function("() => window.__uavfuse.history.active", timeout=5000)
    # fusion's stored track lists, one per step of the page's span (as the page asked for them):
    # the slider goes half-way between two consecutive ones that hold the same confirmed track
    step_ns = rig.op.evaluate("() => window.__uavfuse.history.stepNs")
    t_first = rig.seen[0][0].published_ns
    hist = rig.bus.query(f"{keys.fusion('demo', 'track_history')}?since_ns={t_first - 10**10};step_ns={step_ns}",
                         timeout_s=5)
    lists = [decode(x, TrackList) for x in msgpack.unpackb(hist[0].payload, raw=False)]
    assert len({tl.stamp_ns // step_ns for tl in lists}) == len(lists) >= 2
    at = {(tr.track_id, tl.stamp_ns): tr.p_enu_m for tl in lists for tr in tl.tracks
          if tr.state == "confirmed" and tr.p_enu_m is not None}
    stamps = [tl.stamp_ns for tl in lists]
    pairs = [(tid, a, b) for a, b in itertools.pairwise(stamps) for tid, t in at if t == a and (tid, b) in at]
    assert pairs, (sorted(at), stamps)
    track_id, a, b = next((x for x in pairs if x[1] >= t_first), pairs[-1])  # after the first alert where it can
    frac = rig.op.evaluate(f"() => {{ const h = window.__uavfuse.history; return ({(a + b) // 2} - h.t0) / "
                           "(h.t1 - h.t0); }")
    rig.op.evaluate(f"() => {{ const s = document.getElementById('history-slider'); s.value = "
                    f"Math.round({frac} * s.max); s.dispatchEvent(new Event('input')); }}")
    drawn = wait_for(lambda: rig.op.evaluate(DRAWN, track_id), 3, f"track {track_id} at its time in the history")
    rig.op.screenshot(path=str(rig.shots / "history.png"))
    assert rig.op.evaluate("() => window.__uavfuse.history.source") == "track lists"
    t = drawn["t_ns"]  # the slider's time: between the two lists, and the page interpolates between them
    assert a <= t < b, (a, t, b)
    pa, pb = np.asarray(at[(track_id, a)]), np.asarray(at[(track_id, b)])
    p = pa + (t - a) / (b - a) * (pb - pa)
    assert np.hypot(drawn["e"] - p[0], drawn["n"] - p[1]) < 0.05, (drawn, p)
    shown = rig.op.evaluate("() => [...document.querySelectorAll('#alerts li')].map((li) => Number(li.dataset.alertId))")
    stored = rig.bus.query(f"{keys.fusion('demo', 'history')}?since_ns=0", timeout_s=5)
    published = {al.alert_id: al.published_ns for al in
                 (decode(x, Alert) for x in msgpack.unpackb(stored[0].payload, raw=False))}
    assert all(published[i] <= t for i in shown), (t, shown)  # only what had happened by then
    assert any(ns > t for ns in published.values())
    rig.op.click("#history-toggle")


def test_the_console_exports_prometheus_metrics(rig):
    import urllib.request

    text = urllib.request.urlopen(f"http://127.0.0.1:{rig.metrics_port}/metrics", timeout=5).read().decode()
    values = {}
    for line in text.splitlines():
        if line.startswith("uavfuse_") and " " in line:
            name, v = line.rsplit(" ", 1)
            values[name] = float(v)
    assert values['uavfuse_clients{service="console"}'] >= 2  # the operator's and the viewer's pages
    assert values['uavfuse_counters_total{key="alerts",service="console"}'] > 0
    assert values['uavfuse_alert_to_pages_ms_count{service="console"}'] > 0
    assert values['uavfuse_build_info{service="console",version="' + text.split('version="')[1].split('"')[0] + '"}'] == 1
