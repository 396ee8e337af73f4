"""Radar benchmark: chain speed per stage, Gabor vs scipy.signal.stft, synthesis speed, accuracy.

* Performance: one demo-radar dwell (3 x 2048 x 64, a quadrotor at 150 m with clutter
  and noise) through the whole chain, median over repeats, with the share per stage; the
  Gabor stage three ways on the same input (``ShortTimeFFT.spectrogram``, the chain's
  batched frames of the same transform, and a plain ``scipy.signal.stft`` with the same
  Gaussian window, hop and FFT size); echo synthesis per dwell for both sites' radars.
* Accuracy: held-out simulated dwells (seed 2; the classifier trained on seed 1) over the
  class parameter ranges, positions in the beam and RCS scales: detection rate, class
  accuracy versus SNR, confusion matrix at SNR >= 10 dB, flash-rate error, range and
  angle errors; per-class recall/precision written to
  ``deploy/models/radar_recall_precision.json`` for the fusion recall/accuracy rules.

Run: ``.venv/bin/python tests/benchmarks/radar.py [--n-eval 900] [--cache FILE.pkl] [--repeats 40] [--skip-accuracy | --skip-performance]``.
Writes ``tests/benchmarks/results/radar.json`` and ``tests/benchmarks/results/radar.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import pickle
import statistics
import sys
import time
from pathlib import Path
from types import SimpleNamespace

# as in the radar agent: single-threaded BLAS (worker threads only spin on a shared 2-core box)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import scipy.signal

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import load_site
from common.sensors import build_radar_geometry
from services.radar.chain import STAGES, process_dwell
from services.radar.classifier import DEFAULT_MODEL_PATH, Classifier, feature_vector, gated_scores
from services.radar.dwell_check import check_dwell
from services.radar.gabor import gabor_transform, stft_frames_power
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params

CLASSES = ("helicopter", "quadrotor", "bird")
SNR_BINS = [-np.inf, 0, 5, 10, 15, 20, 30, np.inf]
RESULTS = ROOT / "tests" / "benchmarks" / "results"


def _median_ms(f, n):
    """(median wall ms, median CPU ms) of ``n`` calls after one warm-up."""
    f()
    ts, cs = [], []
    for _ in range(n):
        t, c = time.perf_counter(), time.process_time()
        f()
        ts.append((time.perf_counter() - t) * 1e3)
        cs.append((time.process_time() - c) * 1e3)
    return statistics.median(ts), statistics.median(cs)


def performance(n_rep: int) -> dict:
    sd = load_site(ROOT / "deploy" / "sites" / "demo.toml")
    r = sd.radar("west-radar")
    g = build_radar_geometry(sd, r)
    rng = np.random.default_rng(0)
    st = TargetState(1, draw_params("quadrotor", rng), 0.0, g.rae_to_enu(150.0, r.yaw_rad + 0.1, r.pitch_rad),
                     np.array([5.0, -3.0, 0.0]))
    x = synthesize_dwell(r, g, [st], 0.0, rng)
    dwell = check_dwell(dwell_message(r, g, x, 0, 0))
    clf = Classifier() if DEFAULT_MODEL_PATH.is_file() else None
    bw = (np.radians(r.link.beamwidth_az_deg), np.radians(r.link.beamwidth_el_deg))
    runs, cpu_ms = [], []
    for i in range(n_rep + 1):
        c0 = time.process_time()
        res = process_dwell(dwell, r.detection, clf, *bw)
        if i:
            cpu_ms.append((time.process_time() - c0) * 1e3)
            runs.append(res)
    total = [res.timings_ms["total"] for res in runs]
    stages = {s: statistics.median(res.timings_ms[s] for res in runs) for s in STAGES}
    med_total = statistics.median(total)
    # the Gabor stage, three ways, same input: the target's beamformed (K, 3) slow time
    res = runs[-1]
    t = res.targets[0]
    from services.radar.detection import suppress_clutter
    from services.radar.range_profile import range_fft
    from services.radar.separation import beamform, slow_time_signals

    Xc = suppress_clutter(range_fft(dwell.samples))
    xkb = beamform(slow_time_signals(Xc, t.detection), t.direction.channel_phase_rad)
    xin = np.ascontiguousarray(xkb.T)
    sft = gabor_transform(dwell.prf_hz)
    K = xin.shape[-1]
    p0, p1 = sft.lower_border_end[1], sft.upper_border_begin(K)[1]
    gab_lib, gab_lib_cpu = _median_ms(lambda: sft.spectrogram(xin, p0=p0, p1=p1, axis=-1), n_rep)
    gab_batched, gab_batched_cpu = _median_ms(lambda: stft_frames_power(sft, xin, p0, p1), n_rep)
    sigma = float(np.sqrt(np.sum(np.arange(sft.m_num) ** 2 * sft.win ** 2) / np.sum(sft.win ** 2)
                          - (np.sum(np.arange(sft.m_num) * sft.win ** 2) / np.sum(sft.win ** 2)) ** 2) * np.sqrt(2))
    win = scipy.signal.windows.gaussian(sft.m_num, std=sigma)
    plain, plain_cpu = _median_ms(lambda: scipy.signal.stft(xin, fs=dwell.prf_hz, window=win, nperseg=sft.m_num,
                                                    noverlap=sft.m_num - sft.hop, nfft=sft.mfft,
                                                    return_onesided=False, boundary=None, padded=False), n_rep)
    synth = {}
    sp = load_site(ROOT / "deploy" / "sites" / "paper.toml")
    for site, rid in ((sd, "west-radar"), (sp, "rad0")):
        rr = site.radar(rid)
        gg = build_radar_geometry(site, rr)
        sts = [TargetState(i, draw_params(c, rng), 0.0, gg.rae_to_enu(
            rr.waveform.range_offset_m + (10 + 15 * i) * rr.waveform.range_bin_m, rr.yaw_rad, rr.pitch_rad),
            np.ones(3)) for i, c in enumerate(CLASSES)]
        ms, ms_cpu = _median_ms(lambda rr=rr, gg=gg, sts=sts: synthesize_dwell(rr, gg, sts, 0.0, rng), max(3, n_rep // 5))
        wf = rr.waveform
        synth[rid] = {"targets": 3, "shape": [len(wf.rx_positions_m), wf.chirps_per_dwell, wf.samples_per_chirp],
                      "median_ms": round(ms, 2), "median_cpu_ms": round(ms_cpu, 2),
                      "stream_mb_per_s": round(8 * len(wf.rx_positions_m) * wf.chirps_per_dwell * wf.samples_per_chirp
                                               * rr.dwell_rate_hz / 1e6, 2)}
    return {"dwell_shape": list(dwell.samples.shape), "repeats": n_rep, "chain_median_ms": round(med_total, 2),
            "chain_median_cpu_ms": round(statistics.median(cpu_ms), 2), "load_average_1min": os.getloadavg()[0],
            "chain_p90_ms": round(float(np.percentile(total, 90)), 2),
            "stage_median_ms": {k: round(v, 3) for k, v in stages.items()},
            "stage_share": {k: round(v / max(sum(stages.values()), 1e-9), 3) for k, v in stages.items()},
            "gabor_compare_ms": {"ShortTimeFFT.spectrogram": [round(gab_lib, 3), round(gab_lib_cpu, 3)],
                                 "chain batched frames (same transform)": [round(gab_batched, 3),
                                                                           round(gab_batched_cpu, 3)],
                                 "scipy.signal.stft (same window/hop/nfft)": [round(plain, 3), round(plain_cpu, 3)]},
            "gabor_input_shape": list(xin.shape), "synthesis": synth}


def _rate_err(s):
    if s.flash_hz is None or not s.true_flash_hz:
        return None
    return min(abs(s.flash_hz - f) / f for f in s.true_flash_hz)


def accuracy(samples, clf, gate_db: dict[str, float]) -> dict:
    det = [s for s in samples if s.detected]
    X = np.stack([feature_vector(SimpleNamespace(**s.raw), s.raw["snr_db"]) for s in det])  # from the raw fields
    snr = np.array([s.snr_db for s in det])
    y = np.array([CLASSES.index(s.cls) for s in det])
    # random radars (services.radar_training.radars) copy the demo west-radar's detection settings
    gates = np.array([gate_db.get(s.radar_id, gate_db["west-radar"]) for s in det])
    P = np.vstack([gated_scores(clf, X[i:i + 1], snr[i:i + 1], gates[i])[0] for i in range(len(det))])
    raw = clf.probs(X) if clf is not None else np.full((len(det), 3), 1 / 3)
    informative = snr >= gates
    pred = np.where(informative, P.argmax(axis=1), -1)  # -1: no class reported
    curve = []
    for lo, hi in itertools.pairwise(SNR_BINS):
        m = (snr >= lo) & (snr < hi)
        curve.append({"snr_db": f"[{lo:g}, {hi:g})", "n": int(m.sum()),
                      "accuracy_reported": round(float((pred[m] == y[m]).mean()), 3) if m.any() else None,
                      "accuracy_model_ungated": round(float((raw[m].argmax(1) == y[m]).mean()), 3) if m.any() else None,
                      "mean_max_score": round(float(P[m].max(axis=1).mean()), 3) if m.any() else None})
    hi10 = snr >= 10
    conf = np.zeros((3, 4), int)  # last column: no class
    for t, p in zip(y[hi10], pred[hi10]):
        conf[t, p if p >= 0 else 3] += 1
    gated = informative
    rec, prec = {}, {}
    for k, c in enumerate(CLASSES):
        tp = int(((pred == k) & (y == k) & gated).sum())
        rec[c] = round(tp / max(int(((y == k) & gated).sum()), 1), 4)
        prec[c] = round(tp / max(int(((pred == k) & gated).sum()), 1), 4)
    hi15 = [s for s in det if s.snr_db >= 15]
    rate = [e for e in (_rate_err(s) for s in hi15 if s.cls != "bird") if e is not None]
    rate_heli = [e for e in (_rate_err(s) for s in hi15 if s.cls == "helicopter") if e is not None]
    rate_quad = [e for e in (_rate_err(s) for s in hi15 if s.cls == "quadrotor") if e is not None]
    n_rot_hi15 = sum(1 for s in hi15 if s.cls != "bird")
    rng_ok = [abs(s.range_m - s.true_range_m) <= s.range_bin_m for s in det]
    az_err = [abs(np.degrees(np.angle(np.exp(1j * (s.az_rad - s.true_az_rad))))) for s in hi15]
    el_err = [abs(np.degrees(s.el_rad - s.true_el_rad)) for s in hi15]
    vr_err = [abs(s.vr_mps - s.true_vr_mps) for s in hi15]
    return {
        "n_samples": len(samples), "n_detected": len(det),
        "detection_rate": round(len(det) / len(samples), 3),
        "class_accuracy_snr_ge_10": round(float((pred[hi10] == y[hi10]).mean()), 4),
        "n_snr_ge_10": int(hi10.sum()),
        "accuracy_vs_snr": curve,
        "confusion_snr_ge_10": {"rows_true": list(CLASSES), "cols_pred": [*CLASSES, "no class"],
                                "counts": conf.tolist()},
        "recall": rec, "precision": prec,
        "flash_rate_within_3pct_snr_ge_15": round(float(np.mean(np.array(rate) < 0.03)) * len(rate) / max(n_rot_hi15, 1), 4),
        "flash_rate_found_snr_ge_15": round(len(rate) / max(n_rot_hi15, 1), 4),
        "flash_rate_median_rel_err_helicopter": round(float(np.median(rate_heli)), 4) if rate_heli else None,
        "flash_rate_within_3pct_helicopter": round(float(np.mean(np.array(rate_heli) < 0.03)), 4) if rate_heli else None,
        "flash_rate_within_3pct_quadrotor_nearest_rotor": round(float(np.mean(np.array(rate_quad) < 0.03)), 4)
        if rate_quad else None,
        "range_within_one_bin": round(float(np.mean(rng_ok)), 4),
        "angles_within_2deg_snr_ge_15": round(float(np.mean((np.array(az_err) < 2) & (np.array(el_err) < 2))), 4),
        "az_err_p95_deg_snr_ge_15": round(float(np.percentile(az_err, 95)), 3),
        "el_err_p95_deg_snr_ge_15": round(float(np.percentile(el_err, 95)), 3),
        "radial_velocity_err_median_mps_snr_ge_15": round(float(np.median(vr_err)), 3),
        "microdoppler_min_snr_db": gate_db,
    }


def paper_ranges(clf, n: int = 12) -> list[dict]:
    """The paper's short (~4 m) and long (~8 m) ranges on the paper site's radar (Table 3)."""
    sp = load_site(ROOT / "deploy" / "sites" / "paper.toml")
    r = sp.radar("rad0")
    g = build_radar_geometry(sp, r)
    bw = (np.radians(r.link.beamwidth_az_deg), np.radians(r.link.beamwidth_el_deg))
    rng = np.random.default_rng(4242)
    rows = []
    for cls in ("helicopter", "quadrotor"):
        for rng_m in (4.0, 8.0):
            det, right, top, md = 0, 0, [], 0
            for i in range(n):
                st = TargetState(i, draw_params(cls, rng), 0.0,
                                 g.rae_to_enu(rng_m, r.yaw_rad + rng.uniform(-0.2, 0.2),
                                              r.pitch_rad + rng.uniform(-0.1, 0.1)), rng.uniform(-1.5, 1.5, 3))
                res = process_dwell(check_dwell(dwell_message(r, g, synthesize_dwell(r, g, [st], 0.0, rng), 0, i)),
                                    r.detection, clf, *bw)
                near = [t for t in res.targets if abs(t.detection.range_m - rng_m) < 0.6]
                if not near:
                    continue
                t = max(near, key=lambda t: t.detection.snr_db)
                det += 1
                top.append(max(t.class_scores.values()))
                md += t.detection.snr_db >= r.detection.microdoppler_min_snr_db
                right += t.label == cls and max(t.class_scores.values()) > 0.34
            rows.append({"class": cls, "range_m": rng_m, "n": n, "detected": det, "micro_doppler_reported": md,
                         "correct": right, "mean_max_score": round(float(np.mean(top)), 3) if top else None})
    return rows


def _md(perf: dict | None, acc: dict | None, paper: list | None = None) -> str:
    out = ["## Radar (FMCW chain, micro-Doppler classifier)\n"]
    if perf:
        out.append(f"One demo-radar dwell {tuple(perf['dwell_shape'])} through the whole chain: median wall "
                   f"**{perf['chain_median_ms']} ms**, median CPU **{perf['chain_median_cpu_ms']} ms** (p90 wall "
                   f"{perf['chain_p90_ms']} ms, {perf['repeats']} repeats, 1-min load average "
                   f"{perf['load_average_1min']:.1f} on {os.cpu_count()} cores; target <= 10 ms).\n")
        out.append("| stage | median ms | share |\n|---|---|---|")
        for k, v in perf["stage_median_ms"].items():
            out.append(f"| {k} | {v} | {perf['stage_share'][k]:.0%} |")
        out.append(f"\nGabor stage on the same {tuple(perf['gabor_input_shape'])} input (median ms):\n")
        out.append("| implementation | wall ms | CPU ms |\n|---|---|---|")
        for k, v in perf["gabor_compare_ms"].items():
            out.append(f"| {k} | {v[0]} | {v[1]} |")
        out.append("\nEcho synthesis (3 targets, clutter, noise; target < 100 ms):\n")
        out.append("| radar | dwell shape | median wall ms | median CPU ms | raw stream MB/s |\n|---|---|---|---|---|")
        for k, v in perf["synthesis"].items():
            out.append(f"| {k} | {tuple(v['shape'])} | {v['median_ms']} | {v['median_cpu_ms']} | "
                       f"{v['stream_mb_per_s']} |")
    if acc:
        out.append(f"\nAccuracy on {acc['n_samples']} held-out simulated dwells (classifier trained on another "
                   f"seed): detection rate {acc['detection_rate']}, class accuracy at SNR >= 10 dB "
                   f"**{acc['class_accuracy_snr_ge_10']}** (n={acc['n_snr_ge_10']}; target >= 0.95), range within one "
                   f"bin {acc['range_within_one_bin']}, both angles within 2 deg at SNR >= 15 dB "
                   f"{acc['angles_within_2deg_snr_ge_15']}, flash rate within 3 % (helicopters) "
                   f"{acc['flash_rate_within_3pct_helicopter']}, (quadrotors, nearest rotor) "
                   f"{acc['flash_rate_within_3pct_quadrotor_nearest_rotor']}.\n")
        out.append("| SNR dB | n | accuracy (as reported) | model accuracy ungated | mean max score |\n|---|---|---|---|---|")
        for c in acc["accuracy_vs_snr"]:
            out.append(f"| {c['snr_db']} | {c['n']} | {c['accuracy_reported']} | {c['accuracy_model_ungated']} | "
                       f"{c['mean_max_score']} |")
        cm = acc["confusion_snr_ge_10"]
        out.append("\nConfusion at SNR >= 10 dB (rows true, columns reported):\n")
        out.append("| | " + " | ".join(cm["cols_pred"]) + " |\n|---|" + "---|" * len(cm["cols_pred"]))
        for name, row in zip(cm["rows_true"], cm["counts"]):
            out.append(f"| {name} | " + " | ".join(str(v) for v in row) + " |")
        out.append(f"\nRecall {acc['recall']}; precision {acc['precision']} (dwells above the micro-Doppler SNR gate "
                   f"{acc['microdoppler_min_snr_db']}).\n")
    if paper:
        out.append("\nPaper site, short vs long range (rotor targets at ~4 m and ~8 m, slow drift; Table 3's "
                   "'radar almost failed'):\n")
        out.append("| class | range m | dwells | detected | micro-Doppler reported | correct | mean max score |\n"
                   "|---|---|---|---|---|---|---|")
        for p in paper:
            out.append(f"| {p['class']} | {p['range_m']} | {p['n']} | {p['detected']} | {p['micro_doppler_reported']} "
                       f"| {p['correct']} | {p['mean_max_score']} |")
    return "\n".join(out) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-eval", type=int, default=900)
    ap.add_argument("--cache", help="pickle of evaluation samples (written if missing)")
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--skip-accuracy", action="store_true")
    ap.add_argument("--skip-performance", action="store_true")
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    perf = None if args.skip_performance else performance(args.repeats)
    acc = paper = None
    if not args.skip_accuracy:
        sp = load_site(ROOT / "deploy" / "sites" / "paper.toml")
        sd = load_site(ROOT / "deploy" / "sites" / "demo.toml")
        if args.cache and Path(args.cache).exists():
            samples = pickle.loads(Path(args.cache).read_bytes())
        else:
            from services.radar_training.dataset import make_dataset

            samples = make_dataset([(sp, sp.radar("rad0")), (sd, sd.radar("west-radar"))], args.n_eval, seed=2)
            if args.cache:
                Path(args.cache).write_bytes(pickle.dumps(samples))
        gates = {"rad0": sp.radar("rad0").detection.microdoppler_min_snr_db,
                 "west-radar": sd.radar("west-radar").detection.microdoppler_min_snr_db}
        clf = Classifier() if DEFAULT_MODEL_PATH.is_file() else None
        acc = accuracy(samples, clf, gates)
        paper = paper_ranges(clf)
        table = {"recall": acc["recall"], "precision": acc["precision"],
                 "source": "tests/benchmarks/radar.py on held-out simulated dwells (seed 2), SNR above the micro-Doppler gate"}
        (ROOT / "deploy" / "models" / "radar_recall_precision.json").write_text(json.dumps(table, indent=2) + "\n")
    (RESULTS / "radar.json").write_text(json.dumps({"performance": perf, "accuracy": acc, "paper_ranges": paper},
                                                   indent=2) + "\n")
    (RESULTS / "radar.md").write_text(_md(perf, acc, paper))
    print(_md(perf, acc, paper))
    return 0


if __name__ == "__main__":
    sys.exit(main())
