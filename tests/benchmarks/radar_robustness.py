"""Radar robustness benchmark: accuracy and calibration per class, motion state and SNR; flash rates.

On the held-out splits of :mod:`services.radar_training.splits` -- ``grid`` (seed 2: half on
the two sites' radars, half on random radars; motion states, clutter scenes, a second
target in the same or adjacent range bin for a fifth of the dwells, rooftop multipath for
0.3) and ``held_out_radar`` (seed 3, a radar configuration the training never draws) --
neither of which the training recipe loads or tunes on:

* accuracy as reported (the calibrated model's scores at every SNR; uniform below a
  site's operator floor counts as wrong) per class, motion state and SNR band, overall
  at >= 10 dB and at 5-10 dB, and for the crowded, multipath and clutter-scene dwells;
* expected calibration error (top label, 10 bins) per SNR band;
* curves over SNR per class and motion state (JSON, and a PNG under ``reports/radar/``);
* radial velocity error of hovering and drifting targets;
* published flash rates of rotorcraft at >= 15 dB: within 3 % of a true rotor's rate,
  octave errors (within 3 % of 1/3, 1/2, 2 or 3 times a true rate and not of one), null;
  birds published with a flash rate; birds' wingbeat estimates (published or null).

Run: ``.venv/bin/python tests/benchmarks/radar_robustness.py [--grid FILE.pkl] [--held-out FILE.pkl]``
(a missing file is simulated and written). Writes ``tests/benchmarks/results/radar_robustness.{json,md}``
and ``reports/radar/robustness_curves.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
from pathlib import Path
from types import SimpleNamespace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import load_site
from services.radar.classifier import RADAR_CLASSES, Classifier, feature_vector, gated_scores
from services.radar.microdoppler import FLASH_MIN_CONFIDENCE
from services.radar_training.calibration import expected_calibration_error
from tests.benchmarks._radar_curves import draw_curves, snr_curves

BANDS = [(5, 10), (10, 15), (15, 20), (20, 25), (25, np.inf)]
MOTIONS = ("hover", "drift", "slow", "cruise", "fast")
RESULTS = ROOT / "tests" / "benchmarks" / "results"
REPORTS = ROOT / "reports" / "radar"


def _gates() -> dict[str, float]:
    """The operator floor per radar id (random radars copy the demo west-radar's settings)."""
    sp = load_site(ROOT / "deploy" / "sites" / "paper.toml")
    sd = load_site(ROOT / "deploy" / "sites" / "demo.toml")
    return {"rad0": sp.radar("rad0").detection.microdoppler_min_snr_db,
            "*": sd.radar("west-radar").detection.microdoppler_min_snr_db}


def _predict(samples, clf, gates):
    det = [s for s in samples if s.detected]
    X = np.stack([feature_vector(SimpleNamespace(**s.raw), s.raw["snr_db"]) for s in det])
    snr = np.array([s.snr_db for s in det])
    floor = np.array([gates.get(s.radar_id, gates["*"]) for s in det])
    P = np.empty((len(det), len(clf.classes)))
    for g in np.unique(floor):
        m = floor == g
        P[m] = gated_scores(clf, X[m], snr[m], float(g))
    pred = np.where(snr >= floor, P.argmax(axis=1), -1)
    return det, snr, P, pred


def _acc(m, pred, y):
    return (round(float((pred[m] == y[m]).mean()), 3), int(m.sum())) if m.any() else (None, 0)


def _flash(det, snr, pred):
    """Published flash rates of rotorcraft at >= 15 dB against the truth; birds published with one."""
    ok = octave = null = n = 0
    for s, sn, p in zip(det, snr, pred):
        if s.cls == "bird" or sn < 15:
            continue
        n += 1
        pub = s.flash_hz if (s.flash_hz is not None and s.raw["flash_confidence"] >= FLASH_MIN_CONFIDENCE
                             and p != RADAR_CLASSES.index("bird")) else None
        if pub is None:
            null += 1
        elif min(abs(pub - f) / f for f in s.true_flash_hz) < 0.03:
            ok += 1
        elif any(abs(pub - m * f) / (m * f) < 0.03 for f in s.true_flash_hz for m in (1 / 3, 0.5, 2.0, 3.0)):
            octave += 1
    birds = [(s, p) for s, sn, p in zip(det, snr, pred) if s.cls == "bird" and sn >= 15]
    bird_flash = sum(1 for s, p in birds if p != RADAR_CLASSES.index("bird") and s.flash_hz is not None
                     and s.raw["flash_confidence"] >= FLASH_MIN_CONFIDENCE)
    wb = [s for s, _ in birds if s.wingbeat_hz is not None]
    wb_ok = sum(1 for s in wb if s.true_wingbeat_hz and abs(s.wingbeat_hz - s.true_wingbeat_hz) < 0.1 * s.true_wingbeat_hz)
    return {"n_rotorcraft_snr_ge_15": n, "within_3pct": round(ok / max(n, 1), 4),
            "octave_errors": round(octave / max(n, 1), 4), "null": round(null / max(n, 1), 4),
            "other_wrong": round((n - ok - octave - null) / max(n, 1), 4),
            "birds_snr_ge_15": len(birds), "birds_published_with_a_flash_rate": bird_flash,
            "birds_with_a_wingbeat": len(wb), "wingbeat_within_10pct": wb_ok}


def _ece_floor(P: np.ndarray, draws: int = 400) -> float | None:
    """Median ECE of scores that are calibrated exactly, on these dwells: labels drawn from the scores
    themselves (fixed seed). What ECE the band's dwell count allows at best: its sampling floor."""
    if not len(P):
        return None
    rng = np.random.default_rng(0)
    cum = np.cumsum(P / P.sum(axis=1, keepdims=True), axis=1)
    return round(float(np.median([expected_calibration_error(P, (rng.random((len(P), 1)) > cum).sum(axis=1))
                                  for _ in range(draws)])), 4)


def evaluate(samples, clf, gates) -> dict:
    det, snr, P, pred = _predict(samples, clf, gates)
    y = np.array([RADAR_CLASSES.index(s.cls) for s in det])
    motion = np.array([s.motion for s in det])
    crowd = np.array([bool(s.crowd) for s in det])
    multipath = np.array([s.multipath for s in det])
    scene = np.array([s.clutter_scene for s in det])
    table = {}
    for c, cls in enumerate(RADAR_CLASSES):
        for mo in MOTIONS:
            row = {}
            for lo, hi in BANDS:
                row[f"[{lo}, {hi})"] = _acc((y == c) & (motion == mo) & (snr >= lo) & (snr < hi), pred, y)
            row[">=10"] = _acc((y == c) & (motion == mo) & (snr >= 10), pred, y)
            if row[">=10"][1] or row["[5, 10)"][1]:
                table[f"{cls}/{mo}"] = row
    ece, ece_floor = {}, {}
    for lo, hi in [(0, 5)] + BANDS:
        m = (snr >= lo) & (snr < hi)
        e = expected_calibration_error(P[m], y[m])
        ece[f"[{lo}, {hi})"] = (round(e, 4) if e is not None else None, int(m.sum()))
        ece_floor[f"[{lo}, {hi})"] = _ece_floor(P[m])
    slow = [s for s in det if s.motion in ("hover", "drift") and s.snr_db >= 10]
    vr_err = [abs(s.vr_mps - s.true_vr_mps) for s in slow]
    hi10 = snr >= 10
    groups = {"all": np.ones(len(det), bool), **{c: y == k for k, c in enumerate(RADAR_CLASSES)},
              **{mo: motion == mo for mo in MOTIONS}}
    right = pred == y
    return {"n": len(samples), "n_detected": len(det),
            "accuracy_snr_ge_10": _acc(hi10, pred, y), "accuracy_5_10": _acc((snr >= 5) & (snr < 10), pred, y),
            "per_class_snr_ge_10": {c: _acc((y == k) & hi10, pred, y) for k, c in enumerate(RADAR_CLASSES)},
            "per_motion_snr_ge_10": {mo: _acc((motion == mo) & hi10, pred, y) for mo in MOTIONS},
            "crowded_snr_ge_10": _acc(crowd & hi10, pred, y), "single_snr_ge_10": _acc(~crowd & hi10, pred, y),
            "multipath_snr_ge_10": _acc(multipath & hi10, pred, y),
            "clutter_scene_snr_ge_10": _acc(scene & hi10, pred, y),
            "ece_per_band": ece, "ece_all": round(expected_calibration_error(P, y), 4),
            "ece_floor_per_band": ece_floor,
            "per_class_motion_band": table, "flash": _flash(det, snr, pred),
            "curves": snr_curves(snr, right, P.max(axis=1), groups),
            "hover_drift_vr_err_median_mps": round(float(np.median(vr_err)), 3) if vr_err else None,
            "hover_drift_vr_within_0p5_mps": round(float(np.mean(np.array(vr_err) < 0.5)), 3) if vr_err else None}


def _md(res: dict) -> str:
    out = ["## Radar robustness (motion states, clutter scenes, crowded bins, multipath, random and unseen radars)\n"]
    for name, r in res.items():
        out.append(f"### {name}: {r['n']} dwells, {r['n_detected']} detected\n")
        out.append(f"Accuracy at SNR >= 10 dB **{r['accuracy_snr_ge_10'][0]}** (n={r['accuracy_snr_ge_10'][1]}), "
                   f"5-10 dB **{r['accuracy_5_10'][0]}** (n={r['accuracy_5_10'][1]}); per class at >= 10 dB "
                   f"{ {k: v[0] for k, v in r['per_class_snr_ge_10'].items()} }; per motion state "
                   f"{ {k: v[0] for k, v in r['per_motion_snr_ge_10'].items()} }. At >= 10 dB: one target in its "
                   f"bins {r['single_snr_ge_10'][0]} (n={r['single_snr_ge_10'][1]}), a second target within two "
                   f"bins {r['crowded_snr_ge_10'][0]} (n={r['crowded_snr_ge_10'][1]}), rooftop multipath "
                   f"{r['multipath_snr_ge_10'][0]} (n={r['multipath_snr_ge_10'][1]}), clutter scene "
                   f"{r['clutter_scene_snr_ge_10'][0]} (n={r['clutter_scene_snr_ge_10'][1]}). Hover/drift radial "
                   f"velocity error median {r['hover_drift_vr_err_median_mps']} m/s, within 0.5 m/s "
                   f"{r['hover_drift_vr_within_0p5_mps']}.\n")
        out.append("Expected calibration error (top label, 10 bins) per SNR band: " + ", ".join(
            f"{k} dB {v[0]} (n={v[1]})" for k, v in r["ece_per_band"].items()) + f"; all {r['ece_all']}. "
            "Sampling floor (median ECE of exactly calibrated scores on the same dwells): " + ", ".join(
            f"{k} {v}" for k, v in r["ece_floor_per_band"].items()) + ".\n")
        f = r["flash"]
        out.append(f"Flash rate, rotorcraft at >= 15 dB (n={f['n_rotorcraft_snr_ge_15']}): within 3 % "
                   f"**{f['within_3pct']}**, octave errors **{f['octave_errors']}**, null {f['null']}, other "
                   f"{f['other_wrong']}; birds at >= 15 dB published with a flash rate: "
                   f"{f['birds_published_with_a_flash_rate']} of {f['birds_snr_ge_15']}; with a wingbeat: "
                   f"{f['birds_with_a_wingbeat']} ({f['wingbeat_within_10pct']} within 10 %).\n")
        cols = [f"[{lo}, {hi})" for lo, hi in BANDS] + [">=10"]
        out.append("| class/motion | " + " | ".join(f"{c} dB" for c in cols) + " |\n|---|" + "---|" * len(cols))
        for k, row in r["per_class_motion_band"].items():
            out.append(f"| {k} | " + " | ".join("-" if row[c][1] == 0 else f"{row[c][0]} ({row[c][1]})"
                                                for c in cols) + " |")
        c = r["curves"]
        out.append("\nAccuracy over SNR (bin centre, dB; n per bin in the `all` row):\n")
        out.append("| group | " + " | ".join(f"{m:g}" for m in c["all"]["snr_mid_db"]) + " |\n|---|"
                   + "---|" * len(c["all"]["snr_mid_db"]))
        for g, v in c.items():
            out.append(f"| {g} | " + " | ".join("-" if a is None else f"{a}" + (f" ({n})" if g == "all" else "")
                                               for a, n in zip(v["accuracy"], v["n"])) + " |")
        out.append("| mean top score (all) | " + " | ".join("-" if a is None else f"{a}"
                                                          for a in c["all"]["confidence"]) + " |")
        out.append("")
    return "\n".join(out) + "\n"


def _load(path: str, split: str) -> list:
    p = Path(path)
    if p.exists():
        return pickle.loads(p.read_bytes())
    from services.radar_training.splits import make_split

    samples = make_split(split)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(pickle.dumps(samples))
    return samples


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--grid", default=str(ROOT / "runs" / "radar" / "grid.pkl"))
    ap.add_argument("--held-out", default=str(ROOT / "runs" / "radar" / "held_out_radar.pkl"))
    args = ap.parse_args()
    clf, gates = Classifier(), _gates()
    res = {"held-out grid (seed 2; site and random radars)": evaluate(_load(args.grid, "grid"), clf, gates),
           "radar never trained on (35 GHz, 0.5 m bins, 2 channels; seed 3)":
               evaluate(_load(args.held_out, "held_out_radar"), clf, gates)}
    RESULTS.mkdir(parents=True, exist_ok=True)
    REPORTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "radar_robustness.json").write_text(json.dumps(res, indent=2) + "\n")
    (RESULTS / "radar_robustness.md").write_text(_md(res))
    grid = next(iter(res.values()))
    draw_curves(grid["curves"], RADAR_CLASSES, MOTIONS, str(REPORTS / "robustness_curves.png"),
                "held-out grid")
    print(_md(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
