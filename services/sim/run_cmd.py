"""``uavfuse sim run SCENARIO``: the whole deployment as separate processes, then a summary."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

from common import exitcodes
from common.bus import stop_event_on_signals
from common.config import ConfigError
from common.logs import kv, setup_logging

log = logging.getLogger("uavfuse.sim.run")


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML (deploy/scenarios/...)")
    p.add_argument("--rooftops", type=int, default=None, help="use only the first N rooftops of the site")
    p.add_argument("--speed", type=float, default=1.0, help="scenario seconds per wall second (1: real time)")
    p.add_argument("--report", default=None, metavar="DIR", help="write summary JSON + Markdown + pictures here")
    p.add_argument("--run-dir", default=None, metavar="DIR", help="keep logs and recordings here (default: temp)")
    p.add_argument("--ready-timeout", type=float, default=90.0, help="seconds to wait for every agent's token")
    p.add_argument("--without", action="append", default=[], choices=["camera", "radar", "fusion"],
                   help="leave out this kind of agent (repeatable), e.g. a radar-only run")
    p.add_argument("--console", nargs="?", const="127.0.0.1:8080", default=None, metavar="HOST:PORT",
                   help="also run the operator console (default 127.0.0.1:8080) and print its URL")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of a table")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def load_jsonl(path: Path) -> list[dict]:
    out = []
    if not path.is_file():
        return out
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if line:
                try:
                    out.append(json.loads(line))
                except ValueError:
                    continue  # a line cut by a killed writer
    return out


def execute(scenario, run_dir: Path, *, rooftops=None, speed=1.0, log_level="warning", ready_timeout_s=90.0,
            progress=True, stop=None, without=(), console_listen=None) -> tuple[dict, object]:
    """Run and score one scenario; returns (summary dict, RunResult)."""
    from services.sim.deployment import run_deployment
    from services.sim.scoring import score_run

    result = run_deployment(scenario, run_dir, rooftops=rooftops, speed=speed, log_level=log_level,
                            ready_timeout_s=ready_timeout_s, progress=progress, stop=stop,
                            without=frozenset(without), console_listen=console_listen)
    truth = sorted((r for f in result.plan.truth_files for r in load_jsonl(f) if not r.get("header")),
                   key=lambda r: (r["stamp_ns"], r["sensor"]))
    recorded = load_jsonl(result.recorded) if result.recorded else []
    summary = score_run(scenario, result.t0_ns or 0, truth, recorded, result.play_wall_s or None, speed)
    summary["evaluation"] = evaluate(scenario, truth, recorded, speed)
    from services.evaluation.zones_eval import zone_summary  # zones (issue 16): events and their score

    summary["zones"] = zone_summary(scenario, recorded, result.t0_ns or 0, speed)
    rec_tail = [r for r in recorded if r.get("type") == "recorder_summary"]
    for name, st in result.statuses.items():  # playbacks measure their own CPU (they exit first)
        if name.startswith("playback:") and isinstance(st, dict) and "cpu_s" in st:
            result.cpu_s["play-" + name.split("playback-", 1)[-1]] = st["cpu_s"]
    summary["run"] = {
        "run_dir": str(result.run_dir), "rooftops": result.plan.rooftops, "speed": speed,
        "processes": result.exits, "not_started": result.plan.missing, "crashed": result.crashed,
        "interrupted": result.interrupted, "startup_s": round(result.startup_s, 2),
        "play_wall_s": round(result.play_wall_s, 2), "cpu_s": result.cpu_s,
        "cpu_share_of_one_core": {k: round(v / result.play_wall_s, 3) for k, v in result.cpu_s.items()}
        if result.play_wall_s else {},
        "statuses": result.statuses, "recorder": rec_tail[0] if rec_tail else None,
    }
    return summary, result


def evaluate(scenario, truth: list[dict], recorded: list[dict], speed: float = 1.0) -> dict | None:
    """The evaluation engineer's scores (:func:`services.evaluation.score.score_run`) of the run.

    Detection messages are matched to truth ticks by exact stamp there; an agent that stamps
    a dwell at its middle rather than its start is snapped here to the tick it came from
    (nearest stamp of the same sensor within 0.45 tick periods).
    """
    try:
        from services.evaluation.score import score_run as eval_score_run
    except ImportError:
        return None
    import copy

    from services.sim.scoring import tick_tolerance_ns

    tol = tick_tolerance_ns(scenario, speed)
    stamps: dict[str, list[int]] = {}
    for r in truth:
        stamps.setdefault(r["sensor"], []).append(r["stamp_ns"])
    for v in stamps.values():
        v.sort()

    def snapped(msg: dict, sid: str) -> dict:
        import bisect

        st = stamps.get(sid, [])
        i = bisect.bisect_left(st, msg["stamp_ns"])
        near = [st[j] for j in (i - 1, i) if 0 <= j < len(st)]
        best = min(near, key=lambda x: abs(x - msg["stamp_ns"]), default=None)
        if best is None or abs(best - msg["stamp_ns"]) > tol.get(sid, 0):
            return msg
        m = copy.copy(msg)
        m["stamp_ns"] = best
        return m

    kinds = {"camera_detections": ("camera_id", []), "radar_detections": ("radar_id", [])}
    alerts, tracks, arrival = [], [], {}
    for rec in recorded:
        typ = rec.get("type")
        if typ in kinds:
            key, out = kinds[typ]
            out.append(snapped(rec["msg"], rec["msg"][key]))
        elif typ == "alert":
            alerts.append(rec["msg"])
            arrival[rec["msg"]["alert_id"]] = rec["arrival_ns"]
        elif typ == "track_list":
            tracks.append(rec["msg"])
    try:
        return eval_score_run(truth, alerts, kinds["camera_detections"][1], kinds["radar_detections"][1],
                              scenario.site, tracks, arrival)
    except Exception as err:  # their scoring must not lose the run's summary
        log.warning("evaluation scoring failed: %s", err)
        return {"error": str(err)}


def _fmt(x, pct=False, unit=""):
    if x is None:
        return "-"
    return f"{100 * x:.1f}%" if pct else f"{x:.2f}{unit}"


def summary_lines(s: dict) -> list[str]:
    """The summary as plain-text lines (also the Markdown body)."""
    out = [f"scenario {s['scenario']}"]
    run = s["run"]
    if run.get("crashed"):  # a failed run's figures would look like results: none are printed
        return [*out, f"RUN FAILED: {run['crashed']}", "no scores: the run did not complete"]
    if run.get("interrupted"):
        out.append("RUN INTERRUPTED: stopped before the scenario's end; every figure below covers only the part "
                   "that ran")
    for m in run.get("not_started", []):
        out.append(f"not started: {m}")
    ev = s.get("evaluation") if isinstance(s.get("evaluation"), dict) and "fused" in s.get("evaluation", {}) else None
    from services.evaluation.zones_eval import zone_lines

    if ev is not None:
        out += _evaluation_lines(s, ev)
        return out + zone_lines(s.get("zones")) + _run_lines(s)
    out.append(f"{'sensor':<14} {'kind':<7} {'msgs':>5} {'det rate':>9} {'class acc':>9} {'false al':>8} {'err p50':>9}")
    for sid, v in s["sensors"].items():
        err = v.get("pixel_error_px", v.get("position_error_m"))
        unit = " px" if v["kind"] == "camera" else " m"
        out.append(f"{sid:<14} {v['kind']:<7} {v['messages_received']:>5} {_fmt(v['detection_rate'], True):>9} "
                   f"{_fmt(v['classification_accuracy'], True):>9} {v['false_alarms']:>8} {_fmt(err, unit=unit):>9}")
    f = s["fused"]
    loc = f["localisation_error_m"]
    out.append(f"fused: alerts {f['alerts']} (unmatched {f['alerts_unmatched']}), classification accuracy "
               f"{_fmt(f['classification_accuracy'], True)}, detection rate {_fmt(f['detection_rate'], True)}, "
               f"localisation error p50 {_fmt(loc['p50'], unit=' m')} p90 {_fmt(loc['p90'], unit=' m')}, "
               f"identity switches {f['identity_switches']}, targets tracked {f['targets_tracked']}")
    return out + _latency_line(s) + zone_lines(s.get("zones")) + _run_lines(s)


def _latency_line(s: dict) -> list[str]:
    lat = s["latency"]
    return ["latency capture->alert p50 {} p99 {}; capture->detections camera p50 {} radar p50 {}".format(
        _fmt(lat["alert"]["p50_ms"], unit=" ms"), _fmt(lat["alert"]["p99_ms"], unit=" ms"),
        _fmt(lat["camera_detections"]["p50_ms"], unit=" ms"), _fmt(lat["radar_detections"]["p50_ms"], unit=" ms"))]


def _evaluation_lines(s: dict, ev: dict) -> list[str]:
    """Per-sensor and fused lines from the evaluation scores (services.evaluation)."""
    out = [f"{'sensor':<14} {'kind':<7} {'msgs':>5} {'det rate':>9} {'correct':>8} {'recog acc':>9} {'false al':>8}"]
    for sid, mine in s["sensors"].items():
        v = ev["sensors"].get(sid, {})
        out.append(f"{sid:<14} {mine['kind']:<7} {mine['messages_received']:>5} "
                   f"{_fmt(v.get('detection_rate'), True):>9} {_fmt(v.get('fraction_correct'), True):>8} "
                   f"{_fmt(v.get('recognition_accuracy')):>9} {v.get('false_alarms', '-'):>8}")
    f = ev["fused"]
    out.append(f"fused: alerts {f['alerts']} (matched {f['alerts_matched']}), classification correct "
               f"{_fmt(f['fraction_correct'], True)}, recognition accuracy {_fmt(f['recognition_accuracy'])}, "
               f"detection rate {_fmt(f['detection_rate'], True)}, localisation error p50 "
               f"{_fmt(f['localisation_p50_m'], unit=' m')} rmse {_fmt(f['localisation_rmse_m'], unit=' m')}, "
               f"identity switches {f['identity_switches']}, targets tracked {f['targets_tracked']}/{f['targets']}")
    arr, pub = ev["latency"]["capture_to_arrival_ms"], ev["latency"]["capture_to_publish_ms"]
    lat = s["latency"]
    out.append(f"latency capture->alert at a subscriber p50 {_fmt(arr['p50'], unit=' ms')} p99 "
               f"{_fmt(arr['p99'], unit=' ms')} (at publish p50 {_fmt(pub['p50'], unit=' ms')}); capture->detections "
               f"camera p50 {_fmt(lat['camera_detections']['p50_ms'], unit=' ms')} radar p50 "
               f"{_fmt(lat['radar_detections']['p50_ms'], unit=' ms')}")
    return out


def _run_lines(s: dict) -> list[str]:
    out = []
    run = s["run"]
    rates = ", ".join(f"{k} {v:.1f}/s" for k, v in s["messages_per_s"].items() if v is not None)
    out.append(f"messages: {rates or 'none'}")
    counters = []
    for name, st in run.get("statuses", {}).items():
        for key in ("rejected", "rejects", "late", "dropped", "inbox_dropped", "late_skipped"):
            val = st.get(key) if isinstance(st, dict) else None
            if val:
                counters.append(f"{name}.{key}={val if not isinstance(val, dict) else sum(val.values())}")
    rec = run.get("recorder") or {}
    if rec.get("rejected"):
        counters.append(f"recorder.rejected={sum(rec['rejected'].values())}")
    out.append("rejected/late counters: " + (", ".join(counters) if counters else "none"))
    cpu = run.get("cpu_share_of_one_core", {})
    if cpu:
        out.append("CPU (share of one core over the run): " + ", ".join(f"{k} {v:.2f}" for k, v in cpu.items()))
    return out


def run_run(args: argparse.Namespace) -> int:
    from simulators.scenario import load_scenario

    setup_logging(args.log_level)
    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as err:
        print(str(err), file=sys.stderr)
        return exitcodes.BAD_CONFIG
    stop = stop_event_on_signals()
    run_dir = Path(args.run_dir or tempfile.mkdtemp(prefix=f"uavfuse-run-{scenario.name}-"))
    summary, result = execute(scenario, run_dir, rooftops=args.rooftops, speed=args.speed,
                              log_level="info", ready_timeout_s=args.ready_timeout,
                              progress=not args.no_progress, stop=stop, without=args.without,
                              console_listen=args.console)
    if args.report:
        from services.sim.report import write_report

        where = write_report(summary, scenario, result, Path(args.report))
        summary["report"] = where
    if args.json:
        print(json.dumps(summary, indent=1, default=str))
    else:
        print("\n".join(summary_lines(summary)))
        if args.report:
            print(f"report: {summary['report']['markdown']}")
    log.info("run done %s", kv(run_dir=run_dir))
    if result.crashed:  # a child whose model is missing makes the run say so (exit 6); else a failure
        return exitcodes.MODEL_MISSING if result.crashed_rc == exitcodes.MODEL_MISSING else exitcodes.FAILURE
    return exitcodes.INTERRUPTED if result.interrupted else exitcodes.OK
