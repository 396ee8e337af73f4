"""``uavfuse eval TRUTH ALERTS``: score a run against the simulator's ground truth.

TRUTH is the simulator's truth JSON lines (:mod:`simulators.truth`); ALERTS is either the
output of ``uavfuse alerts --json`` or the run recorder's file (which adds detections and
track lists, so per-sensor detection scores and track-based GOSPA are computed too).
Prints a summary (or ``--json``); ``--paper`` adds the paper's table layout; ``--check``
exits 5 unless the fused recognition accuracy is >= the better single sensor's and >= 0.90.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from common import exitcodes
from common.config import ConfigError, load_site
from common.logs import setup_logging
from services.evaluation.paper_table import format_paper_table, paper_columns
from services.evaluation.score import score_run
from services.evaluation.truth import read_records, read_truth

log = logging.getLogger("uavfuse.eval")
SITES = Path(__file__).resolve().parents[2] / "deploy" / "sites"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("truth", help="truth JSON lines written by the simulator, or a folder of truth*.jsonl files")
    p.add_argument("alerts", help="alerts JSON lines (uavfuse alerts --json) or a run recorder file")
    p.add_argument("--site", help="site TOML (default: deploy/sites/<truth header site>.toml)")
    p.add_argument("--json", action="store_true", help="print the scores as one JSON object")
    p.add_argument("--paper", action="store_true", help="also print the paper's table layout")
    p.add_argument("--check", action="store_true",
                   help="exit 5 unless fused recognition accuracy >= the better sensor's and >= 0.90")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def check_fused(score: dict, minimum: float = 0.90) -> tuple[bool, str]:
    """The issue's acceptance: fused >= better single sensor and >= ``minimum``."""
    fused = score["fused"]["recognition_accuracy"]
    singles = [v["recognition_accuracy"] for v in score["sensors"].values() if v["recognition_accuracy"] is not None]
    if not singles:
        singles = [v["recognition_accuracy"] for v in score["sensors_from_alerts"].values()]
    best = max(singles) if singles else 0.0
    ok = fused is not None and fused >= best - 1e-9 and fused >= minimum - 1e-9  # a mean of 0.9s is 0.8999...
    return ok, f"fused {fused} vs best single sensor {best:.3f} (need >= it and >= {minimum})"


def summary_text(score: dict) -> str:
    f, lat = score["fused"], score["latency"]["capture_to_publish_ms"]

    def g(v, fmt="{:.3f}"):
        return "-" if v is None else fmt.format(v)

    lines = [f"site {score['site']}: {f['targets']} target(s), {f['alerts']} alert(s), {f['alerts_matched']} matched"]
    for sid, s in score["sensors"].items():
        lines.append(f"  {sid:<12} {s['kind']:<6} detection rate {g(s['detection_rate'])}  "
                     f"correct {g(s['fraction_correct'])}  recognition {g(s['recognition_accuracy'])}  "
                     f"false alarms {s['false_alarms']}")
    for sid, s in score["sensors_from_alerts"].items():
        lines.append(f"  {sid:<12} (alerts) correct {g(s['fraction_correct'])}  "
                     f"recognition {g(s['recognition_accuracy'])}")
    lines += [(f"  fused: correct {g(f['fraction_correct'])}  recognition {g(f['recognition_accuracy'])}  "
               f"detection rate {g(f['detection_rate'])}"),
              (f"  localisation RMSE {g(f['localisation_rmse_m'])} m (covariance predicts "
               f"{g(f['predicted_rmse_m'])} m)  GOSPA {g(f['gospa_mean_m'])} m  "
               f"identity switches {f['identity_switches']}"),
              f"  latency capture->alert p50 {g(lat['p50'], '{:.1f}')} ms  p99 {g(lat['p99'], '{:.1f}')} ms"]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        paths = sorted(Path(args.truth).glob("truth*.jsonl")) if Path(args.truth).is_dir() else [Path(args.truth)]
        if not paths:
            raise ValueError(f"no truth*.jsonl in {args.truth}")
        header, truth = {}, []
        for path in paths:
            h, recs = read_truth(path)
            header = header or h
            truth += recs
        records = read_records(args.alerts)
    except (OSError, ValueError) as err:
        print(f"uavfuse eval: {err}", file=sys.stderr)
        return exitcodes.INPUT_UNAVAILABLE
    site_path = args.site or SITES / f"{header.get('site', 'demo')}.toml"
    try:
        site = load_site(site_path)
    except ConfigError as err:
        print(f"uavfuse eval: {err}", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    score = score_run(truth, records.alerts, records.camera, records.radar, site,
                      track_records=records.tracks or None, arrival_ns=records.arrival_ns)
    if args.paper:
        score["paper_columns"] = paper_columns(score, site)
    if args.json:
        print(json.dumps(score, default=float))
    else:
        print(summary_text(score))
        if args.paper:
            print(format_paper_table(f"Scenario {header.get('scenario', '?')}", score["paper_columns"]))
    if args.check:
        ok, why = check_fused(score)
        print(("PASS " if ok else "FAIL ") + why, file=sys.stderr)
        return exitcodes.OK if ok else exitcodes.CHECK_FAILED
    return exitcodes.OK
