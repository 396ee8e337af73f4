"""``make demo`` (``python -m services.demo``): the multi-rooftop demo, then the paper's tables.

1. ``uavfuse sim run deploy/scenarios/city-demo.toml --report reports/demo`` -- router, every
   rooftop's agents, fusion and playback as separate processes over Zenoh on loopback TCP;
2. ``uavfuse sim paper --report reports/paper`` -- the paper's three experiments;
3. the headline figures and where the reports are.

The operator console (``uavfuse console``) runs beside step 1: its URL is printed when the
deployment is up (http://localhost:8080/, or a free port when 8080 is taken) and it stays up
for the run.

Runs in under five minutes on a 2-core machine (the scenarios' playback rates are chosen
for that; each run prints the CPU share of every process).

One demo at a time per reports folder: a second one started beside it refuses (exit 2) and
names the first (``reports/.demo.lock``), instead of sharing its history file and reports.
A run that failed prints no scores and exits 1; one interrupted (Ctrl-C) says so in every
artefact (``summary.md``, ``summary.json``, the map and snapshots, ``headline.json``) and
exits 130.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import sys
import time
from pathlib import Path

from common import exitcodes

ROOT = Path(__file__).resolve().parents[1]


def _fmt_pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _fmt(x, unit="") -> str:
    return "-" if x is None else f"{x:.2f}{unit}"


def hold_reports_lock(reports: Path):
    """An exclusive lock on ``reports/.demo.lock`` (kept open: released at exit); None when held."""
    reports.mkdir(parents=True, exist_ok=True)
    f = open(reports / ".demo.lock", "a+")  # noqa: SIM115 - held for the process's lifetime
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        holder = f.read().strip() or "?"
        f.close()
        print(f"uavfuse demo: another demo is running with reports in {reports} (pid {holder}); wait for it, "
              "or give this one its own --reports DIR", file=sys.stderr)
        return None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    return f


def console_listen(port: int = 8080) -> str:
    """Where the demo's console listens: 127.0.0.1:8080, or a free port when 8080 is taken."""
    import socket

    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            s.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{s.getsockname()[1]}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=str(ROOT / "deploy" / "scenarios" / "city-demo.toml"))
    p.add_argument("--reports", default=str(ROOT / "reports"))
    p.add_argument("--skip-paper", action="store_true")
    args = p.parse_args(argv)
    from common.bus import stop_event_on_signals
    from common.config import ConfigError
    from common.logs import setup_logging
    from services.sim.paper import add_paper_arguments, run_paper
    from services.sim.report import write_report
    from services.sim.run_cmd import execute, summary_lines
    from simulators.scenario import load_scenario

    setup_logging("warning")
    t_start = time.monotonic()
    reports = Path(args.reports)
    lock = hold_reports_lock(reports)
    if lock is None:
        return exitcodes.BAD_CONFIG
    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as err:
        print(str(err), file=sys.stderr)
        return exitcodes.BAD_CONFIG
    stop = stop_event_on_signals()
    print(f"== uavfuse demo: {scenario.name} on site {scenario.site.site.name} "
          f"({len(scenario.site.rooftops)} rooftops, {len(scenario.site.cameras)} cameras, "
          f"{len(scenario.site.radars)} radars), {scenario.duration_s:.0f} s in real time", flush=True)
    summary, result = execute(scenario, reports / "demo-run", stop=stop, console_listen=console_listen())
    where = write_report(summary, scenario, result, reports / "demo")
    print("\n".join(summary_lines(summary)), flush=True)
    headline = reports / "demo" / "headline.json"
    if result.crashed or result.interrupted:  # no scores, and no stale headline from an earlier run
        what = {"failed": result.crashed} if result.crashed else {"interrupted": True}
        headline.write_text(json.dumps(what, default=str))
        print(f"demo run {'FAILED: ' + result.crashed.splitlines()[0] if result.crashed else 'INTERRUPTED'}; "
              f"report: {where['markdown']}")
        return exitcodes.FAILURE if result.crashed else exitcodes.INTERRUPTED
    rc = exitcodes.OK
    paper_md = None
    if not args.skip_paper:
        print("\n== the paper's experiments (Tables 1-3)", flush=True)
        pa = argparse.ArgumentParser()
        add_paper_arguments(pa)
        pargs = pa.parse_args(["--report", str(reports / "paper")])
        prc = run_paper(pargs)
        rc = rc or prc
        paper_md = reports / "paper" / "paper_tables.md"
    ev = summary.get("evaluation") or {}
    print("\n== headline")
    if "fused" in ev:
        f, lat = ev["fused"], ev["latency"]["capture_to_arrival_ms"]
        print(f"fused classification correct {_fmt_pct(f['fraction_correct'])} (recognition accuracy "
              f"{_fmt(f['recognition_accuracy'])}), detection rate {_fmt_pct(f['detection_rate'])}, localisation "
              f"error p50 {_fmt(f['localisation_p50_m'], ' m')}, identity switches {f['identity_switches']}, "
              f"capture->alert latency p50 {_fmt(lat['p50'], ' ms')} p99 {_fmt(lat['p99'], ' ms')}")
    else:
        f, lat = summary["fused"], summary["latency"]["alert"]
        print(f"fused classification accuracy {_fmt_pct(f['classification_accuracy'])}, detection rate "
              f"{_fmt_pct(f['detection_rate'])}, localisation error p50 {_fmt(f['localisation_error_m']['p50'], ' m')}, "
              f"identity switches {f['identity_switches']}, capture->alert latency p50 {_fmt(lat['p50_ms'], ' ms')} "
              f"p99 {_fmt(lat['p99_ms'], ' ms')}")
    for m in summary["run"]["not_started"]:
        print(f"not started: {m}")
    from services.evaluation.zones_eval import zone_lines

    for line in zone_lines(summary.get("zones")):
        print(line)
    print(f"report: {where['markdown']} (map {where['map']})")
    if paper_md:
        print(f"paper tables: {paper_md}")
    print(f"total {time.monotonic() - t_start:.0f} s")
    headline.write_text(json.dumps({"fused": f, "latency_alert_ms": lat,
                                                                     "cpu": summary["run"]["cpu_share_of_one_core"]},
                                                                    default=str))
    return rc


if __name__ == "__main__":
    sys.exit(main())
