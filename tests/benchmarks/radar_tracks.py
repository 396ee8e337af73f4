"""Radar class of a track over dwells: per-dwell and per-track accuracy through fusion's class belief.

Held-out simulated tracks (seed 5, a seed no classifier split uses; half on the demo's
west-radar, half on random radars of :mod:`services.radar_training.radars`): each a target of
one class and motion state drawn by :func:`services.radar_training.dataset.draw_world`
(clutter scene, second target, roof multipath as in the splits), observed for 10
consecutive dwells at the radar's dwell rate. Each dwell goes through the agent's chain
(:func:`services.radar.chain.process_dwell`, the clutter map carried from dwell to dwell),
the detection at the target's range is turned into the wire's score map and fed to the
fusion service's own class belief through its public API
(:func:`services.fusion.observations.scores_vector`, :class:`services.fusion.classification.SensorFusion`
with the site's rule, :class:`services.fusion.classification.ClassBelief` with the site's
settings and fusion's default label hysteresis). Reported:

* per-dwell accuracy (argmax of the reported scores; uniform scores count as wrong);
* per-track accuracy of the belief's label after 5 and after 10 dwells ("unknown" is wrong),
  overall, over the tracks detected in at least one dwell (the others are below the
  detection floor throughout: no class to give), per class, per motion state and per band
  of the track's median SNR;
* time to a correct class: capture time from the first dwell to the first dwell whose
  label is the true class (median and 90th percentile over tracks that get there).

Run: ``.venv/bin/python tests/benchmarks/radar_tracks.py [--per-combo 5]``. Writes
``tests/benchmarks/results/radar_tracks.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import load_site
from services.fusion.classification import ClassBelief, SensorFusion
from services.fusion.observations import scores_vector
from services.fusion.tracker import TrackerParams
from services.radar.chain import process_dwell
from services.radar.classifier import RADAR_CLASSES, Classifier
from services.radar.dwell_check import check_dwell
from services.radar_training.dataset import BIRD_MOTIONS, MOTIONS, draw_world
from services.radar_training.radars import draw_radar
from services.radar_training.splits import TRACKS_SEED
from simulators.radar_echo import dwell_message, synthesize_dwell

SEED = TRACKS_SEED
N_DWELLS = 10
SNR_BANDS = [(-np.inf, 10), (10, 20), (20, np.inf)]
RESULTS = ROOT / "tests" / "benchmarks" / "results"


def run_track(site, radar, rng, cls: str, motion: str, clf: Classifier) -> dict:
    """One track: 10 dwells through the chain and fusion's class belief; its per-dwell record."""
    w = draw_world(site, radar, rng, cls, motion=motion)
    geom, wf = w.geom, radar.waveform
    bw = (np.radians(radar.link.beamwidth_az_deg), np.radians(radar.link.beamwidth_el_deg))
    fusion = SensorFusion(site.fusion.rule)
    tp = TrackerParams()
    belief = ClassBelief(site.fusion.classification, tp.label_margin, tp.label_sustain_s,
                         site.fusion.alerts.min_confidence)
    cmap = None
    st = w.states[0]
    dwells = []
    for i in range(N_DWELLS):
        t0 = i / radar.dwell_rate_hz
        stamp_ns = round(t0 * 1e9) + 1
        x = synthesize_dwell(radar, geom, w.states, t0, rng, scene=w.scene, multipath=w.multipath)
        res = process_dwell(check_dwell(dwell_message(radar, geom, x, stamp_ns, i)), radar.detection, clf, *bw,
                            clutter_map=cmap)
        cmap = res.clutter_map
        mid = np.asarray(st.p_enu_m) + np.asarray(st.v_enu_mps) * (t0 + 0.5 * wf.dwell_s)
        r_mid = float(geom.enu_to_rae(mid)[0][0])
        near = [t for t in res.targets if abs(t.detection.range_m - r_mid) <= 2.5 * wf.range_bin_m]
        rec = {"t_s": t0, "detected": bool(near), "snr_db": None, "dwell_label": None}
        if near:
            t = max(near, key=lambda t: t.detection.snr_db)
            rec["snr_db"] = t.detection.snr_db
            flat = max(t.class_scores.values()) - min(t.class_scores.values()) < 1e-6
            rec["dwell_label"] = None if flat else t.label
            vec = scores_vector(t.class_scores)
            if vec is not None:
                fused = fusion.fuse({radar.id: vec}, {radar.id: "radar"})
                if fused is not None:
                    belief.update(fused, stamp_ns)
        rec["track_label"] = belief.label
        dwells.append(rec)
    return {"cls": cls, "motion": motion, "radar": radar.id, "dwells": dwells}


def simulate(per_combo: int) -> list[dict]:
    sd = load_site(ROOT / "deploy" / "sites" / "demo.toml")
    base = sd.radar("west-radar")
    clf = Classifier()
    rng = np.random.default_rng(SEED)
    tracks = []
    for cls in RADAR_CLASSES:
        for motion in (BIRD_MOTIONS if cls == "bird" else tuple(MOTIONS)):
            for k in range(per_combo):
                radar = draw_radar(base, rng) if k % 2 else base
                tracks.append(run_track(sd, radar, rng, cls, motion, clf))
    return tracks


def _share(xs) -> tuple[float | None, int]:
    xs = list(xs)
    return (round(float(np.mean(xs)), 3), len(xs)) if xs else (None, 0)


def summarise(tracks: list[dict]) -> dict:
    def after(tr, n):
        return tr["dwells"][n - 1]["track_label"] == tr["cls"]

    def med_snr(tr):
        s = [d["snr_db"] for d in tr["dwells"] if d["snr_db"] is not None]
        return float(np.median(s)) if s else -np.inf

    dw = [(d, tr["cls"]) for tr in tracks for d in tr["dwells"] if d["detected"]]
    ttc = []
    for tr in tracks:
        hit = [d["t_s"] for d in tr["dwells"] if d["track_label"] == tr["cls"]]
        if hit:
            ttc.append(hit[0] - tr["dwells"][0]["t_s"])
    seen = [t for t in tracks if any(d["detected"] for d in t["dwells"])]  # a track fusion can hold at all
    groups = {"all": tracks, "detected in at least one dwell": seen,
              **{c: [t for t in tracks if t["cls"] == c] for c in RADAR_CLASSES},
              **{m: [t for t in tracks if t["motion"] == m] for m in MOTIONS}}
    for lo, hi in SNR_BANDS:
        groups[f"median SNR [{lo}, {hi}) dB"] = [t for t in tracks if lo <= med_snr(t) < hi]
    return {"n_tracks": len(tracks), "n_dwells": len(tracks) * N_DWELLS,
            "detected_dwells": len(dw), "per_dwell_accuracy": _share(d["dwell_label"] == c for d, c in dw),
            "groups": {g: {"after_5": _share(after(t, 5) for t in ts), "after_10": _share(after(t, 10) for t in ts)}
                       for g, ts in groups.items()},
            "time_to_correct_s": {"reached": len(ttc), "median": round(float(np.median(ttc)), 2) if ttc else None,
                                  "p90": round(float(np.percentile(ttc, 90)), 2) if ttc else None}}


def _md(s: dict) -> str:
    out = ["## Radar class of a track over dwells (through fusion's class belief)\n",
           (f"{s['n_tracks']} held-out tracks (seed {SEED}) x {N_DWELLS} dwells; {s['detected_dwells']} dwells "
           f"detected at the target. Per-dwell accuracy **{s['per_dwell_accuracy'][0]}**; time from the first dwell "
           f"to the first correct track label: median {s['time_to_correct_s']['median']} s, p90 "
           f"{s['time_to_correct_s']['p90']} s ({s['time_to_correct_s']['reached']} of {s['n_tracks']} tracks get "
           f"there).\n"), "| tracks | n | label correct after 5 dwells | after 10 dwells |", "|---|---|---|---|"]
    for g, v in s["groups"].items():
        if v["after_5"][1]:
            out.append(f"| {g} | {v['after_5'][1]} | {v['after_5'][0]} | {v['after_10'][0]} |")
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-combo", type=int, default=5, help="tracks per class and motion state")
    ap.add_argument("--from-json", action="store_true", help="summarise the tracks of the last run's JSON again")
    args = ap.parse_args()
    tracks = (json.loads((RESULTS / "radar_tracks.json").read_text())["tracks"] if args.from_json
              else simulate(args.per_combo))
    s = summarise(tracks)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "radar_tracks.json").write_text(json.dumps({"summary": s, "tracks": tracks}, indent=1) + "\n")
    (RESULTS / "radar_tracks.md").write_text(_md(s))
    print(_md(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
