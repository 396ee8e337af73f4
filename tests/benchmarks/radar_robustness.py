"""Radar robustness benchmark: class accuracy per class, motion state and SNR band; flash rates.

On held-out simulated dwells from :func:`services.radar_training.dataset.make_dataset`
(seed 2: half on the two sites' radars, half on random radars of
:mod:`services.radar_training.radars`; 70 % with a ground-clutter scene of buildings and
wind-blown trees) and on a radar configuration the training never draws
(:func:`services.radar_training.radars.held_out_radar`, seed 3):

* accuracy as reported (uniform below the micro-Doppler gate counts as wrong) per class,
  motion state (hover, drift, slow, cruise, fast) and SNR band, and overall at >= 10 dB;
* radial velocity error of hovering and drifting targets;
* published flash rates of rotorcraft at >= 15 dB: within 3 % of a true rotor's rate,
  octave errors (within 3 % of 1/3, 1/2, 2 or 3 times a true rate and not of one), null;
* birds published with a flash rate (should be none: a bird's wingbeat has its own field).

Run: ``.venv/bin/python tests/benchmarks/radar_robustness.py [--cache FILE.pkl] [--n 900]``.
Writes ``tests/benchmarks/results/radar_robustness.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import load_site
from services.radar.classifier import FEATURE_NAMES, RADAR_CLASSES, Classifier, gated_scores
from services.radar.microdoppler import FLASH_MIN_CONFIDENCE

BANDS = [(5, 10), (10, 15), (15, 20), (20, 25), (25, np.inf)]
MOTIONS = ("hover", "drift", "slow", "cruise", "fast")
RESULTS = ROOT / "tests" / "benchmarks" / "results"
GATE_DB = 8.0  # the sites' micro-Doppler gate (random radars copy the demo radar's settings)
I_CONF = FEATURE_NAMES.index("flash_confidence")


def _predict(samples, clf):
    det = [s for s in samples if s.detected]
    X = np.stack([s.features for s in det])
    snr = np.array([s.snr_db for s in det])
    P = gated_scores(clf, X, snr, GATE_DB)
    pred = np.where(snr >= GATE_DB, P.argmax(axis=1), -1)
    return det, snr, pred


def _acc(m, pred, y):
    return (round(float((pred[m] == y[m]).mean()), 3), int(m.sum())) if m.any() else (None, 0)


def _flash(det, snr, pred):
    """Published flash rates of rotorcraft at >= 15 dB against the truth; birds published with one."""
    ok = octave = null = n = 0
    for s, sn, p in zip(det, snr, pred):
        if s.cls == "bird" or sn < 15:
            continue
        n += 1
        pub = s.flash_hz if (s.flash_hz is not None and s.features[I_CONF] >= FLASH_MIN_CONFIDENCE
                             and p != RADAR_CLASSES.index("bird")) else None
        if pub is None:
            null += 1
        elif min(abs(pub - f) / f for f in s.true_flash_hz) < 0.03:
            ok += 1
        elif any(abs(pub - m * f) / (m * f) < 0.03 for f in s.true_flash_hz for m in (1 / 3, 0.5, 2.0, 3.0)):
            octave += 1
    birds = [(s, p) for s, sn, p in zip(det, snr, pred) if s.cls == "bird" and sn >= 15]
    bird_flash = sum(1 for s, p in birds if p != RADAR_CLASSES.index("bird") and s.flash_hz is not None
                     and s.features[I_CONF] >= FLASH_MIN_CONFIDENCE)
    return {"n_rotorcraft_snr_ge_15": n, "within_3pct": round(ok / max(n, 1), 4),
            "octave_errors": round(octave / max(n, 1), 4), "null": round(null / max(n, 1), 4),
            "other_wrong": round((n - ok - octave - null) / max(n, 1), 4),
            "birds_snr_ge_15": len(birds), "birds_published_with_a_flash_rate": bird_flash}


def evaluate(samples, clf) -> dict:
    det, snr, pred = _predict(samples, clf)
    y = np.array([RADAR_CLASSES.index(s.cls) for s in det])
    motion = np.array([s.motion for s in det])
    table = {}
    for c, cls in enumerate(RADAR_CLASSES):
        for mo in MOTIONS:
            row = {}
            for lo, hi in BANDS:
                row[f"[{lo}, {hi})"] = _acc((y == c) & (motion == mo) & (snr >= lo) & (snr < hi), pred, y)
            row[">=10"] = _acc((y == c) & (motion == mo) & (snr >= 10), pred, y)
            if row[">=10"][1] or row["[5, 10)"][1]:
                table[f"{cls}/{mo}"] = row
    slow = [s for s in det if s.motion in ("hover", "drift") and s.snr_db >= 10]
    vr_err = [abs(s.vr_mps - s.true_vr_mps) for s in slow]
    return {"n": len(samples), "n_detected": len(det),
            "accuracy_snr_ge_10": _acc(snr >= 10, pred, y), "accuracy_5_10": _acc((snr >= 5) & (snr < 10), pred, y),
            "per_class_snr_ge_10": {c: _acc((y == k) & (snr >= 10), pred, y) for k, c in enumerate(RADAR_CLASSES)},
            "per_class_motion_band": table, "flash": _flash(det, snr, pred),
            "hover_drift_vr_err_median_mps": round(float(np.median(vr_err)), 3) if vr_err else None,
            "hover_drift_vr_within_0p5_mps": round(float(np.mean(np.array(vr_err) < 0.5)), 3) if vr_err else None}


def _md(res: dict) -> str:
    out = ["## Radar robustness (motion states, clutter scenes, random and unseen radars)\n"]
    for name, r in res.items():
        out.append(f"### {name}: {r['n']} dwells, {r['n_detected']} detected\n")
        out.append(f"Accuracy at SNR >= 10 dB **{r['accuracy_snr_ge_10'][0]}** (n={r['accuracy_snr_ge_10'][1]}), "
                   f"5-10 dB {r['accuracy_5_10'][0]} (n={r['accuracy_5_10'][1]}); per class "
                   f"{ {k: v[0] for k, v in r['per_class_snr_ge_10'].items()} }. Hover/drift radial velocity "
                   f"error median {r['hover_drift_vr_err_median_mps']} m/s, within 0.5 m/s "
                   f"{r['hover_drift_vr_within_0p5_mps']}.\n")
        f = r["flash"]
        out.append(f"Flash rate, rotorcraft at >= 15 dB (n={f['n_rotorcraft_snr_ge_15']}): within 3 % "
                   f"**{f['within_3pct']}**, octave errors **{f['octave_errors']}**, null {f['null']}, other "
                   f"{f['other_wrong']}; birds at >= 15 dB published with a flash rate: "
                   f"{f['birds_published_with_a_flash_rate']} of {f['birds_snr_ge_15']}.\n")
        cols = [f"[{lo}, {hi})" for lo, hi in BANDS] + [">=10"]
        out.append("| class/motion | " + " | ".join(f"{c} dB" for c in cols) + " |\n|---|" + "---|" * len(cols))
        for k, row in r["per_class_motion_band"].items():
            out.append(f"| {k} | " + " | ".join("-" if row[c][1] == 0 else f"{row[c][0]} ({row[c][1]})"
                                                for c in cols) + " |")
        out.append("")
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", help="pickle {'grid': samples, 'held_out_radar': samples} (written if missing)")
    ap.add_argument("--n", type=int, default=900)
    args = ap.parse_args()
    if args.cache and Path(args.cache).exists():
        data = pickle.loads(Path(args.cache).read_bytes())
    else:
        from services.radar_training.dataset import make_dataset
        from services.radar_training.radars import held_out_radar

        sp = load_site(ROOT / "deploy" / "sites" / "paper.toml")
        sd = load_site(ROOT / "deploy" / "sites" / "demo.toml")
        data = {"grid": make_dataset([(sp, sp.radar("rad0")), (sd, sd.radar("west-radar"))], args.n, 2,
                                     random_radars=0.5),
                "held_out_radar": make_dataset([(sd, held_out_radar(sd.radar("west-radar")))], args.n // 3, 3)}
        if args.cache:
            Path(args.cache).write_bytes(pickle.dumps(data))
    clf = Classifier()
    res = {"held-out grid (seed 2; site and random radars)": evaluate(data["grid"], clf),
           "radar never trained on (35 GHz, 0.5 m bins, 2 channels; seed 3)": evaluate(data["held_out_radar"], clf)}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "radar_robustness.json").write_text(json.dumps(res, indent=2) + "\n")
    (RESULTS / "radar_robustness.md").write_text(_md(res))
    print(_md(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
