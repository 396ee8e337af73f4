"""``uavfuse sim city``: a whole city on this machine, as separate processes, with a JSON report.

Real processes, all over TCP on loopback: the core router, one router per district (peered
with the core), one ``uavfuse city shard`` per shard (``--shards N``: the first N of the
city file), the city picture, and one ``uavfuse city feed`` standing in for every rooftop
sensor at detection level (synthetic: :mod:`simulators.city_sensors`). This process only
watches the picture (tracks, alerts, status) as an operator would, optionally SIGKILLs the
last shard (``--kill-shard-at S``) and times until its cells are served again, and scores
the run against the scenario's truth (:mod:`services.city.city_eval`).

The run's city file is a copy with free ports (``<out>/city-run.toml``); logs are
``<out>/<process>.log``; the report ``--report`` (default ``<out>/city-report.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable
from common.city_config import load_city
from common.codec import WireError, decode
from common.messages import Alert, TrackList
from services.city import city_eval, city_keys
from services.city.feed import city_targets
from services.city.ownership import assignment, home_shards
from services.city.startup import city_or_none

ROOT = Path(__file__).resolve().parents[2]
# SIGTERM -> SIGKILL. A shard has twice taken over 10 s to exit in a clean-clone CI run (cause not
# found; never seen here); the report's ``stop_s`` says how long each process took.
STOP_GRACE_S = 20.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--city", default=str(ROOT / "deploy" / "sites" / "city-small.toml"))
    p.add_argument("--targets", type=int, default=50)
    p.add_argument("--targets-file", default=None, help="fixed targets (JSON, see 'uavfuse city feed')")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--duration", type=float, default=40.0, help="seconds the sensors publish")
    p.add_argument("--shards", type=int, default=None, help="run the first N shards (default all)")
    p.add_argument("--kill-shard-at", type=float, default=None, metavar="S",
                   help="SIGKILL the last shard S seconds into the run; time until its cells are served again")
    p.add_argument("--out", default=str(ROOT / "reports" / "city"), help="folder for logs and the run's city file")
    p.add_argument("--report", default=None, help="JSON report path (default <out>/city-report.json)")
    p.add_argument("--startup-timeout", type=float, default=90.0)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_run_city(city, path: Path, out: Path) -> Path:
    """A copy of the city file with free loopback ports and the site file by absolute path."""
    text = path.read_text()
    for ep in [city.config.city.core_router, *(d.router for d in city.config.districts)]:
        text = text.replace(f'"{ep}"', f'"tcp/127.0.0.1:{_free_port()}"')
    text = re.sub(r'(?m)^site = ".*"$', f'site = "{city.site_path.resolve()}"', text)
    dst = out / "city-run.toml"
    dst.write_text(text)
    return dst


def _cpu_s(pid: int) -> float:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


class Procs:
    """The run's child processes (each its own log file), stopped in reverse order."""

    def __init__(self, out: Path):
        self.out, self.items = out, []
        self.stop_s: dict[str, float] = {}  # seconds each took to exit after its SIGTERM (stop())

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = open(self.out / f"{name}.log", "w")  # noqa: SIM115 -- closed by stop(), after the process
        p = subprocess.Popen([sys.executable, "-m", "services.cli", *args], cwd=ROOT, stdout=log,
                             stderr=subprocess.STDOUT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        self.items.append((name, p, log))
        return p

    def stop(self, grace_s: float = STOP_GRACE_S) -> dict[str, int | None]:
        """SIGTERM the services first and the routers after them (a shard closing its Zenoh
        session while its router is going away could take over 10 s); SIGKILL after ``grace_s``.
        ``stop_s`` then holds how long each took to exit after its SIGTERM."""
        codes = {}
        for routers in (False, True):
            batch = [it for it in reversed(self.items) if ("router" in it[0]) == routers]
            t0 = time.monotonic()
            for _, p, _ in batch:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for name, p, log in batch:
                try:
                    codes[name] = p.wait(max(0.0, grace_s - (time.monotonic() - t0)))
                except subprocess.TimeoutExpired:
                    p.kill()
                    codes[name] = p.wait()
                self.stop_s[name] = round(time.monotonic() - t0, 2)
                log.close()
        return codes


def _wait(pred, timeout_s: float, step_s: float = 0.1) -> float | None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return time.monotonic() - t0
        time.sleep(step_s)
    return None


def _status(bus: Bus, key: str) -> dict:
    for r in bus.query(key, 2.0):
        try:
            return json.loads(r.payload)
        except ValueError:
            pass
    return {}


def _alerts_cli(city) -> dict:
    """The operators' ``uavfuse alerts`` (unchanged, on the city's site file) replaying the picture's history."""
    cmd = [sys.executable, "-m", "services.cli", "alerts", "--site", str(city.site_path), "--connect",
           city.config.city.core_router, "--since", "1h", "--duration", "1s", "--json"]
    try:
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60, check=False,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    except subprocess.TimeoutExpired:
        return {"exit": None, "alerts": None}
    rows = [json.loads(x) for x in p.stdout.splitlines() if x.startswith("{")]
    return {"exit": p.returncode, "alerts": len(rows), "ids": sorted({r.get("alert_id") for r in rows})}


def run(args: argparse.Namespace) -> int:
    city = city_or_none(args.city)
    if city is None:
        return exitcodes.BAD_CONFIG
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    run_path = write_run_city(city, Path(args.city), out)
    city = load_city(run_path)
    name = city.name
    shards = [s.id for s in city.config.shards][: args.shards or None]
    procs = Procs(out)
    report: dict = {"city": name, "shards": shards, "targets": args.targets, "duration_s": args.duration,
                    "processes": "real: core router, district routers, shards, city picture, one sensor feed "
                                 "(all 100 sensors at detection level, synthetic); TCP on loopback",
                    "load_before": os.getloadavg()}
    try:
        procs.start("core-router", "city", "router", "--city", str(run_path), "--core")
        time.sleep(1.0)
        for d in city.config.districts:
            procs.start(f"router-{d.id}", "city", "router", "--city", str(run_path), "--district", d.id)
        time.sleep(1.0)
        shard_procs = {s: procs.start(s, "city", "shard", "--city", str(run_path), "--shard", s) for s in shards}
        procs.start("picture", "city", "picture", "--city", str(run_path), "--history-db",
                    str(out / "city-history.sqlite"))
        mon = city.site.bus.model_copy(update={"connect": [city.config.city.core_router], "mode": "client",
                                               "connect_timeout_ms": 30_000})
        with Bus(mon) as bus:
            lists, alerts = [], []
            tr_in = bus.subscribe(keys.fusion(name, "tracks"), capacity=8192)
            al_in = bus.subscribe(keys.fusion(name, "alerts"), capacity=65536)
            want = {city_keys.shard(name, s) for s in shards} | {keys.fusion(name, "service")}
            up_s = _wait(lambda: want <= set(bus.alive(f"uavfuse/{name}/**")), args.startup_timeout, 0.5)
            if up_s is None:
                print("city did not come up (see the logs in " + str(out) + ")", file=sys.stderr)
                return exitcodes.FAILURE
            report["startup_s"] = round(up_s, 2)
            t0_ns = time.time_ns()
            feed = procs.start("feed", "city", "feed", "--city", str(run_path), "--targets", str(args.targets),
                               "--seed", str(args.seed), "--t0-ns", str(t0_ns), "--duration", str(args.duration),
                               "--summary", str(out / "feed.json"),
                               *(["--targets-file", args.targets_file] if args.targets_file else []))
            killed_at_s = None
            while feed.poll() is None:
                lists += [(r.arrival_ns, r.payload) for r in tr_in.drain()]
                alerts += [r.payload for r in al_in.drain()]
                t_run = (time.time_ns() - t0_ns) * 1e-9
                if args.kill_shard_at is not None and killed_at_s is None and t_run >= args.kill_shard_at:
                    victim = shards[-1]
                    report["victim_before_kill"] = {**_status(bus, city_keys.shard_topic(name, victim, "status")),
                                                    "cpu_s": round(_cpu_s(shard_procs[victim].pid), 2)}
                    shard_procs[victim].send_signal(signal.SIGKILL)
                    killed_at_s = t_run
                    k0 = time.monotonic()

                    def served(v=victim):
                        st = _status(bus, keys.fusion(name, "status"))
                        return st.get("cells") and not st.get("unserved") and v not in st["cells"].values()
                    took = _wait(served, 10.0, 0.05)
                    report["takeover"] = {"victim": victim, "at_s": round(killed_at_s, 2),
                                          "cells_served_again_s": None if took is None else round(time.monotonic() - k0, 3)}
                time.sleep(0.05)
            time.sleep(1.0)
            lists += [(r.arrival_ns, r.payload) for r in tr_in.drain()]
            alerts += [r.payload for r in al_in.drain()]
            report["picture_status"] = _status(bus, keys.fusion(name, "status"))
            report["shard_status"] = {s: _status(bus, city_keys.shard_topic(name, s, "status")) for s in shards
                                      if shard_procs[s].poll() is None}
            report["alerts_cli"] = _alerts_cli(city)
        report["cpu_s"] = {n: round(_cpu_s(p.pid), 2) for n, p, _ in procs.items}
        report["load_after"] = os.getloadavg()
    except BusUnavailable as err:
        print(f"bus unavailable: {err}", file=sys.stderr)
        return exitcodes.BUS_UNAVAILABLE
    finally:
        report["exit_codes"] = procs.stop()
        report["stop_s"] = procs.stop_s
    report.update(score(city, args, t0_ns, lists, alerts, shards, killed_at_s))
    cli = report.get("alerts_cli", {})
    if cli.get("ids") is not None:  # every alert the operator saw live is in the history the CLI replays
        cli["missing_from_history"] = len(set(report["alerts"]["ids"]) - set(cli["ids"]))
        cli["alert_ids"] = len(cli.pop("ids"))
    report["alerts"]["ids"] = len(report["alerts"]["ids"])
    report["per_shard"] = {s: {"cells": len(st.get("cells", [])), "subscribed_sensors": st.get("subscribed_sensors"),
                               "detections": st.get("detections"), "cpu_s": report["cpu_s"].get(s),
                               "detections_per_cpu_s": round(st.get("detections", 0) / report["cpu_s"][s], 1)
                               if report["cpu_s"].get(s) else None,
                               "renamed": st.get("renamed"), "imported": st.get("imported"),
                               "tracks": st.get("tracks"), "owned_tracks": st.get("owned_tracks")}
                           for s, st in report["shard_status"].items()}
    try:
        report["feed"] = json.loads((out / "feed.json").read_text())
    except (OSError, ValueError):
        report["feed"] = None
    path = Path(args.report or out / "city-report.json")
    path.write_text(json.dumps(report, indent=2, default=str))
    print(json.dumps({k: report.get(k) for k in ("crossings", "duplicates", "takeover", "takeover_ids", "alert_latency", "alerts",
                                                 "per_shard")},
                     default=str))
    print(f"report: {path}")
    return exitcodes.OK


def score(city, args, t0_ns: int, lists, alerts, shards, killed_at_s) -> dict:
    """The report's evaluation part (truth recomputed from the scenario's seed)."""
    targets = city_targets(city, args.targets, args.seed, args.targets_file)
    decoded = []
    for arr, payload in lists:
        try:
            decoded.append((arr, decode(payload, TrackList)))
        except WireError:
            pass
    truth_at = lambda stamp_ns: targets.positions((stamp_ns - t0_ns) * 1e-9)
    assigned = city_eval.assign_lists(decoded, truth_at)
    cells, home = city.config.cells.ids(), home_shards(city)
    owners_all = assignment(cells, shards, home)
    owners_less = assignment(cells, shards[:-1], home)
    from services.city.cells import CellMap

    cm = CellMap(city.config.cells)
    series: dict[int, list] = {j: [] for j in range(len(targets.labels))}
    for t in np.arange(0.0, args.duration, 0.1):
        P = targets.positions(t)
        owners = owners_less if killed_at_s is not None and t >= killed_at_s else owners_all
        for j, c in enumerate(cm.cells_of(P)):
            series[j].append((t0_ns * 1e-9 + t, c, owners.get(c)))
    lat, news, seen = [], {}, set()
    for payload in alerts:
        try:
            a = decode(payload, Alert)
        except WireError:
            continue
        seen.add(a.alert_id)
        if a.event in ("new", "update"):  # as the site's scoring: 'lost' is raised seconds after the last capture
            lat.append((a.published_ns - a.stamp_ns) / 1e6)
        if a.event == "new":
            news[a.track_id] = news.get(a.track_id, 0) + 1
    extra = {}
    if killed_at_s is not None:
        victim_cells = {c for c, s in owners_all.items() if s == shards[-1]}
        inside = [j for j, c in enumerate(cm.cells_of(targets.positions(killed_at_s))) if c in victim_cells]
        extra["takeover_ids"] = city_eval.takeover_continuity(assigned, inside, t0_ns * 1e-9 + killed_at_s)
    changes: dict[int, list] = {}
    for t_s, got, _ in assigned:
        for j, tid in got.items():
            seq = changes.setdefault(j, [])
            if not seq or seq[-1][1] != tid:
                seq.append((round(t_s - t0_ns * 1e-9, 2), tid))
    extra["id_changes"] = {j: v for j, v in list(changes.items())[:60]}
    return {**extra, "crossings": city_eval.border_crossings(assigned, series),
            "duplicates": city_eval.duplicates(assigned), "alert_latency": city_eval.percentiles(lat),
            "alert_latency_events": ["new", "update"],
            "alerts": {"received": len(seen), "ids": sorted(seen), "tracks_with_new": len(news),
                       "tracks_with_two_new": sum(v > 1 for v in news.values())},
            "track_lists": len(decoded)}
