"""End to end (issue 7): the demo site at real time, and the fusion service's ingest rate.

Two figures, each beside its peer measured in the same run:

1. **Capture -> alert latency at real time.** ``uavfuse sim run deploy/scenarios/city-demo.toml
   --json`` as a child process: the router, every rooftop's camera and radar agents, the
   fusion service, the recorder and one playback per sensor, all separate processes over Zenoh
   on loopback TCP. From its summary: capture -> alert latency p50/p99 at a subscriber (the
   recorder; the evaluation's ``capture_to_arrival_ms``) and at publish, the capture ->
   detections latency of each agent kind (the peer: what the agents alone add), each process's
   CPU share of one core (the budget), and whether playback kept real time (ticks skipped,
   worst lag, playback wall time against the scenario's duration). Target p99 <= 150 ms.
2. **Fusion ingest rate vs raw zenoh-python.** A real ``uavfuse router``; a flood publisher
   process (:mod:`tests.benchmarks.e2e.probe`, driven by :mod:`tests.benchmarks.e2e.ladders`) putting valid ``CameraDetections`` /
   ``RadarDetections`` for the site's sensors, stamped at send time, at increasing rates; the
   subscriber is either the real ``uavfuse fusion`` process (its processing rate read from its
   own status queryable ``keys.fusion(site, "status")``: ``rates.messages_per_s``, which the
   service computes over >= 1 s intervals, and the ``messages``/``accepted`` counters) or a raw
   zenoh-python subscriber that only counts (same router, same publisher, same payloads). The
   two never run at the same time. Target (issue 21): fusion >= 60 % of raw in every repeat.

The machine is shared: the 1-minute load average is recorded before and after, and the
ingest ladder is repeated (``--repeats``) with medians quoted.

    python tests/benchmarks/end_to_end.py [--skip-demo] [--skip-ingest] [--repeats 2] [--step-s 3]

Writes ``tests/benchmarks/results/end_to_end.json`` and ``end_to_end.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "tests" / "benchmarks" / "results"
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
SCENARIO = ROOT / "deploy" / "scenarios" / "city-demo.toml"
RATES = (250, 1000, 2000, 4000, 8000, 16000, 32000, 48000, 0)  # messages/s offered; 0: as fast as the publisher can
INGEST_TARGET = 0.6  # fusion ingest / raw zenoh-python, in every repeat (issue 21)


# -- 1. the demo at real time ---------------------------------------------------------------

def _uavfuse(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def run_demo(scenario: Path, timeout_s: float, without: tuple[str, ...] = ()) -> dict:
    """``uavfuse sim run SCENARIO --json`` as a child; the figures from its summary."""
    run_dir = Path(tempfile.mkdtemp(prefix="uavfuse-e2e-demo-"))
    t = time.monotonic()
    extra = [x for kind in without for x in ("--without", kind)]
    proc = subprocess.run(_uavfuse("sim", "run", str(scenario), "--json", "--no-progress", "--run-dir", str(run_dir),
                                   *extra), check=False, cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=timeout_s)
    wall_s = time.monotonic() - t
    try:
        s = json.loads(proc.stdout[proc.stdout.index("{"):])
    except ValueError:
        return {"error": f"sim run exited {proc.returncode} without a summary", "stderr_tail": proc.stderr[-3000:],
                "run_dir": str(run_dir)}
    run = s["run"]
    ev = s.get("evaluation") if isinstance(s.get("evaluation"), dict) and "latency" in s.get("evaluation", {}) else None
    plays = {k: v for k, v in run["statuses"].items() if k.startswith("playback:")}
    from simulators.scenario import load_scenario

    duration_s = load_scenario(scenario).duration_s / run["speed"]
    lat = s["latency"]
    out = {
        "scenario": s["scenario"], "run_dir": run["run_dir"], "exit_code": proc.returncode, "crashed": run["crashed"],
        "not_started": run["not_started"], "wall_s": round(wall_s, 1), "startup_s": run["startup_s"],
        "play_wall_s": run["play_wall_s"], "scenario_duration_s": duration_s,
        "capture_to_alert_all_events_ms": {"p50": lat["alert"].get("p50_ms"), "p99": lat["alert"].get("p99_ms"),
                                           "n": lat["alert"].get("n")},
        "capture_to_camera_detections_ms": lat["camera_detections"], "capture_to_radar_detections_ms":
            lat["radar_detections"],
        "cpu_share_of_one_core": run["cpu_share_of_one_core"],
        "cpu_total_cores": round(sum(run["cpu_share_of_one_core"].values()), 3),
        "playback": {"late_skipped": sum(v.get("late_skipped", 0) for v in plays.values()),
                     "max_lag_s": max((v.get("max_lag_s", 0.0) for v in plays.values()), default=None),
                     "frames": sum(v.get("frames", 0) for v in plays.values()),
                     "dwells": sum(v.get("dwells", 0) for v in plays.values())},
        "messages_per_s": s.get("messages_per_s"),
        "agents": {k: _agent_counters(v) for k, v in run["statuses"].items() if not k.startswith("playback:")},
    }
    if ev is not None:
        arr, pub = ev["latency"]["capture_to_arrival_ms"], ev["latency"]["capture_to_publish_ms"]
        out["capture_to_alert_at_subscriber_ms"] = {k: arr.get(k) for k in ("p50", "p99", "n")}
        out["capture_to_alert_at_publish_ms"] = {k: pub.get(k) for k in ("p50", "p99", "n")}
        out["fused"] = {k: ev["fused"].get(k) for k in ("alerts", "alerts_matched", "fraction_correct",
                                                        "detection_rate", "localisation_p50_m", "identity_switches")}
    pl = out["playback"]
    out["kept_real_time"] = bool(pl["late_skipped"] == 0 and (pl["max_lag_s"] or 0.0) < 0.25 and duration_s is not None
                                 and run["play_wall_s"] <= duration_s + 2.0 and not run["crashed"])
    return out


def _agent_counters(st: dict) -> dict:
    """The counters of an agent's status that say whether it kept up (drops, lates, rejects)."""
    if not isinstance(st, dict):
        return {}
    out = {}
    flat = {**st, "frames_skipped": (st.get("source") or {}).get("skipped") if isinstance(st.get("source"), dict) else None}
    for k in ("dropped", "inbox_dropped", "late", "late_skipped", "rejected", "rejects", "frames_skipped"):
        v = flat.get(k)
        if isinstance(v, dict):
            v = sum(x for x in v.values() if isinstance(x, (int, float)))
        if isinstance(v, (int, float)):
            out[k] = v
    if isinstance(st.get("error"), str):
        out["error"] = st["error"]
    return out


def alert_latency_from_recording(run_dir: str) -> dict:
    """Capture -> arrival at the recorder per alert event, from the run's ``recorded.jsonl``, ms."""
    import numpy as np

    by_event: dict[str, list[float]] = {}
    path = Path(run_dir) / "recorded.jsonl"
    if not path.is_file():
        return {}
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("type") == "alert":
            by_event.setdefault(rec["msg"]["event"], []).append((rec["arrival_ns"] - rec["msg"]["stamp_ns"]) / 1e6)
    out = {}
    for ev, v in sorted(by_event.items()):
        a = np.asarray(v)
        out[ev] = {"p50": round(float(np.median(a)), 1), "p99": round(float(np.percentile(a, 99)), 1), "n": int(a.size)}
    live = np.asarray(by_event.get("new", []) + by_event.get("update", []))
    if live.size:
        out["new+update"] = {"p50": round(float(np.median(live)), 1), "p99": round(float(np.percentile(live, 99)), 1),
                             "n": int(live.size)}
    return out


# -- report ---------------------------------------------------------------------------------

def _f(x, fmt="{:.0f}") -> str:
    return "-" if x is None else fmt.format(x)


def _demo_md(d: dict) -> list[str]:
    if "error" in d:
        return ["### Demo site at real time", "", f"**Not measured: {d['error']}**", "", "```",
                d.get("stderr_tail", "")[-1500:], "```", ""]
    by_ev = d.get("alert_latency_by_event_ms", {})
    lat, lost = by_ev.get("new+update", {}), by_ev.get("lost", {})
    cam, rad = d["capture_to_camera_detections_ms"], d["capture_to_radar_detections_ms"]
    sub = d.get("capture_to_alert_at_subscriber_ms", {})
    pl = d["playback"]
    drops = {k: v for k, v in d["agents"].items() if any(isinstance(x, (int, float)) and x for x in v.values())}
    runs = d.get("runs", [])
    rows = [
        (f"**capture -> alert p50 / p99 ms, median of {len(runs)} runs**",
         f"**{_f(d.get('alert_p50_ms_median_of_runs'))} / {_f(d.get('alert_p99_ms_median_of_runs'))}**",
         "p99 <= 150; runs: " + ", ".join(f"{_f(h['p50'])} / {_f(h['p99'])}" for h in runs)),
        ("capture -> alert at a subscriber, new + update alerts, p50 / p99 ms (n), last run",
         f"{_f(lat.get('p50'))} / {_f(lat.get('p99'))} ({lat.get('n', 0)})", "p99 <= 150"),
        ("the same from the evaluation's scoring, p50 / p99 ms", f"{_f(sub.get('p50'))} / {_f(sub.get('p99'))}", ""),
        ("peer: capture -> camera detections p50 / p99 ms", f"{_f(cam.get('p50_ms'))} / {_f(cam.get('p99_ms'))}", ""),
        ("peer: capture -> radar detections p50 / p99 ms", f"{_f(rad.get('p50_ms'))} / {_f(rad.get('p99_ms'))}", ""),
        ("`lost` alerts (raised by silence) p50 ms (n)", f"{_f(lost.get('p50'))} ({lost.get('n', 0)})",
         "fusion.lose_after_s"),
        ("kept real time (last run; all runs)", ("yes" if d["kept_real_time"] else "NO")
         + ("; " + ("yes" if d["kept_real_time_all_runs"] else "NO") if "kept_real_time_all_runs" in d else ""),
         (f"ticks skipped {pl['late_skipped']}, worst lag {_f(pl['max_lag_s'], '{:.3f}')} s, played "
          f"{_f(d['play_wall_s'], '{:.1f}')} s for {_f(d['scenario_duration_s'], '{:.1f}')} s")),
        ("agents kept up (nothing dropped, late or refused)", "yes" if not drops else "NO", ""),
        ("CPU, all processes (cores)", f"{d['cpu_total_cores']:.2f}", f"{os.cpu_count()} cores"),
    ]
    md = [f"### Demo site at real time ({d['scenario']}, every part its own process over Zenoh on loopback TCP)", "",
          "| figure | value | target / peer |", "|---|---:|---:|"]
    md += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    cpu = sorted(d["cpu_share_of_one_core"].items(), key=lambda kv: -kv[1])
    if lat.get("p50") is not None and (cam.get("p50_ms") is not None or rad.get("p50_ms") is not None):
        md += ["", (f"An alert leaves only after the detections it fuses arrive: the agents' own capture -> detections "
                    f"p50 is {_f(cam.get('p50_ms'))} ms (camera) and {_f(rad.get('p50_ms'))} ms (radar) against the "
                    f"alerts' {lat['p50']:.0f} ms, so most of the latency is the agents'; the p99 follows the agents' "
                    "tails, which grow with the machine's load.")]
    return [*md, "", "CPU share of one core per process over the playback (the budget): "
            + ", ".join(f"{k} {v:.2f}" for k, v in cpu) + ".", "",
            f"Agents' drop/late/reject counters: {json.dumps(drops) if drops else 'all zero'}.", ""]


def _ingest_md(g: dict) -> list[str]:
    sizes = g["message_sizes"]
    cam_b = "/".join(str(b) for b in sorted({v["bytes"] for v in sizes.values() if v["kind"] == "camera"}))
    rad_b = "/".join(str(b) for b in sorted({v["bytes"] for v in sizes.values() if v["kind"] == "radar"}))
    cap = g["max_messages_per_step"]
    cap = cap["fusion"] if isinstance(cap, dict) else cap
    intro = (f"Flood of valid detections for the {len(sizes)} sensors of `{g['site']}`, round-robin (camera "
             f"{cam_b} B, radar {rad_b} B, 3 detections each), stamped at send time, reliable + BLOCK; "
             f"{g['step_s']:g} s per step (a fusion step at most {cap:,} messages); ladder repeated "
             f"{g['repeats']}x, medians. Fusion's rates come from its status queryable between the first and the "
             "last snapshot that changed in the step, backlog included, or the publisher's pace where the service "
             "kept it (everything handled within 0.8 s of the last send); raw's is counted in its callback. "
             "Counters: `messages` = received; `accepted` = **ingested**: received, decoded, validated (every "
             "field and constraint of the wire model) and booked into a fusion window; `fused` = booked messages "
             "the engine fused when their window was released; `over_rate` = booked messages beyond what the "
             "sensor's configured rate allows per window (its newest are kept), counted and not fused. The "
             "service's receive FIFO pushes back rather than drop, so a publisher faster than fusion is slowed "
             "to fusion's pace (the 'publisher sent/s' column). A ladder stops after two steps under 80 % of "
             "the send rate.")
    md = ["### Fusion ingest rate vs raw zenoh-python (same router, publisher and payloads)", "", intro, "",
          ("| offered msgs/s | publisher sent/s | fusion kept pace | fusion received/s | fusion ingested/s (share) "
           "| fused/s | over_rate share | fusion CPU (cores) | raw zenoh recv/s | fusion ingested / raw |"),
          "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def med(rows, k):
        v = [x[k] for x in rows if x.get(k) is not None]
        return statistics.median(v) if v else None

    for rate in sorted({x["offered_per_s"] for run in g["runs"] for part in ("fusion", "raw") for x in run[part]},
                       key=lambda r: r or float("inf")):
        fr = [x for run in g["runs"] for x in run["fusion"] if x["offered_per_s"] == rate]
        rr = [x for run in g["runs"] for x in run["raw"] if x["offered_per_s"] == rate]
        fh, fa, rv = med(fr, "processed_per_s"), med(fr, "accepted_per_s"), med(rr, "processed_per_s")
        over = [x["over_rate"] / x["accepted"] for x in fr if x.get("accepted") and x.get("over_rate") is not None]
        kept = f"{sum(bool(x.get('kept_up')) for x in fr)}/{len(fr)}" if fr else "-"
        cells = ["max" if rate == 0 else f"{rate:,}", _f(med(fr + rr, "send_rate_per_s"), "{:,.0f}"), kept,
                 _f(fh, "{:,.0f}"), f"{_f(fa, '{:,.0f}')} ({_f(med(fr, 'accepted_share'), '{:.2f}')})",
                 _f(med(fr, "fused_per_s"), "{:,.0f}"), _f(statistics.median(over) if over else None, "{:.2f}"),
                 _f(med(fr, "fusion_cpu_cores"), "{:.2f}"), _f(rv, "{:,.0f}"),
                 _f(fa / rv if fa and rv else None, "{:.3f}")]
        md.append("| " + " | ".join(cells) + " |")
    ratio = g["ratio"]
    per = [f / r for f, r in zip(g["fusion_capacity_per_s"] or [], g["raw_capacity_per_s"] or []) if f and r]
    verdict = "met" if per and min(per) >= INGEST_TARGET else "NOT met"
    line = (f"**Fusion ingest (received + decoded + validated + booked) {_f(g['fusion_ingest_per_s_median'], '{:,.0f}')}"
            f" msgs/s vs raw zenoh-python {_f(g['raw_per_s_median'], '{:,.0f}')} msgs/s (counted, nothing else): "
            f"{_f(100 * ratio if ratio else None, '{:.1f}')} % of the medians; per repeat "
            f"{', '.join(f'{100 * x:.1f}' for x in per)} % (target >= {100 * INGEST_TARGET:.0f} % in every repeat: "
            f"{verdict}).** Per repeat: fusion "
            f"{g['fusion_capacity_per_s']}, raw {g['raw_capacity_per_s']}; fusion's highest received rate, "
            f"refusals included, {g.get('fusion_handled_max_per_s')}. Fused: what the site's sensors' configured "
            "rates allow per window (a few dozen messages/s for this site); everything above is `over_rate`.")
    if g["raw_publisher_bound"]:
        line += (" The raw subscriber kept up with the publisher's fastest rate, so raw's figure is the "
                 "publisher's ceiling and the true ratio is lower still.")
    if g.get("bus_stream_per_s_median"):
        bs = g["bus_stream_per_s_median"]
        line += (f" The service's receive path alone (`Bus.subscribe_stream` drained in bulk and counted, payloads "
                 f"copied out, nothing decoded), unpaced from the same publisher: {bs:,.0f} msgs/s"
                 + (f" ({bs / g['raw_per_s_median']:.2f} of raw)" if g.get("raw_per_s_median") else "")
                 + f"; per repeat {g.get('bus_stream_capacity_per_s')}.")
    md += ["", line, ""]
    c = g.get("per_message_cpu_us")
    if c:
        pyd = (f" (the pydantic `decode` it replaced: {c['decode_pydantic']:.0f} us)" if c.get("decode_pydantic")
               else "")
        fused = (f"; {c['fused']:,} of the {c['messages']:,} messages fused, {c['over_rate']:,} over rate"
                 if c.get("fused") is not None else "")
        md += [(f"Where a fusion message's CPU goes (the same messages replayed in one process through the service's "
                f"decoder and the real engine at {c['rate_per_s']:,.0f} msgs/s of capture time, thread CPU; the "
                f"Zenoh receive path is not in it): decode {c['decode']:.1f} us{pyd}, admit {c['admit']:.1f} us, "
                f"engine steps {c['step']:.1f} us per message{fused}; {c['total']:.0f} us in all, i.e. at most "
                f"{1e6 / c['total']:,.0f} msgs/s on one free core.")
               + (f" Half the raw rate would leave {2e6 / g['raw_per_s_median']:.0f} us per message for receiving, "
                  "decoding, admitting and fusing it." if g.get("raw_per_s_median") else ""), ""]
    return md


def write_markdown(r: dict) -> str:
    md = ["## End to end", "",
          (f"`tests/benchmarks/end_to_end.py`, run {r['run_utc']}; 1-minute load average {r['load_1min_before']:.1f} "
           f"before, {r['load_1min_after']:.1f} after, on this shared {os.cpu_count()}-core machine."), ""]
    if r.get("demo"):
        md += _demo_md(r["demo"])
    if r.get("ingest"):
        md += _ingest_md(r["ingest"])
    if r.get("notes"):
        md += ["Notes:", "", *[f"- {n}" for n in r["notes"]], ""]
    text = "\n".join(md)
    (RESULTS / "end_to_end.md").write_text(text)
    return text


def _demo_summary(runs: list[dict]) -> dict:
    """The last good run's details, with every run's headline figures and their medians."""
    good = [d for d in runs if "error" not in d]
    if not good:
        return runs[-1]
    out = dict(good[-1])
    heads = []
    for d in runs:
        lat = d.get("alert_latency_by_event_ms", {}).get("new+update", {})
        heads.append({"p50": lat.get("p50"), "p99": lat.get("p99"), "n": lat.get("n"), "error": d.get("error"),
                      "kept_real_time": d.get("kept_real_time"), "load_1min_after": d.get("load_1min_after")})
    out["runs"] = heads
    for k in ("p50", "p99"):
        v = [h[k] for h in heads if h[k] is not None]
        out[f"alert_{k}_ms_median_of_runs"] = statistics.median(v) if v else None
    out["kept_real_time_all_runs"] = all(h["kept_real_time"] for h in heads)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(SCENARIO))
    ap.add_argument("--skip-demo", action="store_true")
    ap.add_argument("--skip-ingest", action="store_true")
    ap.add_argument("--repeats", type=int, default=2, help="ingest ladders (fusion, then raw) to run")
    ap.add_argument("--demo-runs", type=int, default=2, help="demo runs (medians quoted)")
    ap.add_argument("--step-s", type=float, default=3.0)
    ap.add_argument("--rates", default=",".join(map(str, RATES)), help="offered msgs/s per step; 0: unpaced")
    ap.add_argument("--without", action="append", default=[], choices=["camera", "radar"],
                    help="demo without this agent kind (e.g. no detector model yet); noted in the results")
    a = ap.parse_args(argv)
    r = {"run_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load_1min_before": os.getloadavg()[0],
         "cpus": os.cpu_count(), "notes": []}
    scenario = Path(a.scenario).resolve()
    if not a.skip_demo:
        runs = []
        for _ in range(max(1, a.demo_runs)):
            d = run_demo(scenario, timeout_s=300, without=tuple(a.without))
            if "error" not in d:
                d["alert_latency_by_event_ms"] = alert_latency_from_recording(d["run_dir"])
            d["load_1min_after"] = os.getloadavg()[0]
            print(json.dumps({"demo": d}, default=str)[:3000], flush=True)
            runs.append(d)
        r["demo"] = _demo_summary(runs)
        if a.without:
            r["notes"].append(f"demo run without {', '.join(a.without)} agents: NOT the full demo")
    if not a.skip_ingest:
        from simulators.scenario import load_scenario

        site_path = Path(load_scenario(scenario).site_path).resolve()
        rates = [int(x) for x in a.rates.split(",")]
        from tests.benchmarks.e2e.ladders import run_ingest

        r["ingest"] = run_ingest(site_path, rates, a.step_s, a.repeats)
    r["load_1min_after"] = os.getloadavg()[0]
    RESULTS.mkdir(parents=True, exist_ok=True)
    old = json.loads((RESULTS / "end_to_end.json").read_text()) if (RESULTS / "end_to_end.json").is_file() else {}
    for part in ("demo", "ingest"):  # a partial run keeps the other part's last results, and says when they ran
        if part in r:
            r[f"{part}_run_utc"] = r["run_utc"]
        elif part in old:
            r[part] = old[part]
            r[f"{part}_run_utc"] = old.get(f"{part}_run_utc") or old.get("run_utc", "?")
            r["notes"].append(f"{part}: figures from the run of {r[f'{part}_run_utc']} (not re-run this time)")
    (RESULTS / "end_to_end.json").write_text(json.dumps(r, indent=1, default=str) + "\n")
    print(write_markdown(r))
    failed = ("demo" in r and "error" in r["demo"]) or ("ingest" in r and r["ingest"].get("ratio") is None)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
