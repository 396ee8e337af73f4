"""Console benchmark, latency with fusion's output replayed: the console path at 20 x 10's output rate.

This shared machine cannot run the 20-rooftop fusion service beside a browser (its publishers
fall behind and fusion refuses their messages as late), so this part publishes what that fusion
service would on its keys: every 0.1 s a :class:`TrackList` of T confirmed tracks and, per
track, one ``update`` :class:`Alert` a second (spread over the ticks; each alert lists the
sensors of N rooftops, a camera and a radar each, as fusion's would), ``published_ns`` taken
just before the put. The console and the page are the real ones; fusion is not in the loop,
so the figure is the console's and the browser's share of alert published -> drawn.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

__all__ = ["part_latency_feed"]


def _tracks(n: int, t_ns: int):
    from common.messages import FusedTrack, TrackList

    out = []
    for i in range(n):
        a = 0.05 * t_ns * 1e-9 + i
        out.append(FusedTrack(track_id=i + 1, stamp_ns=t_ns, p_enu_m=[100 + 50 * math.sin(a), 70 + 50 * math.cos(a), 60.0],
                              cov_enu_m2=[4.0, 0.5, 0.0, 0.5, 4.0, 0.0, 0.0, 0.0, 2.0],
                              v_enu_mps=[2.5 * math.cos(a), -2.5 * math.sin(a), 0.0], label="quadrotor",
                              class_scores={"quadrotor": 0.9}, rule="max", sensors=["r0-cam", "r0-radar"],
                              state="confirmed", belief={"quadrotor": 0.9}))
    return TrackList(site="demo", stamp_ns=t_ns, tracks=out)


def _alert(aid: int, tr, n_roofs: int, event: str):
    from common.messages import Alert

    return Alert(site="demo", alert_id=aid, track_id=tr.track_id, event=event, stamp_ns=tr.stamp_ns,
                 published_ns=time.time_ns(), p_enu_m=tr.p_enu_m, v_enu_mps=tr.v_enu_mps, cov_enu_m2=tr.cov_enu_m2,
                 label="quadrotor", confidence=0.9, class_scores={"quadrotor": 0.9}, rule="max",
                 sensors=[f"r{k}-{s}" for k in range(n_roofs) for s in ("cam", "radar")], belief={"quadrotor": 0.9})


def part_latency_feed(browser, tmp: Path, n_roofs: int, n_targets: int, duration_s: float, open_page) -> dict:
    from common import keys
    from common.bus import Bus
    from common.codec import encode
    from common.config import BusSettings
    from tests.benchmarks.console import console_alone
    from tests.conftest import stop_process

    ep, router, console, base = console_alone(tmp, "feed-console.log")
    try:
        page = open_page(browser, base)
        with Bus(BusSettings(connect=[ep])) as bus:
            k_tracks, k_alerts = keys.fusion("demo", "tracks"), keys.fusion("demo", "alerts")
            aid, tick, nxt, t0 = 1, 0, time.monotonic(), time.monotonic()
            measuring = False
            while time.monotonic() - t0 < duration_s + 3.0:
                tl = _tracks(n_targets, time.time_ns())
                bus.put(k_tracks, encode(tl), fanout=True)
                for tr in tl.tracks:
                    if tick == 0 or tr.track_id % 10 == tick % 10:
                        bus.put(k_alerts, encode(_alert(aid, tr, n_roofs, "new" if tick == 0 else "update")))
                        aid += 1
                if not measuring and time.monotonic() - t0 >= 3.0:  # the page has its snapshot and tracks
                    page.evaluate("() => window.__uavfuse.perf.reset()")
                    measuring = True
                tick += 1
                nxt += 0.1
                time.sleep(max(0.0, nxt - time.monotonic()))
            time.sleep(0.5)
            perf = {k: page.evaluate(f"() => window.__uavfuse.perf.{k}.slice()") for k in (
                "alertLatencyMs", "queuedLatencyMs", "queuedToPageMs", "pageToDrawnMs", "frameMs")}
    finally:
        stop_process(console)
        stop_process(router)
    import numpy as np

    def q(xs, p):
        return float(np.percentile(xs, p)) if len(xs) else None

    return {"rooftops": n_roofs, "targets": n_targets, "measured_s": duration_s, "alerts_drawn": len(perf["alertLatencyMs"]),
            "published_to_drawn_ms": {"p50": q(perf["alertLatencyMs"], 50), "p99": q(perf["alertLatencyMs"], 99),
                                      "max": max(perf["alertLatencyMs"]) if perf["alertLatencyMs"] else None},
            "split_ms": {name: {"p50": q(perf[k], 50), "p99": q(perf[k], 99)} for name, k in (
                ("published_to_queued", "queuedLatencyMs"), ("queued_to_page", "queuedToPageMs"),
                ("page_to_drawn", "pageToDrawnMs"))},
            "page_frame_interval_ms": {"p50": q(perf["frameMs"], 50)}, "load_1min": os.getloadavg()[0]}
