"""Load test (issue 8): N rooftops x T targets at 10 Hz through a real router for D seconds.

Separate processes on loopback TCP: the router (``uavfuse router``), the real fusion
service (``uavfuse fusion``), and P publisher processes, each playing N/P rooftops (one
camera + one radar per rooftop, both at 10 Hz, detections from the shared sensor models via
:mod:`services.evaluation.synthetic`, the ring site of ``tests/benchmarks/fusion.py``). This
process subscribes to the alerts and samples the fusion process's RSS once a second.

Reported: messages sent vs received by fusion (reliable BLOCK delivery: nothing may be
missing), inbox drops, rejections and late messages; alerts received live vs in the
history (none may be lost); capture -> alert latency p50/p99 at the subscriber; the fusion
service's CPU share; RSS after warm-up and at the end (growth must stay under 10 %).
The per-step fusion time is the engine benchmark's (``tests/benchmarks/fusion.py``); the service
does not expose it.

Run: ``.venv/bin/python tests/benchmarks/load.py [--rooftops 20] [--targets 10] [--duration 60]
[--publishers 4]``. Writes ``results/load.json`` and ``results/load.md``.
"""

from __future__ import annotations

import argparse
import json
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
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
TICK_NS = 100_000_000


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def write_site(path: Path, n_rooftops: int, endpoint: str, db: Path) -> None:
    from tests.benchmarks.fusion import ring_site

    site = ring_site(n_rooftops)
    site["bus"] = {"connect": [endpoint]}
    site["fusion"]["history_db"] = str(db)
    path.write_text("\n".join(f"{k} = {_toml_value(v)}" for k, v in site.items()) + "\n")


# -- publisher (child process) ------------------------------------------------------------

def publish(site_path: str, rooftops: list[str], n_targets: int, t_start_ns: int, t_end_ns: int, seed: int,
            pregen: bool = False) -> int:
    """Publish the rooftops' detections each tick from ``t_start_ns`` to ``t_end_ns`` (wall clock).

    ``pregen``: every tick's messages are made and encoded before "ready", so that the run itself
    costs only the puts (the publishers stand in for the rooftops' own machines).
    """
    import numpy as np

    from common import keys
    from common.bus import Bus, stop_event_on_signals
    from common.codec import encode
    from common.config import load_site
    from services.evaluation.synthetic import DetectionSynth
    from tests.benchmarks.fusion import make_targets

    site = load_site(site_path)
    rng = np.random.default_rng(seed)
    targets = make_targets(n_targets, np.random.default_rng(1))  # the same targets in every publisher
    for tg in targets:  # slowed to 0.75-2 m/s so that all of them stay over the ring for a whole minute
        tg.t0_ns = t_start_ns
        tg.v_enu_mps = np.asarray(tg.v_enu_mps) / 4.0
    synth = DetectionSynth(site, rng)
    mine = [(c.rooftop, "camera", c.id) for c in site.cameras if c.rooftop in rooftops]
    mine += [(r.rooftop, "radar", r.id) for r in site.radars if r.rooftop in rooftops]
    stop = stop_event_on_signals()
    sent = {s: 0 for _, _, s in mine}
    late_ticks = 0
    def tick(t: int) -> list[tuple[str, str, bytes]]:
        return [(sid, keys.detections(site.site.name, roof, kind, sid),
                 encode((synth.camera if kind == "camera" else synth.radar)(sid, t, targets))) for roof, kind, sid in mine]

    made = {t: tick(t) for t in range(t_start_ns, t_end_ns, TICK_NS)} if pregen else None
    with Bus(site.bus) as bus:
        for roof, kind, sid in mine:
            bus.declare_presence(keys.presence(site.site.name, roof, kind, sid))
            bus.publisher(keys.detections(site.site.name, roof, kind, sid))
        print("ready", flush=True)
        t = t_start_ns
        while t < t_end_ns and not stop.is_set():
            delay_s = (t - time.time_ns()) / 1e9
            if delay_s > 0:
                stop.wait(delay_s)
            elif delay_s < -0.05:
                late_ticks += 1
            for sid, key, payload in (made.pop(t) if made is not None else tick(t)):
                bus.put(key, payload)
                sent[sid] += 1
            t += TICK_NS
    print(json.dumps({"sent": sent, "late_ticks": late_ticks}), flush=True)
    return 0


# -- the run --------------------------------------------------------------------------------

def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _cpu_s(pid: int) -> float:
    parts = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")


def run(n_rooftops: int, n_targets: int, duration_s: float, n_pub: int, warmup_s: float) -> dict:
    import msgpack
    import numpy as np

    from common import keys
    from common.bus import Bus
    from common.codec import decode
    from common.config import BusSettings
    from common.messages import Alert
    from tests.conftest import free_port, start_router, stop_process, uavfuse_cmd

    tmp = Path(tempfile.mkdtemp(prefix="uavfuse-load-"))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    site_path = tmp / "site.toml"
    write_site(site_path, n_rooftops, endpoint, tmp / "history.sqlite")
    router = start_router(port)
    fusion = subprocess.Popen(uavfuse_cmd("fusion", "--site", str(site_path)), cwd=ROOT, env=ENV,
                              stdout=(tmp / "fusion.log").open("w"), stderr=subprocess.STDOUT)
    pubs: list[subprocess.Popen] = []
    try:
        with Bus(BusSettings(connect=[endpoint])) as bus:
            inbox = bus.subscribe(keys.fusion("bench", "alerts"))
            deadline = time.monotonic() + 60
            while not bus.alive(keys.fusion("bench", "service"), 0.5):
                if time.monotonic() > deadline or fusion.poll() is not None:
                    raise RuntimeError("fusion did not come up: " + (tmp / "fusion.log").read_text()[-2000:])
            roofs = [f"r{i}" for i in range(n_rooftops)]
            t_start = (time.time_ns() // TICK_NS + 40) * TICK_NS  # 4 s for the publishers to start
            t_end = t_start + int(duration_s * 1e9)
            for k in range(n_pub):
                p = subprocess.Popen([sys.executable, __file__, "publish", str(site_path), ",".join(roofs[k::n_pub]),
                                      str(n_targets), str(t_start), str(t_end), str(k + 10)],
                                     cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)
                pubs.append(p)
            for p in pubs:
                assert p.stdout.readline().strip() == "ready"
            rss, alerts = [], []
            cpu0, wall0 = _cpu_s(fusion.pid), time.monotonic()
            next_sample = time.monotonic()
            while time.time_ns() < t_end + 2 * 10**9:
                r = inbox.get(0.05)
                if r is not None:
                    alerts.append((decode(r.payload, Alert), r.arrival_ns))
                if time.monotonic() >= next_sample:
                    rss.append(((time.time_ns() - t_start) / 1e9, _rss_mb(fusion.pid)))
                    next_sample += 1.0
            cpu_share = (_cpu_s(fusion.pid) - cpu0) / (time.monotonic() - wall0)
            sent: dict[str, int] = {}
            late_ticks = 0
            for p in pubs:
                out, _ = p.communicate(timeout=30)
                rep = json.loads(out.strip().splitlines()[-1])
                sent.update(rep["sent"])
                late_ticks += rep["late_ticks"]
            t_quiet = time.monotonic() + 4.0  # lose_after_s (2 s) later the tracks end with 'lost' alerts
            while time.monotonic() < t_quiet:
                r = inbox.get(0.05)
                if r is not None:
                    alerts.append((decode(r.payload, Alert), r.arrival_ns))
            st = json.loads(bus.query(keys.fusion("bench", "status"), timeout_s=5)[0].payload)
            hist = bus.query(keys.fusion("bench", "history") + "?limit=1000000", timeout_s=10)
            stored = [decode(x, Alert) for x in msgpack.unpackb(hist[0].payload, raw=False)] if hist else []
    finally:
        for p in pubs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in pubs:
            stop_process(p)
        stop_process(fusion)
        stop_process(router)
    lat_ms = np.array([(arr - a.stamp_ns) / 1e6 for a, arr in alerts if a.stamp_ns >= t_start])
    live_ids = {a.alert_id for a, _ in alerts}
    stored_ids = {a.alert_id for a in stored}
    missing = sorted(stored_ids - live_ids)
    by_id = {a.alert_id: a for a in stored}
    warm = [m for t, m in rss if t >= warmup_s and m is not None]
    total_sent = sum(sent.values())
    return {
        "rooftops": n_rooftops, "targets": n_targets, "duration_s": duration_s, "publisher_processes": n_pub,
        "rate_hz": 10.0, "messages_sent": total_sent, "messages_received_by_fusion": st["counters"].get("messages", 0),
        "messages_accepted": st["counters"].get("accepted", 0), "detections_received": st["counters"].get("detections"),
        "detections_per_s": st["counters"].get("detections", 0) / duration_s,
        "inbox_dropped": st["inbox_dropped"], "rejected": st["rejected"], "late": sum(st["late"].values()),
        "publisher_late_ticks": late_ticks,
        "alerts_live": len(live_ids), "alerts_in_history": len(stored_ids),
        "alerts_lost_for_live_subscriber": len(missing),
        "missing_alerts": [(i, by_id[i].event, by_id[i].published_ns) for i in missing[:20]],
        "subscriber_stopped_ns": time.time_ns(),
        "capture_to_alert_ms": {"p50": float(np.median(lat_ms)) if lat_ms.size else None,
                                "p99": float(np.percentile(lat_ms, 99)) if lat_ms.size else None,
                                "n": int(lat_ms.size)},
        "fusion_cpu_share": round(cpu_share, 3),
        "rss_mb": {"after_warmup": warm[0] if warm else None, "end": warm[-1] if warm else None,
                   "growth_pct": (100.0 * (warm[-1] - warm[0]) / warm[0]) if len(warm) > 1 else None,
                   "samples": rss},
        "tracks_end": st.get("tracks"), "load_1min": os.getloadavg()[0],
    }


def write_markdown(r: dict) -> None:
    lat = r["capture_to_alert_ms"]
    rss = r["rss_mb"]
    lines = [
        "## Load (reliability)\n",
        (f"{r['rooftops']} rooftops x {r['targets']} targets, one camera + one radar per rooftop at 10 Hz, "
         f"{r['duration_s']:.0f} s through a real router into the real fusion service "
         f"({r['publisher_processes']} publisher processes; 1-min load average at the end {r['load_1min']:.1f} "
         "on this shared 2-core machine). `tests/benchmarks/load.py`.\n"),
        "| figure | value |", "|---|---:|",
        f"| messages sent / received by fusion | {r['messages_sent']} / {r['messages_received_by_fusion']} |",
        f"| detections per second into fusion | {r['detections_per_s']:.0f} |",
        f"| inbox drops / rejected / late | {r['inbox_dropped']} / {sum(r['rejected'].values())} / {r['late']} |",
        f"| publisher ticks more than 50 ms late | {r['publisher_late_ticks']} |",
        (f"| alerts live / in history / lost for the live subscriber | {r['alerts_live']} / "
         f"{r['alerts_in_history']} / {r['alerts_lost_for_live_subscriber']} |"),
        (f"| capture -> alert p50 / p99 ms (n) | {lat['p50'] or float('nan'):.0f} / "
         f"{lat['p99'] or float('nan'):.0f} ({lat['n']}) |"),
        f"| fusion service CPU (cores) | {r['fusion_cpu_share']:.2f} |",
        (f"| fusion RSS after warm-up / end MB (growth) | {rss['after_warmup'] or 0:.0f} / {rss['end'] or 0:.0f} "
         f"({rss['growth_pct'] if rss['growth_pct'] is not None else float('nan'):.1f} %) |"),
        "",
    ]
    (RESULTS / "load.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooftops", type=int, default=20)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--publishers", type=int, default=4)
    ap.add_argument("--warmup", type=float, default=10.0)
    a = ap.parse_args(argv)
    r = run(a.rooftops, a.targets, a.duration, a.publishers, a.warmup)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "load.json").write_text(json.dumps(r, indent=2) + "\n")
    write_markdown(r)
    print((RESULTS / "load.md").read_text())
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "publish":
        a = sys.argv[2:]
        sys.exit(publish(a[0], a[1].split(","), int(a[2]), int(a[3]), int(a[4]), int(a[5]), "--pregen" in a[6:]))
    sys.exit(main())
