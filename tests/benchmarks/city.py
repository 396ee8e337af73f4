"""City benchmark: the single-site service beside 1, 2 and 4 shards on one detection stream.

The city of ``deploy/sites/city-small.toml`` (20 rooftops, 80 cameras at 5 fps, 20 radars at
2 Hz) with T random targets (detection-level sensors, :mod:`simulators.city_sensors`) for
D seconds, replayed in process (``_city_replay``: no Zenoh; the service's own ingest path on
a simulated clock) through

* **single**: the single-site fusion service over every sensor (the peer);
* **1 shard**: one shard owning every cell (the city layer's overhead on one core);
* **2 shards**: west/east, each fed only the sensors it subscribes to, exchanging states;
* **4 shards**: two per district (rendezvous hashing inside the district).

For each: CPU seconds per service, detections ingested per CPU second, sustained
detections/s of the city as measured arithmetic (stream detections / the busiest shard's
CPU seconds x stream seconds: each shard on its own core), border-crossing id continuity
and duplicated confirmed tracks (> 1 s) on the merged picture against the truth, and
distinct track ids alerted ``new``. Writes ``results/city.json`` and ``results/city.md``.

The real-process runs of ``uavfuse sim city`` whose reports were copied to
``results/city_sim*.json`` are summarised under the table.

Run: ``.venv/bin/python tests/benchmarks/city.py [--targets T] [--duration D] [--markdown-only]``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
import tomllib
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.city_config import validate_city
from services.city import city_eval
from services.city.cells import CellMap
from services.city.feed import city_targets
from services.city.ownership import assignment, home_shards
from tests.benchmarks._city_replay import T0_NS, make_stream, replay_shards, replay_single

CITY = ROOT / "deploy" / "sites" / "city-small.toml"
OUT = Path(__file__).resolve().parent / "results"


def city_with(n_shards: int):
    """The small city with 1, 2 or 4 shards (4: two per district)."""
    d = tomllib.loads(CITY.read_text())
    if n_shards == 4:
        d["shards"] = [{"id": f"shard-{dist}{k}", "district": dist} for dist in ("west", "east") for k in (1, 2)]
    return validate_city(d, str(CITY), CITY.parent)


def score(city, targets, res, duration_s: float, shard_ids) -> dict:
    truth_at = lambda ns: targets.positions((ns - T0_NS) * 1e-9)
    assigned = city_eval.assign_lists([(0, tl) for _, tl in res.lists], truth_at)
    owners = assignment(city.config.cells.ids(), shard_ids, home_shards(city))
    cm = CellMap(city.config.cells)
    series = {j: [] for j in range(len(targets.labels))}
    for k in range(int(duration_s * 10)):
        t = k * 0.1
        for j, c in enumerate(cm.cells_of(targets.positions(t))):
            series[j].append((T0_NS * 1e-9 + t, c, owners.get(c)))
    new_ids = {a.track_id for a in res.alerts if a.event == "new"}
    return {"crossings": city_eval.border_crossings(assigned, series), "duplicates": city_eval.duplicates(assigned),
            "new_alert_ids": len(new_ids)}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=50)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--markdown-only", action="store_true", help="rewrite results/city.md from results/city.json")
    args = ap.parse_args(argv)
    if args.markdown_only:
        (OUT / "city.md").write_text(markdown(json.loads((OUT / "city.json").read_text())))
        return 0
    load0 = os.getloadavg()
    base = city_with(2)
    targets = city_targets(base, args.targets, args.seed)
    stream = make_stream(base, targets, args.duration, args.seed + 1)
    total_det = sum(s[3] for s in stream)
    runs = {}
    two = [s.id for s in base.config.shards]
    single = replay_single(base, stream, args.duration)
    runs["single"] = {"cpu_s": single.cpu_s, "detections": single.detections, **score(base, targets, single, args.duration, two)}
    for n in (1, 2, 4):
        city = city_with(n if n != 1 else 2)
        ids = [s.id for s in city.config.shards][: n if n != 1 else 1]
        res = replay_shards(city, stream, args.duration, ids)
        runs[f"{n}_shard"] = {"cpu_s": res.cpu_s, "detections": res.detections, "renamed": res.renamed,
                              **score(base, targets, res, args.duration, two)}
        if n == 4:
            runs["4_shard"]["crossings_own_map"] = score(city, targets, res, args.duration, ids)["crossings"]
    for r in runs.values():
        busiest = max(r["cpu_s"].values())
        r["busiest_cpu_s"] = round(busiest, 2)
        r["city_detections_per_s"] = round(total_det / busiest, 1)   # each service on its own core
        r["cpu_s"] = {k: round(v, 2) for k, v in r["cpu_s"].items()}
    out = {"when": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), "load_before": load0,
           "load_after": os.getloadavg(), "targets": args.targets, "duration_s": args.duration,
           "stream_messages": len(stream), "stream_detections": total_det,
           "stream_detections_per_s": round(total_det / args.duration, 1), "runs": runs}
    OUT.mkdir(exist_ok=True)
    (OUT / "city.json").write_text(json.dumps(out, indent=2))
    (OUT / "city.md").write_text(markdown(out))
    print(markdown(out))
    return 0


def markdown(o: dict) -> str:
    head = (f"Load {o['load_before'][0]:.1f} before / {o['load_after'][0]:.1f} after (2 cores, shared). "
            f"`deploy/sites/city-small.toml` (20 rooftops, 100 sensors), {o['targets']} targets, "
            f"{o['duration_s']:.0f} s of detection-level sensors ({o['stream_messages']} messages, "
            f"{o['stream_detections']} detections, {o['stream_detections_per_s']} detections/s), replayed in process "
            "through each configuration (`tests/benchmarks/city.py`). *Sustained* = stream detections / the busiest "
            "service's CPU seconds (each service on its own core: arithmetic from the measured per-service cost, "
            "not a parallel run).")
    lines = [f"## City: sharded fusion beside the single-site service ({o['when']})", "", head, "",
             ("| run | CPU s per service | sustained detections/s | border crossings kept id | duplicates > 1 s "
              "| ids alerted new |"), "|---|---|---|---|---|---|"]
    for name, r in o["runs"].items():
        c = r["crossings"]
        kept = f"{c['kept_id']}/{c['crossings_tracked']} ({c['continuity_pct']} %)" if c["crossings_tracked"] else "-"
        cpu = ", ".join(f"{k} {v}" for k, v in r["cpu_s"].items())
        lines.append(f"| {name} | {cpu} | {r['city_detections_per_s']} | {kept} | {r['duplicates']['over_min']} | "
                     f"{r['new_alert_ids']} |")
    c4 = o["runs"]["4_shard"].get("crossings_own_map", {})
    tail = ("Crossings are counted on the 2-shard owner map (west/east) for every run, so every row scores the "
            "same crossings (the single-site service has no border: its figure is the tracker's own id keeping "
            "over them). On the 4-shard run's own map (borders inside the districts too): "
            f"{c4.get('kept_id')}/{c4.get('crossings_tracked')} ({c4.get('continuity_pct')} %).")
    return "\n".join([*lines, "", tail, *sim_paragraph()]) + "\n"


def sim_paragraph() -> list[str]:
    """The real-process runs (``uavfuse sim city`` reports copied to ``results/city_sim*.json``), if any."""
    out = []
    for path in sorted(OUT.glob("city_sim*.json")):
        try:
            out += _sim_lines(json.loads(path.read_text()), path.name)
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return out


def _sim_lines(r: dict, name: str) -> list[str]:
    c, t, ti, lat, d = r["crossings"], r.get("takeover", {}), r.get("takeover_ids", {}), r["alert_latency"], r["duplicates"]
    per = {**r.get("per_shard", {})}
    v = r.get("victim_before_kill")
    shard_load = "; ".join(f"{s}: {p['subscribed_sensors']} sensors, {p['detections']} detections, {p['cpu_s']} CPU s"
                           for s, p in per.items())
    if v:
        shard_load += (f"; {v.get('shard')} before it was killed: {v.get('subscribed_sensors')} sensors, "
                       f"{v.get('detections')} detections, {v.get('cpu_s')} CPU s")
    return ["", (f"Real processes ({name}: `uavfuse sim city --targets {r['targets']} --duration {r['duration_s']:.0f} "
                 f"--kill-shard-at {t.get('at_s')}`, load {r['load_before'][0]:.1f} -> {r['load_after'][0]:.1f}): "
                 f"{r['processes']}. Border crossings kept id {c['kept_id']}/{c['crossings_tracked']} "
                 f"({c['continuity_pct']} %; {c['untracked']} untracked); duplicated confirmed tracks > 1 s: "
                 f"{d['over_min']} episodes (longest {d['longest_s']} s); shard {t.get('victim')} SIGKILLed: its cells "
                 f"served again after {t.get('cells_served_again_s')} s, ids kept by {ti.get('kept_id')}/"
                 f"{ti.get('targets_tracked')} of the targets in them; capture -> city alert "
                 f"({' and '.join(r.get('alert_latency_events') or ['every alert, lost included'])}) p50 {lat.get('p50_ms')} ms, "
                 f"p99 {lat.get('p99_ms')} ms ({lat.get('count')} alerts; `uavfuse alerts` replayed "
                 f"{r['alerts_cli'].get('alert_ids')} from the picture's history); per shard: {shard_load}; "
                 f"sensor feed {r['feed']['messages']} messages, {r['feed']['detections']} detections.")]


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
