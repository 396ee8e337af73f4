"""Zone evaluation benchmark: what zones add to a fusion step at 20 rooftops x 10 targets x 10 zones.

The fusion benchmark's ring site and windows (``tests/benchmarks/fusion.py``: one camera and
one radar per rooftop at 10 Hz, targets at 40-80 m within 60 m of the centre) with ten
zones over the centre (octagons and hexagons of 30-90 m radius, two rules each, most
targets inside several of them, so events and re-notifications happen), against the same
site without zones. Runs alternate (no zones, zones, ...) in one process, ``REPEATS`` each,
on the same pre-generated windows, after the track-initiation windows. Reported: per
fusion step, p99 and median of the thread's CPU time and wall time, with and without
zones, and the zone part alone (``ZoneMonitor.evaluate`` + the zone alerts and
re-notifications), timed inside the step. Writes ``results/zones.json`` and
``results/zones.md``.

The zone-event figures against the simulator's truth (``uavfuse eval zones``: the four city
scenarios replayed ``--eval-runs`` times each, and the recorded ``make demo`` run when
``reports/demo-run`` holds one) are run here too (or read from ``--eval-json``, the JSON
``uavfuse eval zones --json`` printed) and go into the same fragment.

Run: ``.venv/bin/python tests/benchmarks/zones.py [--quick] [--eval-runs N | --eval-json F]``.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import validate_site  # noqa: E402
from services.fusion.engine import build_engine  # noqa: E402
from tests.benchmarks.fusion import ring_site, scenario  # noqa: E402

RESULTS = ROOT / "tests" / "benchmarks" / "results"
REPEATS = 3
WARM = 20


def ten_zones() -> list[dict]:
    zones = []
    for i in range(10):  # a ring of 9 zones of 25-43 m radius around a central one: targets in 1-3 zones
        r = 25.0 + 2.0 * i
        k = 8 if i % 2 == 0 else 6
        c = (0.0, 0.0) if i == 0 else (45.0 * math.sin(2 * math.pi * i / 9), 45.0 * math.cos(2 * math.pi * i / 9))
        poly = [[c[0] + r * math.sin(2 * math.pi * j / k), c[1] + r * math.cos(2 * math.pi * j / k)] for j in range(k)]
        zones.append({"name": f"z{i}", "polygon_enu_m": poly, "floor_m": 0.0, "ceiling_m": 60.0 + 3.0 * i,
                      "heights_above": "origin", "approach_m": 30.0,
                      "rules": [{"name": "enter", "classes": ["quadrotor", "helicopter", "bird"], "min_confidence": 0.3,
                                 "severity": "warning"},
                                {"name": "loiter", "classes": ["quadrotor", "helicopter"], "min_confidence": 0.3,
                                 "min_inside_s": 2.0, "severity": "critical", "renotify_s": 5.0}]})
    return zones


def run(site, windows, timed_zones: bool) -> dict:
    eng = build_engine(site)
    zone_s = [0.0]
    if timed_zones:
        mon_eval, zone_alerts = eng.zones.evaluate, eng._zone_alerts

        def t_eval(*a):
            t = time.thread_time()
            try:
                return mon_eval(*a)
            finally:
                zone_s[0] += time.thread_time() - t

        def t_alerts(*a):
            t = time.thread_time()
            try:
                return zone_alerts(*a)
            finally:
                zone_s[0] += time.thread_time() - t

        eng.zones.evaluate, eng._zone_alerts = t_eval, t_alerts
    wall, cpu, zone, alerts = [], [], [], {}
    for t, msgs in windows:
        zone_s[0] = 0.0
        a, c = time.perf_counter(), time.thread_time()
        for m in msgs:
            (eng.admit_camera if m.kind == "camera_detections" else eng.admit_radar)(m, t + 10_000_000)
        out = eng.step(t + 20_000_000)
        wall.append(time.perf_counter() - a)
        cpu.append(time.thread_time() - c)
        zone.append(zone_s[0])
        for al in out.alerts:
            alerts[al.event] = alerts.get(al.event, 0) + 1
    return {"wall": wall, "cpu": cpu, "zone": zone, "alerts": alerts}


def stats(runs: list[dict], key: str) -> dict:
    per = [np.asarray(r[key][WARM:], float) * 1e3 for r in runs]
    p99 = [float(np.percentile(x, 99)) for x in per]
    med = [float(np.median(x)) for x in per]
    return {"p99_ms": float(np.median(p99)), "median_ms": float(np.median(med)), "p99_ms_runs": p99}


def eval_section(args) -> list[str]:
    """The zone events against the truth: the synthetic replays and the recorded demo run."""
    import subprocess

    if args.eval_json:
        ev = json.loads(Path(args.eval_json).read_text())
    else:
        out = subprocess.run([sys.executable, "-m", "services.cli", "eval", "zones", "--runs", str(args.eval_runs),
                              "--seed", "100", "--json"], cwd=ROOT, capture_output=True, text=True, check=True)
        ev = json.loads(out.stdout)
    rec = None
    if (ROOT / "reports" / "demo-run" / "recorded.jsonl").is_file():
        out = subprocess.run([sys.executable, "-m", "services.cli", "eval", "zones", "--recorded",
                              str(ROOT / "reports" / "demo-run"), "--json"], cwd=ROOT, capture_output=True, text=True)
        rec = json.loads(out.stdout)["total"] if out.returncode == 0 else None
    (RESULTS / "zones_eval.json").write_text(json.dumps({"synthetic": ev, "recorded_demo": rec}, indent=1))
    t = ev["total"]
    lines = ["", "### Zone events against the simulator's truth", "",
             (f"`uavfuse eval zones`: the four city scenarios (demo site: stadium in ENU, hospital in WGS84, the "
              f"police helicopter allow-listed) replayed {t['runs'] // max(len(ev['scenarios']), 1)} times each "
              f"through the fusion engine with detections from the site's sensor models (pixel and radar noise, "
              f"each sensor missing each target 15 % of frames, class scores 0.75 camera / 0.7 radar: no "
              f"misclassification, no clutter), {t['simulated_h']} h of simulated time. Entries: true visits of a "
              f"class a zone's rule names that begin with a crossing; found = a zone_enter for that zone within "
              f"15 m of the target, -2 .. +5 s. False zone alert: a warning/critical zone_enter, zone_dwell or "
              f"escalate that no true, non-allow-listed visit of an alerting class explains."), "",
             "| run | entries found | median delay s (p90) | false zone alerts (per h) | initial visits found | "
             "allow-listed entries as info |", "|---|---:|---:|---:|---:|---:|"]

    def row(name, x):
        return (f"| {name} | {x['entries_found']}/{x['entries']} ({x['entry_recall']}) | {x['delay_median_s']} "
                f"({x['delay_p90_s']}) | {x['false_alerts']} ({x['false_alerts_per_h']}) | "
                f"{x['initial_found']}/{x['initial_visits']} | {x['allowed_entries_info']}/{x['allowed_entries']} |")

    lines += [row(f"{k} x{v['runs']}", v) for k, v in ev["scenarios"].items()]
    lines.append(row("**all synthetic**", t))
    if rec:
        lines.append(row("recorded make demo run (rendered frames, detector, radar DSP), replayed", rec))
    lines += ["", (f"Targets: entries >= 98 % found ({t['entry_recall']}), median delay <= 1 s "
                   f"({t['delay_median_s']} s), <= 1 false zone alert per hour ({t['false_alerts_per_h']}). "
                   "A negative delay is an entry event before the true crossing (the track's estimate "
                   "crossed first).")]
    if ev.get("false_alerts"):
        lines.append("False alerts: " + "; ".join(f"{f['scenario']} {f['event']} {f['zone']} {f['label']} "
                                                 f"{f['severity']} at {f['t_s']} s" for f in ev["false_alerts"][:10]))
    if ev.get("missed"):
        lines.append("Missed entries: " + "; ".join(f"{m['scenario']} target {m['target_id']} {m['cls']} "
                                                   f"{m['zone']} at {m['enter_s']} s" for m in ev["missed"][:10]))
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--eval-runs", type=int, default=25, help="replays per city scenario for the zone figures")
    ap.add_argument("--eval-json", default=None, help="use this 'uavfuse eval zones --json' output instead")
    args = ap.parse_args(argv)
    n_windows = 80 if args.quick else 200
    base_site, _synth, _targets, windows = scenario(20, 10, n_windows)
    zoned = validate_site({**ring_site(20), "zones": ten_zones()})
    gc.collect()
    gc.freeze()
    off, on = [], []
    for _ in range(REPEATS):
        off.append(run(base_site, windows, False))
        on.append(run(zoned, windows, True))
    gc.unfreeze()
    res = {"rooftops": 20, "targets": 10, "zones": 10, "windows": n_windows, "warm": WARM, "repeats": REPEATS,
           "load_average_1min": os.getloadavg()[0],
           "without_zones": {"cpu": stats(off, "cpu"), "wall": stats(off, "wall")},
           "with_zones": {"cpu": stats(on, "cpu"), "wall": stats(on, "wall"), "zone_part_cpu": stats(on, "zone")},
           "alerts_with_zones": on[0]["alerts"], "alerts_without_zones": off[0]["alerts"]}
    res["added_cpu_p99_ms"] = res["with_zones"]["cpu"]["p99_ms"] - res["without_zones"]["cpu"]["p99_ms"]
    # paired, per run with zones: the step p99 less the p99 of the same steps without their zone part
    paired = [float(np.percentile(np.asarray(r["cpu"][WARM:]) * 1e3, 99)
                    - np.percentile((np.asarray(r["cpu"][WARM:]) - np.asarray(r["zone"][WARM:])) * 1e3, 99))
              for r in on]
    res["added_cpu_p99_paired_ms"] = {"median": float(np.median(paired)), "runs": paired}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "zones.json").write_text(json.dumps(res, indent=2))
    w, wo, zp = res["with_zones"], res["without_zones"], res["with_zones"]["zone_part_cpu"]
    spread = wo["cpu"]["p99_ms_runs"]
    md = ["## Zone evaluation", "",
          (f"20 rooftops x 10 targets (the fusion benchmark's ring, {n_windows} windows of 0.1 s, first {WARM} "
           f"excluded) x 10 zones (a central octagon and a ring of nine of 25-43 m radius, 2 rules each, critical "
           f"after 2 s re-notified every 5 s; each target in 1-3 zones; events over the run: "
           f"{json.dumps(res['alerts_with_zones'])}). Runs alternate without and with zones, {REPEATS} each, "
           f"same windows, one process; figures are the median over runs of each run's p99 (CPU time of the "
           f"thread; wall on this shared machine, load {res['load_average_1min']:.1f})."), "",
          "| | step CPU p99 ms | step CPU median ms | step wall p99 ms |", "|---|---:|---:|---:|",
          f"| without zones | {wo['cpu']['p99_ms']:.2f} | {wo['cpu']['median_ms']:.2f} | {wo['wall']['p99_ms']:.2f} |",
          f"| with 10 zones | {w['cpu']['p99_ms']:.2f} | {w['cpu']['median_ms']:.2f} | {w['wall']['p99_ms']:.2f} |",
          f"| zone part alone (evaluate + zone alerts) | {zp['p99_ms']:.3f} | {zp['median_ms']:.3f} | - |", "",
          (f"Added to a step: the zone part's own p99 is {zp['p99_ms']:.3f} ms CPU (target <= 1 ms; runs "
           f"{', '.join(f'{x:.3f}' for x in zp['p99_ms_runs'])}); paired on the same steps, the step p99 less the "
           f"p99 of those steps without their zone part is {res['added_cpu_p99_paired_ms']['median']:+.3f} ms (runs "
           f"{', '.join(f'{x:+.3f}' for x in res['added_cpu_p99_paired_ms']['runs'])}); the difference of the step "
           f"p99s between runs with and without zones is {res['added_cpu_p99_ms']:+.2f} ms CPU, the p99 without zones "
           f"spanning {min(spread):.2f}-{max(spread):.2f} ms over its runs.")]
    md += eval_section(args)
    (RESULTS / "zones.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
