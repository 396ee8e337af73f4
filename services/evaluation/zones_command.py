"""``uavfuse eval zones``: zone events on the city scenarios against the simulator's truth.

Replays each scenario (``--scenario``, repeatable; default the four ``deploy/scenarios/city-*``)
``--runs`` times through the fusion engine with detections from the site's sensor models
(:func:`services.evaluation.zones_eval.synthetic_run`: a different noise and miss draw each
run, the scenario's own trajectories), scores each run with
:func:`services.evaluation.zones_eval.score_zone_events` and prints the totals: true zone
entries of alerting classes found (target >= 98 %), median delay after the true entry
(target <= 1 s), false zone alerts per hour of simulated time (target <= 1). ``--check``
exits 5 unless all three hold. ``--json`` prints the totals, per-scenario totals and every
false alert. ``--recorded RUN_DIR`` instead replays a recorded ``uavfuse sim run`` (its
``recorded.jsonl``: the rendered pipeline's detections; the scenario from its truth
header) through the engine with the site's zones and scores that one run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common import exitcodes
from common.config import ConfigError
from common.logs import setup_logging

__all__ = ["add_arguments", "run"]

SCENARIOS = Path(__file__).resolve().parents[2] / "deploy" / "scenarios"
CITY = ("city-demo", "city-crossing", "city-random", "city-handover")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", action="append", default=None, help="scenario TOML (repeatable; default city-*)")
    p.add_argument("--runs", type=int, default=5, help="replays per scenario (each a new noise draw)")
    p.add_argument("--seed", type=int, default=1, help="first seed")
    p.add_argument("--recorded", default=None, metavar="RUN_DIR", help="replay a recorded sim run's detections")
    p.add_argument("--json", action="store_true")
    p.add_argument("--check", action="store_true", help="exit 5 unless recall >= 0.98, median delay <= 1 s, "
                                                         "false alerts <= 1 per hour")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def check(total: dict) -> bool:
    return (total["entry_recall"] is not None and total["entry_recall"] >= 0.98 and total["delay_median_s"] is not None
            and total["delay_median_s"] <= 1.0 and total["false_alerts_per_h"] <= 1.0)


def run(args: argparse.Namespace) -> int:
    from services.evaluation.zones_eval import score_zone_events, summarise, synthetic_run
    from simulators.scenario import load_scenario

    setup_logging(args.log_level)
    if args.recorded:
        return _recorded(Path(args.recorded), args)
    paths = [Path(p) for p in args.scenario] if args.scenario else [SCENARIOS / f"{n}.toml" for n in CITY]
    try:
        scenarios = [load_scenario(p) for p in paths]
    except ConfigError as err:
        print(f"uavfuse eval zones: {err}", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    scores, per = [], {}
    for sc in scenarios:
        mine = []
        for k in range(max(args.runs, 1)):
            out = synthetic_run(sc, args.seed + k)
            mine.append(score_zone_events(sc, out["alerts"], out["t0_ns"]))
        per[sc.name] = summarise(mine)
        scores += mine
        if not args.json:
            print(f"{sc.name}: {json.dumps(per[sc.name])}", flush=True)
    total = summarise(scores)
    if args.json:
        print(json.dumps({"total": total, "scenarios": per,
                          "false_alerts": [dict(f, scenario=s["scenario"]) for s in scores for f in s["false_alerts"]],
                          "missed": [dict(r, scenario=s["scenario"]) for s in scores for r in s["entries"]
                                     if not r["found"]]}))
    else:
        print(f"total: entries found {total['entries_found']}/{total['entries']} ({total['entry_recall']}), "
              f"median delay {total['delay_median_s']} s (p90 {total['delay_p90_s']}), false zone alerts "
              f"{total['false_alerts']} in {total['simulated_h']} h ({total['false_alerts_per_h']} per hour); "
              f"initial visits found {total['initial_found']}/{total['initial_visits']}; allow-listed entries "
              f"raised as info {total['allowed_entries_info']}/{total['allowed_entries']}")
    return exitcodes.CHECK_FAILED if args.check and not check(total) else exitcodes.OK


def _recorded(run_dir: Path, args) -> int:
    from services.evaluation.zones_eval import replay_recorded, score_zone_events, summarise
    from simulators.scenario import load_scenario
    from simulators.truth import read_truth

    truths = sorted(run_dir.glob("truth*.jsonl"))
    if not truths or not (run_dir / "recorded.jsonl").is_file():
        print(f"uavfuse eval zones: {run_dir} holds no recorded.jsonl and truth*.jsonl", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    header, _ = read_truth(truths[0])
    try:
        sc = load_scenario(SCENARIOS / f"{header['scenario']}.toml")
    except ConfigError as err:
        print(f"uavfuse eval zones: {err}", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    out = replay_recorded(run_dir / "recorded.jsonl", sc)
    score = score_zone_events(sc, out["alerts"], int(header["t0_ns"]))
    total = summarise([score])
    print(json.dumps({"total": total, "score": score}) if args.json else f"{sc.name} (recorded): {json.dumps(total)}")
    return exitcodes.CHECK_FAILED if args.check and not check(total) else exitcodes.OK
