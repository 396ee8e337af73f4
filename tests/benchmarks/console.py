"""Console benchmark (issue 17): alert published -> drawn, page frame time, console CPU and memory.

Real processes on loopback: router, the real fusion service, ``uavfuse console``, headless
Chromium (Debian's, driven by Playwright) with the console page open. Three parts:

* **latency**: N rooftops x T targets at 10 Hz (the ring site and the publishers of
  ``tests/benchmarks/load.py``) into fusion; the page records, for every alert it receives,
  ``drawn - published_ns`` on the wall clock (``performance.timeOrigin + performance.now()``
  after the frame that drew it: map and alert list). Target p99 <= 250 ms at 20 x 10.
* **frames**: 200 live tracks with trails, published as track lists at 10 Hz on the fusion
  tracks key by this script (a load generator for the page: fusion's own output at that
  count needs more CPU than this machine has beside a browser), every frame redrawn; the
  page's draw time per frame and its requestAnimationFrame intervals (Performance API).
  Target: median frame time <= 16 ms.
* **demo**: the demo site with three targets from synthetic agents through the real fusion
  service, the console and P pages connected; console CPU share and RSS. Target <= 0.1 core.

Run: ``.venv/bin/python tests/benchmarks/console.py [--part latency|frames|demo] [--duration S]``.
Writes ``results/console.json`` and ``results/console.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "tests" / "benchmarks" / "results"


def _pct(xs, q):
    import numpy as np

    return float(np.percentile(np.asarray(xs, float), q)) if len(xs) else None


def _cpu_s(pid: int) -> float:
    from tests.benchmarks.load import _cpu_s as cpu_s

    return cpu_s(pid)


def _rss_mb(pid: int) -> float:
    from tests.benchmarks.load import _rss_mb as rss_mb

    return rss_mb(pid) or float("nan")


def _open_page(browser, base: str):
    page = browser.new_page(viewport={"width": 1400, "height": 850})
    page.goto(base + "/")
    page.wait_for_function("() => window.__uavfuse && window.__uavfuse.link.state === 'open'", timeout=20000)
    return page


def part_latency(browser, tmp: Path, n_roofs: int, n_targets: int, duration_s: float, n_pub: int,
                 pub_nice: int = 0, pregen: bool = True) -> dict:
    from tests.benchmarks.load import ENV, TICK_NS, write_site
    from tests.conftest import free_port, start_router, stop_process
    from tests.integration.console_support import start_console, start_fusion

    ep = f"tcp/127.0.0.1:{(port := free_port())}"
    write_site(site_path := tmp / "ring.toml", n_roofs, ep, tmp / "ring.sqlite")
    router = start_router(port)
    fusion = start_fusion(site_path, ep, tmp / "ring.sqlite", tmp / "ring-fusion.log")
    metrics_port = free_port()
    console, base = start_console(site_path, ep, tmp / "ring-console.log", "--metrics-port", str(metrics_port))
    pubs = []
    try:
        page = _open_page(browser, base)
        # 6 s for fusion and the publishers; pre-generating 40 s of detections takes longer
        t_start = (time.time_ns() // TICK_NS + (60 + int(duration_s * 10) if pregen else 60)) * TICK_NS
        t_end = t_start + int(duration_s * 1e9)
        roofs = [f"r{i}" for i in range(n_roofs)]
        for k in range(n_pub):
            nice = ["nice", "-n", str(pub_nice)] if pub_nice else []
            pubs.append(subprocess.Popen([*nice, sys.executable, str(ROOT / "tests/benchmarks/load.py"), "publish",
                                          str(site_path), ",".join(roofs[k::n_pub]), str(n_targets), str(t_start),
                                          str(t_end), str(k + 10), *(["--pregen"] if pregen else [])], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                                         text=True))
        for p in pubs:
            assert p.stdout.readline().strip() == "ready"
        time.sleep(max(0.0, (t_start - time.time_ns()) / 1e9 + 5.0))  # tracks confirmed, first alerts out
        page.evaluate("() => window.__uavfuse.perf.reset()")
        procs = {"console": [console], "fusion": [fusion], "publishers": pubs}
        cpu0 = {k: sum(_cpu_s(p.pid) for p in v) for k, v in procs.items()}
        w0 = time.monotonic()
        time.sleep(max(1.0, (t_end - time.time_ns()) / 1e9))
        shares = {k: round((sum(_cpu_s(p.pid) for p in v) - cpu0[k]) / (time.monotonic() - w0), 3)
                  for k, v in procs.items()}
        cpu = shares["console"]
        lat = page.evaluate("() => window.__uavfuse.perf.alertLatencyMs.slice()")
        frames = page.evaluate("() => window.__uavfuse.perf.frameMs.slice()")
        arrival = page.evaluate("() => window.__uavfuse.perf.arrivalLatencyMs.slice()")
        split = {k: page.evaluate(f"() => window.__uavfuse.perf.{k}.slice()")
                 for k in ("queuedLatencyMs", "queuedToPageMs", "pageToDrawnMs")}
        server = _histogram_quantiles(metrics_port, "uavfuse_alert_to_pages_ms")
        queue_wait = _histogram_quantiles(metrics_port, "uavfuse_page_queue_wait_ms")
        tracks = page.evaluate("() => Object.keys(window.__uavfuse.drawn).length")
        late = []
        for p in pubs:
            out, _ = p.communicate(timeout=30)
            last = (out or "").strip().splitlines()[-1:] or ["{}"]
            late.append(json.loads(last[0]).get("late_ticks"))
    finally:
        for p in pubs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            stop_process(p)
        for p in (console, fusion, router):
            stop_process(p)
    return {"rooftops": n_roofs, "targets": n_targets, "measured_s": duration_s - 5.0, "alerts_drawn": len(lat),
            "tracks_on_map": tracks, "published_to_drawn_ms": {"p50": _pct(lat, 50), "p99": _pct(lat, 99),
                                                                 "max": max(lat) if lat else None},
            "console_cpu_share": round(cpu, 3), "load_1min": os.getloadavg()[0],
            "cpu_shares": shares, "publishers_nice": pub_nice, "publishers_pregenerated": pregen,
            "publisher_late_ticks": late,
            "published_to_queued_for_pages_ms": server, "queued_to_socket_ms": queue_wait,
            "published_to_page_ms": {"p50": _pct(arrival, 50), "p99": _pct(arrival, 99)},
            "split_ms": {name: {"p50": _pct(split[k], 50), "p99": _pct(split[k], 99)} for name, k in (
                ("published_to_queued", "queuedLatencyMs"), ("queued_to_page", "queuedToPageMs"),
                ("page_to_drawn", "pageToDrawnMs"))},
            "page_frame_interval_ms": {"p50": _pct(frames, 50)}}


def _histogram_quantiles(port: int, name: str) -> dict:
    """p50 / p99 (bucket upper bounds, ms) of a histogram on a console's metrics endpoint."""
    import urllib.request

    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    buckets = []
    for line in text.splitlines():
        if line.startswith(name + "_bucket"):
            le = line.split('le="')[1].split('"')[0]
            buckets.append((float("inf") if le == "+Inf" else float(le), float(line.rsplit(" ", 1)[1])))
    buckets.sort()
    total = buckets[-1][1] if buckets else 0
    q = {k: next((le for le, n in buckets if n >= f * total), None) if total else None
         for k, f in (("p50_le", 0.5), ("p99_le", 0.99))}
    return {**q, "count": total}


def _track_list(n: int, t_ns: int):
    from common.messages import FusedTrack, TrackList

    classes = ("quadrotor", "helicopter", "bird", "airplane")
    out = []
    for i in range(n):
        r, w = 40 + 2.0 * (i % 60), 0.05 + 0.002 * (i % 17)
        a = w * t_ns * 1e-9 + i
        out.append(FusedTrack(track_id=i + 1, stamp_ns=t_ns, p_enu_m=[100 + r * math.sin(a), 70 + r * math.cos(a),
                                                                      40.0 + i % 50],
                              cov_enu_m2=[9.0, 2.0, 0.0, 2.0, 4.0, 0.0, 0.0, 0.0, 4.0],
                              v_enu_mps=[r * w * math.cos(a), -r * w * math.sin(a), 0.0], label=classes[i % 4],
                              class_scores={classes[i % 4]: 0.9}, rule="max", sensors=["west-cam1", "west-radar"],
                              state="confirmed", belief={classes[i % 4]: 0.9}))
    return TrackList(site="demo", stamp_ns=t_ns, tracks=out)


def console_alone(tmp: Path, log_name: str):
    """A router and the demo site's console, nothing else: (endpoint, router, console, base URL)."""
    from tests.conftest import SITES, free_port, start_router
    from tests.integration.console_support import start_console

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = start_router(port)
    console, base = start_console(SITES / "demo.toml", ep, tmp / log_name)
    return ep, router, console, base


def part_frames(browser, tmp: Path, n_tracks: int, warmup_s: float, measure_s: float) -> dict:
    from common import keys
    from common.bus import Bus
    from common.codec import encode
    from common.config import BusSettings
    from tests.conftest import stop_process

    ep, router, console, base = console_alone(tmp, "frames-console.log")
    try:
        page = _open_page(browser, base)
        page.evaluate("() => { window.__uavfuse.forceDraw = true; }")  # every frame redrawn: the worst case
        page.evaluate("() => window.__uavfuse.perf.reset()")
        time.sleep(5.0)  # the same page with no tracks: what the machine gives a page at this moment
        idle = page.evaluate("() => window.__uavfuse.perf.frameMs.slice()")
        with Bus(BusSettings(connect=[ep])) as bus:
            key = keys.fusion("demo", "tracks")
            t0 = time.monotonic()
            measured = False
            nxt = time.monotonic()
            while time.monotonic() - t0 < warmup_s + measure_s:
                bus.put(key, encode(_track_list(n_tracks, time.time_ns())), fanout=True)
                if not measured and time.monotonic() - t0 >= warmup_s:
                    page.evaluate("() => window.__uavfuse.perf.reset()")
                    measured = True
                nxt += 0.1
                time.sleep(max(0.0, nxt - time.monotonic()))
            draw = page.evaluate("() => window.__uavfuse.perf.drawMs.slice()")
            frames = page.evaluate("() => window.__uavfuse.perf.frameMs.slice()")
            drawn = page.evaluate("() => Object.keys(window.__uavfuse.drawn).length")
            trail = page.evaluate("() => Math.max(...[...window.__uavfuse.live.tracks.values()].map(t => t.trail.length))")
            page.screenshot(path=str(tmp / "frames.png"))
    finally:
        stop_process(console)
        stop_process(router)
    return {"tracks": n_tracks, "tracks_drawn": drawn, "trail_points_per_track": trail, "measured_s": measure_s,
            "frames": len(frames), "draw_ms": {"p50": _pct(draw, 50), "p95": _pct(draw, 95)},
            "frame_interval_ms": {"p50": _pct(frames, 50), "p95": _pct(frames, 95)},
            "idle_frame_interval_ms": {"p50": _pct(idle, 50), "p95": _pct(idle, 95)}, "load_1min": os.getloadavg()[0]}


def part_demo(browser, tmp: Path, duration_s: float, n_pages: int) -> dict:
    import numpy as np

    from common.config import load_site
    from services.evaluation.synthetic import SyntheticTarget
    from tests.conftest import SITES, free_port, start_router, stop_process
    from tests.integration.console_support import Feed, start_console, start_fusion

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    site = load_site(SITES / "demo.toml")
    router = start_router(port)
    fusion = start_fusion(SITES / "demo.toml", ep, tmp / "demo.sqlite", tmp / "demo-fusion.log")
    console, base = start_console(SITES / "demo.toml", ep, tmp / "demo-console.log")
    now = time.time_ns()
    targets = [SyntheticTarget(1, "quadrotor", np.array([60.0, 60.0, 60.0]), np.array([1.5, 0.5, 0.0]), now),
               SyntheticTarget(2, "helicopter", np.array([140.0, 40.0, 70.0]), np.array([-1.0, 1.0, 0.0]), now),
               SyntheticTarget(3, "bird", np.array([100.0, 100.0, 40.0]), np.array([0.5, -1.0, 0.0]), now)]
    feed = Feed(site, ep, targets).start()
    try:
        pages = [_open_page(browser, base) for _ in range(n_pages)]
        time.sleep(8.0)
        cpu0, w0 = _cpu_s(console.pid), time.monotonic()
        rss = [_rss_mb(console.pid)]
        while time.monotonic() - w0 < duration_s:
            time.sleep(min(5.0, duration_s))
            rss.append(_rss_mb(console.pid))
        cpu = (_cpu_s(console.pid) - cpu0) / (time.monotonic() - w0)
        drawn = pages[0].evaluate("() => Object.keys(window.__uavfuse.drawn).length")
    finally:
        feed.stop()
        for p in (console, fusion, router):
            stop_process(p)
    return {"pages": n_pages, "measured_s": duration_s, "tracks_on_map": drawn, "console_cpu_share": round(cpu, 3),
            "rss_mb": {"start": rss[0], "end": rss[-1], "max": max(rss)}, "load_1min": os.getloadavg()[0]}


def _latency_rows(x: dict, what: str) -> list[str]:
    """Alert published -> drawn and its three parts (console, WebSocket + browser, frame)."""
    lat = x["published_to_drawn_ms"]
    out = [(f"| alert published -> drawn p50 / p99 / max ms ({what}, {x['alerts_drawn']} alerts, load "
           f"{x['load_1min']:.1f}) | {lat['p50'] or float('nan'):.0f} / {lat['p99'] or float('nan'):.0f} / "
           f"{lat['max'] or float('nan'):.0f} | p99 <= 250 |")]
    for name, part in (("published_to_queued", "put -> queued for the pages (console: Zenoh, decode, state)"),
                       ("queued_to_page", "queued -> handled in the page (WebSocket, browser)"),
                       ("page_to_drawn", "handled -> drawn (the next frame)")):
        sp = (x.get("split_ms") or {}).get(name) or {}
        out.append(f"| of which {part}, p50 / p99 ms | {sp.get('p50') or float('nan'):.0f} / "
                   f"{sp.get('p99') or float('nan'):.0f} | - |")
    out.append(f"| the page's frame interval meanwhile p50 ms | "
               f"{(x.get('page_frame_interval_ms') or {}).get('p50') or float('nan'):.0f} | - |")
    return out


def write_markdown(r: dict) -> None:
    lines = ["## Operator console\n",
             ("Real router, fusion service and `uavfuse console`; headless Debian Chromium with the page open "
              f"(Playwright); measured in the page with the Performance API. `tests/benchmarks/console.py`, "
              f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, shared 2-core machine.\n"),
             "| figure | value | target |", "|---|---:|---:|"]
    if "latency" in r:
        x = r["latency"]
        nice = (f", the rooftops' publishers at nice {x['publishers_nice']}" if x.get("publishers_nice") else "")
        nice += ", their detections made before the run" if x.get("publishers_pregenerated") else ""
        lines += _latency_rows(x, f"{x['rooftops']} rooftops x {x['targets']} targets at 10 Hz{nice}")
        srv = x.get("published_to_queued_for_pages_ms") or {}
        lines.append(f"| of which published -> queued for the pages by the console, p50 / p99 (bucket bounds, ms) | "
                     f"<= {srv.get('p50_le')} / <= {srv.get('p99_le')} | - |")
        qw = x.get("queued_to_socket_ms") or {}
        lines.append(f"| of which queued -> handed to the page's socket (the console's loop), p50 / p99 (bucket bounds, "
                     f"ms) | <= {qw.get('p50_le')} / <= {qw.get('p99_le')} | - |")
        lines.append(f"| console CPU at that load (cores) | {x['console_cpu_share']:.2f} | - |")
        if x.get("cpu_shares"):
            sh = x["cpu_shares"]
            lines.append(f"| meanwhile fusion / the publishers (cores of 2) | {sh['fusion']:.2f} / "
                         f"{sh['publishers']:.2f} | - |")
        if x.get("publisher_late_ticks") is not None:
            lines.append(f"| publisher ticks more than 50 ms late (per publisher) | "
                         f"{', '.join(str(n) for n in x['publisher_late_ticks'])} | 0 |")
    if "latency_feed" in r:
        x = r["latency_feed"]
        lines += _latency_rows(x, f"fusion's output at {x['rooftops']} rooftops x {x['targets']} targets replayed "
                                  "(10 Hz track lists, 1 update alert per track per s; `--part latency-feed`)")
    if "frames" in r:
        x = r["frames"]
        lines.append(f"| page draw time per frame p50 / p95 ms ({x['tracks_drawn']} tracks, trails of "
                     f"{x['trail_points_per_track']} points, every frame redrawn) | {x['draw_ms']['p50']:.1f} / "
                     f"{x['draw_ms']['p95']:.1f} | p50 <= 16 |")
        lines.append(f"| frame interval p50 / p95 ms (requestAnimationFrame; load {x['load_1min']:.1f}) | "
                     f"{x['frame_interval_ms']['p50']:.1f} / {x['frame_interval_ms']['p95']:.1f} | p50 <= 16 |")
        if x.get("idle_frame_interval_ms"):
            lines.append(f"| the same page with no tracks just before: frame interval p50 / p95 ms | "
                         f"{x['idle_frame_interval_ms']['p50']:.1f} / {x['idle_frame_interval_ms']['p95']:.1f} | - |")
    if "demo" in r:
        x = r["demo"]
        lines.append(f"| console CPU at the demo site ({x['tracks_on_map']} tracks, {x['pages']} pages, "
                     f"{x['measured_s']:.0f} s; load {x['load_1min']:.1f}) | {x['console_cpu_share']:.3f} | <= 0.1 |")
        lines.append(f"| console RSS start / end / max MB | {x['rss_mb']['start']:.0f} / {x['rss_mb']['end']:.0f} / "
                     f"{x['rss_mb']['max']:.0f} | bounded |")
    (RESULTS / "console.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    from playwright.sync_api import sync_playwright

    from tests.integration.console_support import launch_browser

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", action="append", choices=["latency", "latency-feed", "frames", "demo"], default=None)
    ap.add_argument("--duration", type=float, default=30.0, help="seconds measured per part")
    ap.add_argument("--rooftops", type=int, default=20)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--publishers", type=int, default=2)
    ap.add_argument("--live-publishers", action="store_true",
                    help="make the detections during the run (default: before it, so the run costs only the puts)")
    ap.add_argument("--publishers-nice", type=int, default=0,
                    help="niceness of the rooftop publishers (stand-ins for the rooftops' own machines)")
    ap.add_argument("--pages", type=int, default=5, help="pages connected in the demo part")
    a = ap.parse_args(argv)
    parts = a.part or ["latency", "frames", "demo"]
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / "console.json"
    r = json.loads(path.read_text()) if path.exists() else {}
    tmp = Path(tempfile.mkdtemp(prefix="uavfuse-console-bench-"))
    with sync_playwright() as pw:
        browser = launch_browser(pw)
        try:
            if "latency" in parts:
                r["latency"] = part_latency(browser, tmp, a.rooftops, a.targets, a.duration + 5.0, a.publishers,
                                            a.publishers_nice, not a.live_publishers)
            if "latency-feed" in parts:
                from tests.benchmarks._console_feed import part_latency_feed

                r["latency_feed"] = part_latency_feed(browser, tmp, a.rooftops, a.targets, a.duration, _open_page)
            if "frames" in parts:
                r["frames"] = part_frames(browser, tmp, 200, 20.0, min(a.duration, 15.0))
            if "demo" in parts:
                r["demo"] = part_demo(browser, tmp, a.duration, a.pages)
        finally:
            browser.close()
    path.write_text(json.dumps(r, indent=2) + "\n")
    write_markdown(r)
    print((RESULTS / "console.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
