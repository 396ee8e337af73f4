"""Capture -> alert latency through the real fusion service: normal, and with a sensor fallen silent.

A real ``uavfuse router`` and the real ``uavfuse fusion`` process (the demo site, alert
updates at 10 Hz so latency has samples) on loopback TCP; this process plays the site's
sensors (four cameras at 5 fps, two radars at 1.5 Hz, each with its liveliness token up the
whole run) over one synthetic quadrotor crossing the site, with detections from the shared
sensor models (:class:`services.evaluation.synthetic.DetectionSynth`). Each message is
stamped at capture and published after an emulated agent delay (camera 30 ms + an
exponential of mean 10 ms, radar 60 ms + exponential 15 ms: about the agents' own
capture -> detections medians in the end-to-end benchmark, on a quiet machine).

Phase ``normal`` (``--phase-s``): every sensor reports. Phase ``silent``: ``west-radar`` stops
sending while its token stays up (a hung agent: not offline, and stale only after
``stale_after_periods`` of its period); the time alignment must not wait the fixed late
allowance for it. Latency = the alert's arrival at a subscriber here - its capture stamp,
``new`` and ``update`` alerts, in each phase (the first 3 s of the run excluded: initiation).
Repeated ``--repeats`` times; the medians of the repeats' p99 are the headline.
Targets (issue 21): p99 <= 100 ms normal, <= 150 ms silent. Exit 1 when one is missed.

    python tests/benchmarks/fusion_latency.py [--repeats 3] [--phase-s 15]

Writes ``results/fusion_latency.json`` and ``results/fusion_latency.md``.
"""

from __future__ import annotations

import argparse
import heapq
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.config import BusSettings, load_site
from common.messages import Alert
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget

RESULTS = ROOT / "tests" / "benchmarks" / "results"
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
SILENT = "west-radar"
TARGET_NORMAL_MS, TARGET_SILENT_MS = 100.0, 150.0
DELAY_MS = {"camera": (30.0, 10.0), "radar": (60.0, 15.0)}  # agent delay: fixed + exponential mean
WARM_S = 3.0


def _uavfuse(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def _site_file(tmp: Path) -> Path:
    p = tmp / "demo-10hz.toml"
    p.write_text((ROOT / "deploy" / "sites" / "demo.toml").read_text() + "\n[fusion.alerts]\nupdate_rate_hz = 10.0\n")
    return p


def _wait(pred, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.1)
    return False


def play_once(endpoint: str, site_path: Path, phase_s: float, seed: int, fusion_root: Path = ROOT) -> dict:
    """One run: a fresh fusion process (code from ``fusion_root``), ``phase_s`` normal then
    ``phase_s`` with SILENT quiet."""
    site = load_site(site_path)
    name = site.site.name
    tmp = site_path.parent
    fusion = subprocess.Popen(_uavfuse("fusion", "--site", str(site_path), "--connect", endpoint, "--history-db",
                                       str(tmp / f"history-{seed}.sqlite"), "--log-level", "warning"),
                              cwd=fusion_root, env={**ENV, "PYTHONPATH": str(fusion_root)}, stdout=subprocess.DEVNULL,
                              stderr=(tmp / f"fusion-{seed}.log").open("w"))
    rng = np.random.default_rng(seed)
    synth = DetectionSynth(site, rng, camera_score=0.9, radar_score=0.8)
    lat: dict[str, list[float]] = {"normal": [], "silent": [], "silent_first_2s": []}
    own: dict[str, list[float]] = {k: [] for k in lat}  # capture -> fusion's publish
    try:
        with Bus(BusSettings(connect=[endpoint])) as bus:
            inbox = bus.subscribe(keys.fusion(name, "alerts"))
            if not _wait(lambda: bus.alive(keys.fusion(name, "service"), 0.5), 60):
                raise RuntimeError("the fusion service did not come up")
            sensors = [(c.id, c.rooftop, "camera", 1.0 / c.fps) for c in site.cameras]
            sensors += [(r.id, r.rooftop, "radar", 1.0 / r.dwell_rate_hz) for r in site.radars]
            for sid, roof, kind, _ in sensors:
                bus.declare_presence(keys.presence(name, roof, kind, sid))
            time.sleep(0.5)
            t0 = time.time_ns()
            target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([2.0, 0.5, 0.0]), t0)
            silent_from = t0 + int((WARM_S + phase_s) * 1e9)
            end = silent_from + int(phase_s * 1e9)
            due = {sid: t0 for sid, *_ in sensors}
            sends: list[tuple[int, str, bytes]] = []
            while True:
                now = time.time_ns()
                if now >= end + 500_000_000:
                    break
                for sid, roof, kind, period_s in sensors:
                    if now >= due[sid] and due[sid] < end:
                        stamp = due[sid]
                        due[sid] += int(period_s * 1e9)
                        if sid == SILENT and stamp >= silent_from:
                            continue
                        msg = synth.camera(sid, stamp, [target]) if kind == "camera" else synth.radar(sid, stamp, [target])
                        fixed, mean = DELAY_MS[kind]
                        send_at = stamp + int((fixed + rng.exponential(mean)) * 1e6)
                        heapq.heappush(sends, (send_at, keys.detections(name, roof, kind, sid), encode(msg)))
                while sends and sends[0][0] <= now:
                    _, key, payload = heapq.heappop(sends)
                    bus.put(key, payload)
                for r in inbox.drain():
                    a = decode(r.payload, Alert)
                    if a.event in ("new", "update") and a.stamp_ns >= t0 + WARM_S * 1e9:
                        ph = "silent" if a.stamp_ns >= silent_from else "normal"
                        lat[ph].append((r.arrival_ns - a.stamp_ns) / 1e6)
                        own[ph].append((a.published_ns - a.stamp_ns) / 1e6)
                        if ph == "silent" and a.stamp_ns < silent_from + 2_000_000_000:  # before it is stale
                            lat["silent_first_2s"].append(lat[ph][-1])
                            own["silent_first_2s"].append(own[ph][-1])
                time.sleep(0.002)
            replies = bus.query(keys.fusion(name, "status"), timeout_s=3.0)
            st = json.loads(replies[0].payload) if replies else {}
    finally:
        fusion.terminate()
        try:
            fusion.wait(10)
        except subprocess.TimeoutExpired:
            fusion.kill()
    out = {"seed": seed, "status_closed_early": st.get("closed_early"), "status_late": st.get("late"),
           "arrival_delay_p99_s": st.get("arrival_delay_p99_s"), "sensors_stale": st.get("sensors_stale")}
    for ph, v in lat.items():
        a = np.asarray(v, float)
        out[ph] = {"n": int(a.size), "p50_ms": float(np.median(a)) if a.size else None,
                   "p99_ms": float(np.percentile(a, 99)) if a.size else None,
                   "max_ms": float(a.max()) if a.size else None,
                   "publish_p50_ms": float(np.median(own[ph])) if a.size else None}
    return out


def write_markdown(res: dict) -> str:
    rows = res["runs"]
    lines = ["## Fusion capture -> alert latency, normal and with a sensor fallen silent", "",
             (f"`tests/benchmarks/fusion_latency.py`, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; 1-min "
              f"load average {res['load_before']:.1f} before, {res['load_after']:.1f} after, on this shared 2-core "
              f"machine. {__doc__.split(chr(10) + chr(10))[1]}".replace("\n", " ")), "",
             ("| run | normal n | normal p50 / p99 ms | silent n | silent p50 / p99 ms | first 2 s silent n | "
              "p50 / p99 ms | windows closed early for the silent radar | its learned delay p99 s |"),
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for i, r in enumerate(rows):
        n, s, f = r["normal"], r["silent"], r["silent_first_2s"]
        lines.append(f"| {i + 1} | {n['n']} | {n['p50_ms']:.0f} / {n['p99_ms']:.0f} | {s['n']} | "
                     f"{s['p50_ms']:.0f} / {s['p99_ms']:.0f} | {f['n']} | {f['p50_ms']:.0f} / {f['p99_ms']:.0f} | "
                     f"{(r['status_closed_early'] or {}).get(SILENT, 0)} | "
                     f"{(r['arrival_delay_p99_s'] or {}).get(SILENT)} |")
    v = res["verdict"]
    lines += ["", (f"**Median of the runs' p99: normal {v['normal_p99_ms']:.0f} ms (target <= {TARGET_NORMAL_MS:g}), "
                   f"silent {v['silent_p99_ms']:.0f} ms (target <= {TARGET_SILENT_MS:g}): "
                   + ("met in every run" if not v["missed"] else "NOT met: " + "; ".join(v["missed"])) + ".**"),
              "", ("The agents' delays here are emulated (see above), so these figures are fusion's own share of "
                   "capture -> alert plus the transport; the real agents' tails (end-to-end benchmark) add to them.")]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--phase-s", type=float, default=15.0)
    a = ap.parse_args(argv)
    from services.sim.deployment import free_port
    from tests.conftest import wait_port

    tmp = Path(tempfile.mkdtemp(prefix="uavfuse-fusion-latency-"))
    site_path = _site_file(tmp)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    load_before = os.getloadavg()[0]
    router = subprocess.Popen(_uavfuse("router", "--listen", endpoint, "--log-level", "warning"), cwd=ROOT, env=ENV,
                              stdout=subprocess.DEVNULL, stderr=(tmp / "router.log").open("w"))
    try:
        wait_port(port, timeout_s=15.0)
        runs = []
        for i in range(a.repeats):
            runs.append(play_once(endpoint, site_path, a.phase_s, seed=100 + i))
            print(json.dumps(runs[-1]), flush=True)
    finally:
        router.terminate()
        router.wait(10)
    missed = [f"run {i + 1} {ph} p99 {r[ph]['p99_ms']:.0f} ms" for i, r in enumerate(runs)
              for ph, lim in (("normal", TARGET_NORMAL_MS), ("silent", TARGET_SILENT_MS))
              if r[ph]["p99_ms"] is None or r[ph]["p99_ms"] > lim]
    verdict = {"normal_p99_ms": statistics.median(r["normal"]["p99_ms"] or float("nan") for r in runs),
               "silent_p99_ms": statistics.median(r["silent"]["p99_ms"] or float("nan") for r in runs),
               "missed": missed}
    res = {"runs": runs, "verdict": verdict, "load_before": load_before, "load_after": os.getloadavg()[0],
           "phase_s": a.phase_s, "logs": str(tmp)}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "fusion_latency.json").write_text(json.dumps(res, indent=2))
    md = write_markdown(res)
    (RESULTS / "fusion_latency.md").write_text(md)
    print(md)
    if missed:
        print("FUSION LATENCY TARGET MISSED: " + "; ".join(missed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
