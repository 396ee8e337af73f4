"""Fusion engine benchmark: time per fusion step, scaling, and Stone Soup side by side.

A ring of N rooftops (radius 200 m, 30 m high), each with one camera (1280x720, 60 deg)
and one X-band radar, all looking at the centre; T targets fly at 40-80 m within 60 m of
the centre at 3-8 m/s. Every sensor runs at 10 Hz, so the engine ingests N x T camera
detections and N x T radar detections (where in view) per 0.1 s window. Detections come
from the shared sensor models with noise (``services.evaluation.synthetic``).

* **uavfuse**: the whole engine per window (camera->track gating in pixels, radar gating,
  camera<->camera pairing + triangulation, radar->camera projection, CV Kalman updates,
  decision fusion, alerts), fed the raw camera and radar detections.
* **Stone Soup** (``stonesoup``, GNN with 2D assignment + Kalman, CV model,
  Mahalanobis hypothesiser, multi-measurement initiator): fed the same window's 3D points,
  i.e. the radar positions plus the camera triangulations (made by our data-association
  code outside its timed region, since Stone Soup has no camera model).

Both are scored by GOSPA (c = 10 m, p = 2) against the truth at every window, on the
confirmed tracks. Writes ``results/fusion.json`` and ``results/fusion.md``.

Run: ``.venv/bin/python tests/benchmarks/fusion.py [--quick]`` (needs the ``bench`` extra).
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import json
import math
import os
import sys
import time
from pathlib import Path

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # one core per engine, as deployed
    os.environ.setdefault(_v, "1")

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import validate_site
from services.evaluation.metrics import gospa
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from services.fusion.data_association import pair_camera_rays
from services.fusion.engine import build_engine
from services.fusion.gc_policy import GcPacer
from services.fusion.observations import camera_observations, radar_observations

RESULTS = ROOT / "tests" / "benchmarks" / "results"
HEADLINE_REPEATS = 5  # the shared machine's noise reaches single runs' p99: the median of 5, every one checked
TARGET_P99_MS, TARGET_P999_MS = 15.0, 20.0  # issue 21: CPU per fusion step at 20 x 10, in every repeat
T0 = 1_700_000_000_000_000_000
TICK_NS = 100_000_000
WAVEFORM = {"carrier_hz": 10e9, "bandwidth_hz": 150e6, "chirp_duration_s": 32e-6, "chirp_interval_s": 40e-6,
            "sample_rate_hz": 8e6, "samples_per_chirp": 256, "chirps_per_dwell": 2048,
            "rx_positions_m": [[0.0, 0.0], [0.015, 0.0], [0.0, 0.015]]}


def ring_site(n_rooftops: int, radius_m: float = 200.0) -> dict:
    roofs, cams, rads = [], [], []
    for i in range(n_rooftops):
        a = 2 * math.pi * i / n_rooftops
        e, n = radius_m * math.sin(a), radius_m * math.cos(a)
        yaw = (math.degrees(a) + 180.0) % 360.0  # looking at the centre
        roofs.append({"id": f"r{i}", "enu_m": [e, n, 30.0]})
        cams.append({"id": f"r{i}-cam", "rooftop": f"r{i}", "yaw_deg": yaw, "pitch_deg": 10.0,
                     "image_size_px": [1280, 720], "hfov_deg": 60.0, "vfov_deg": 36.0, "fps": 10.0})
        rads.append({"id": f"r{i}-radar", "rooftop": f"r{i}", "yaw_deg": yaw, "pitch_deg": 10.0,
                     "dwell_rate_hz": 10.0, "waveform": WAVEFORM,
                     "link": {"beamwidth_az_deg": 90.0, "beamwidth_el_deg": 60.0}})
    return {"site": {"name": "bench", "origin": {"lat_deg": 51.5, "lon_deg": -0.12, "alt_m": 10.0}},
            "rooftops": roofs, "cameras": cams, "radars": rads,
            "fusion": {"time_window_s": 0.1, "late_allowance_s": 0.3, "ray_gate_m": 3.0}}


def make_targets(n: int, rng) -> list[SyntheticTarget]:
    out = []
    classes = ("helicopter", "quadrotor", "bird")
    for i in range(n):
        r, a = 60 * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        p = np.array([r * np.sin(a), r * np.cos(a), rng.uniform(40, 80)])
        h = rng.uniform(0, 2 * np.pi)
        v = rng.uniform(3, 8) * np.array([np.sin(h), np.cos(h), 0.0])
        out.append(SyntheticTarget(i + 1, classes[i % 3], p, v, T0))
    return out


def scenario(n_rooftops: int, n_targets: int, n_windows: int, seed: int = 1):
    """Pre-generate every window's messages (outside any timed region)."""
    site = validate_site(ring_site(n_rooftops))
    rng = np.random.default_rng(seed)
    targets = make_targets(n_targets, rng)
    synth = DetectionSynth(site, rng, range_std_m=0.5, angle_std_rad=0.01)
    windows = []
    for k in range(n_windows):
        t = T0 + k * TICK_NS
        msgs = [synth.camera(c, t, targets) for c in synth.suite.cameras]
        msgs += [synth.radar(r, t, targets) for r in synth.suite.radars]
        windows.append((t, msgs))
    return site, synth, targets, windows


class GcPauses:
    """Cyclic garbage-collector pauses, seconds, summed into ``window_s`` while attached."""

    def __init__(self):
        self.window_s, self.count, self._start = 0.0, 0, None

    def __call__(self, phase: str, _info: dict) -> None:
        if phase == "start":
            self._start = time.perf_counter()
        elif self._start is not None:
            self.window_s += time.perf_counter() - self._start
            self.count += 1
            self._start = None


def run_uavfuse(site, targets, windows, pacer: GcPacer | None = None) -> dict:
    """The engine over the windows; ``pacer``: the service's collector policy (its idle()
    between windows, outside the timed region, as the service loop runs it between steps)."""
    eng = build_engine(site)
    step_s, cpu_s, gc_s, gc_n, gos, dets = [], [], [], [], [], 0
    pauses = GcPauses()
    gc.callbacks.append(pauses)
    for t, msgs in windows:
        pauses.window_s, pauses.count = 0.0, 0
        a, c = time.perf_counter(), time.thread_time()
        for m in msgs:
            (eng.admit_camera if m.kind == "camera_detections" else eng.admit_radar)(m, t + 10_000_000)
        out = eng.step(t + 20_000_000)
        step_s.append(time.perf_counter() - a)
        cpu_s.append(time.thread_time() - c)
        gc_s.append(pauses.window_s)
        gc_n.append(pauses.count)
        dets += sum(len(m.detections) for m in msgs)
        if out.tracks is not None:
            tl = out.tracks
            est = [tr.p_enu_m for tr in tl.tracks if tr.state == "confirmed" and tr.p_enu_m is not None]
            t_w = max(tr.stamp_ns for tr in tl.tracks) if tl.tracks else t
            gos.append(gospa(est, [g.p_at(t_w) for g in targets])["distance"])
        if pacer is not None:
            pacer.idle()
    gc.callbacks.remove(pauses)
    return {"step_s": step_s, "cpu_s": cpu_s, "gc_s": gc_s, "gc_n": gc_n, "gospa": gos, "detections": dets,
            "tracks_end": len(eng.tracker.tracks)}


def stonesoup_points(synth, windows) -> list[tuple[int, list[list[tuple[np.ndarray, np.ndarray]]]]]:
    """Per window, a list of scans (at most one detection per target in each, as a
    sequential tracker expects): one scan per radar dwell, plus one scan of the camera
    triangulations (made by our data association, outside the timed region)."""
    out = []
    for t, msgs in windows:
        scans, cams = [], []
        for m in msgs:
            if m.kind == "camera_detections":
                cams += camera_observations(m, synth.suite)
            else:
                scans.append([(o.p_enu_m, o.cov_enu_m2) for o in radar_observations(m)])
        scans.append([(g.tri.p_enu_m, g.tri.cov_enu_m2) for g in pair_camera_rays(
            cams, 3.0, cameras=synth.suite.cameras, evidence={c: np.array([o.uv_px for o in cams if o.sensor_id == c])
                                                             .reshape(-1, 2) for c in synth.suite.cameras})])
        out.append((t, scans))
    return out


def run_stonesoup(points, targets) -> dict:
    from stonesoup.dataassociator.neighbour import GNNWith2DAssignment
    from stonesoup.deleter.time import UpdateTimeDeleter
    from stonesoup.hypothesiser.distance import DistanceHypothesiser
    from stonesoup.initiator.simple import MultiMeasurementInitiator
    from stonesoup.measures import Mahalanobis
    from stonesoup.models.measurement.linear import LinearGaussian
    from stonesoup.models.transition.linear import (
        CombinedLinearGaussianTransitionModel,
        ConstantVelocity,
    )
    from stonesoup.predictor.kalman import KalmanPredictor
    from stonesoup.tracker.simple import MultiTargetTracker
    from stonesoup.types.detection import Detection
    from stonesoup.types.state import GaussianState, StateVector
    from stonesoup.updater.kalman import KalmanUpdater

    transition = CombinedLinearGaussianTransitionModel([ConstantVelocity(4.0)] * 3)
    default_mm = LinearGaussian(ndim_state=6, mapping=(0, 2, 4), noise_covar=np.eye(3))
    predictor = KalmanPredictor(transition)
    updater = KalmanUpdater(default_mm)
    hyp = DistanceHypothesiser(predictor, updater, measure=Mahalanobis(), missed_distance=math.sqrt(16.3))
    assoc = GNNWith2DAssignment(hyp)
    deleter = UpdateTimeDeleter(dt.timedelta(seconds=2.0))
    init_assoc = GNNWith2DAssignment(DistanceHypothesiser(predictor, updater, Mahalanobis(),
                                                          missed_distance=math.sqrt(16.3)))
    initiator = MultiMeasurementInitiator(
        GaussianState(StateVector(np.zeros(6)), np.diag([1e4, 225.0] * 3)), deleter, init_assoc, updater,
        default_mm, min_points=3)
    epoch = dt.datetime(2023, 11, 14, 22, 13, 20)
    frames = []  # (window index, stamp, detections) per scan
    for k, (t, scans) in enumerate(points):
        stamp = epoch + dt.timedelta(microseconds=(t - T0) / 1000)
        for pts in scans:
            dets = {Detection(StateVector(p), timestamp=stamp,
                              measurement_model=LinearGaussian(ndim_state=6, mapping=(0, 2, 4), noise_covar=c))
                    for p, c in pts}
            frames.append((k, stamp, dets))
    per_window = np.zeros(len(points))
    per_window_cpu = np.zeros(len(points))
    gos = []
    timer = {"t": 0.0, "c": 0.0}

    class Source:  # the tracker pulls (time, detections); time each pull-to-pull cycle
        def __iter__(self):
            for _, stamp, dets in frames:
                timer["t"], timer["c"] = time.perf_counter(), time.thread_time()
                yield stamp, dets

    tracker = MultiTargetTracker(initiator=initiator, deleter=deleter, detector=Source(), data_associator=assoc,
                                 updater=updater)
    for i, ((_, tracks), (k, _, _)) in enumerate(zip(tracker, frames)):
        per_window[k] += time.perf_counter() - timer["t"]
        per_window_cpu[k] += time.thread_time() - timer["c"]
        if i + 1 < len(frames) and frames[i + 1][0] == k:
            continue  # score once per window, after its last scan
        est = [np.asarray(tr.state_vector, float).ravel()[[0, 2, 4]] for tr in tracks if len(tr) >= 3]
        gos.append(gospa(est, [g.p_at(points[k][0]) for g in targets])["distance"])
    return {"step_s": list(per_window), "cpu_s": list(per_window_cpu), "gospa": gos}


def stats(run: dict, skip: int) -> dict:
    """Per-window time: wall clock and this thread's CPU time (the machine is shared)."""
    w = np.asarray(run["step_s"][skip:], float) * 1e3
    c = np.asarray(run["cpu_s"][skip:], float) * 1e3
    out = {"median_ms": float(np.median(w)), "p99_ms": float(np.percentile(w, 99)), "max_ms": float(w.max()),
           "p999_ms": float(np.percentile(w, 99.9)), "cpu_median_ms": float(np.median(c)),
           "cpu_p99_ms": float(np.percentile(c, 99)), "cpu_p999_ms": float(np.percentile(c, 99.9)),
           "cpu_max_ms": float(c.max()),
           "gospa_mean_m": float(np.mean(run["gospa"][skip:]))}
    if "gc_s" in run:  # collector pauses inside the timed windows
        out["gc_collections"] = int(np.sum(run["gc_n"][skip:]))
        out["gc_max_ms"] = float(np.max(run["gc_s"][skip:]) * 1e3)
    return out


def headline_sentence(h: dict) -> str:
    """The 20 x 10 headline: median of the repeats, spread, load, target verdict, peer."""
    u, ck = h["uavfuse"], h.get("check")
    out = f"Headline (20 rooftops x 10 targets, {h['detections_per_s']:.0f} detections/s): "
    if ck:
        reps = h.get("uavfuse_repeats", [])
        loads = h.get("load_average_1min_repeats", [[None, None]] * len(reps))
        per = "; ".join(f"{r['cpu_median_ms']:.1f} / {r['cpu_p99_ms']:.1f} / {r['cpu_p999_ms']:.1f} (load {a}-{b})"
                        for r, (a, b) in zip(reps, loads))
        verdict = ("**met in every repeat**" if not ck["missed"] else "**NOT met**: " + "; ".join(ck["missed"]))
        out += (f"uavfuse CPU per fusion step, median of {ck['repeats']} repeats: median "
                f"{ck['cpu_median_ms_median']:.1f} ms, **p99 {ck['cpu_p99_ms_median']:.1f} ms** (range "
                f"{ck['cpu_p99_ms_range'][0]:.1f}-{ck['cpu_p99_ms_range'][1]:.1f}), **p99.9 "
                f"{ck['cpu_p999_ms_median']:.1f} ms** (range {ck['cpu_p999_ms_range'][0]:.1f}-"
                f"{ck['cpu_p999_ms_range'][1]:.1f}); targets p99 <= {ck['target_p99_ms']:g}, p99.9 <= "
                f"{ck['target_p999_ms']:g} ms: {verdict}. Per repeat, median / p99 / p99.9 ms: {per}. Wall p99 of "
                f"the quoted repeat {u['p99_ms']:.1f} ms, GOSPA {u['gospa_mean_m']:.2f} m.")
    else:
        out += (f"uavfuse p99 {u['cpu_p99_ms']:.1f} ms CPU / {u['p99_ms']:.1f} ms wall per fusion step, GOSPA "
                f"{u['gospa_mean_m']:.2f} m.")
    if "stonesoup" in h:
        st = h["stonesoup"]
        out += (f" Stone Soup ({h.get('stonesoup_windows', h['windows'])} windows) p99 {st['cpu_p99_ms']:.1f} ms "
                f"CPU / {st['p99_ms']:.1f} ms wall, GOSPA {st['gospa_mean_m']:.2f} m.")
    return out


def write_markdown(results: dict, n_windows: int, warm: int) -> None:
    h = results["headline"]
    lines = ["## Fusion engine", "",
             (f"Ring of rooftops (one camera + one radar each, all at 10 Hz) looking at targets near the centre; "
              f"{n_windows} windows of 0.1 s for the headline (80 for the other rows), the first {warm} (track "
              "initiation) excluded; Stone Soup only up to 20 rooftops x 10 targets (seconds per window). "
              "Time per fusion step = "
             "ingest of the window's messages + one engine step, single-threaded numpy; 'CPU' is the thread's CPU "
             "time, 'wall' the elapsed time on this shared machine (1-min load average in the JSON). Stone Soup "
             "(GNN with 2D assignment + Kalman, CV, Mahalanobis gate, multi-measurement initiator) gets the same "
             "windows as 3D points: one scan per radar dwell plus one scan of camera triangulations made by our "
             "data association outside its timed region (it has no camera model). GOSPA: c = 10 m, p = 2, over "
             "confirmed tracks, mean per window. The service's collector policy runs in every row "
              "(`services.fusion.gc_policy.GcPacer`: after start-up, here after generating the row's windows, "
              "one collection and `gc.freeze()`; no automatic full collection; a full one between steps at most "
              "every 10 s, outside the timed region as in the service loop); collections inside timed windows "
              "are counted in the JSON (`gc_collections`, `gc_max_ms`). The headline's uavfuse run is repeated "
              f"{h.get('check', {}).get('repeats', 1)} times in the same process (identical outputs); its row "
              "quotes the repeat with the median CPU p99, the headline sentence the median of the repeats, their "
              "range and every repeat with the load average before/after it. Targets (issue 21): CPU p99 <= "
              f"{TARGET_P99_MS:g} ms and p99.9 <= {TARGET_P999_MS:g} ms in every repeat; a miss makes the "
              "benchmark exit 1."), "",
             headline_sentence(h), "",
             ("| rooftops | targets | detections/s | uavfuse CPU median / p99 ms | uavfuse wall p99 ms | "
              "uavfuse GOSPA m | Stone Soup CPU median / p99 ms | Stone Soup wall p99 ms | Stone Soup GOSPA m |"),
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines_tail = ["", ("Reading the table: the uavfuse figure is what a fusion step costs the engine's own core "
                  "(CPU time); wall time on this 2-core machine shared by several engineers' runs is inflated by "
                  "the other processes. Stone Soup's GOSPA grows with the number of targets because, in this "
                  "configuration (its stock components, no track-quality deletion), tracks started from outlying "
                  "detections near real targets keep being fed and are never deleted (false tracks; misses stay "
                  "at 0); uavfuse drops such tracks by their detection ratio over the sensors that should see them.")]
    for r in results["scaling"]:
        u, st = r["uavfuse"], r.get("stonesoup")
        lines.append(f"| {r['rooftops']} | {r['targets']} | {r['detections_per_s']:.0f} | "
                     f"{u['cpu_median_ms']:.1f} / {u['cpu_p99_ms']:.1f} | {u['p99_ms']:.1f} | {u['gospa_mean_m']:.2f} | "
                     + (f"{st['cpu_median_ms']:.1f} / {st['cpu_p99_ms']:.1f} | {st['p99_ms']:.1f} | "
                        f"{st['gospa_mean_m']:.2f} |" if st else "- | - | - |"))
    lines += lines_tail
    (RESULTS / "fusion.md").write_text("\n".join(lines) + "\n")


def headline_check(runs: list[dict]) -> dict:
    """The repeats of the 20 x 10 headline against the targets: medians, spread, misses."""
    p99 = [r["cpu_p99_ms"] for r in runs]
    p999 = [r["cpu_p999_ms"] for r in runs]
    missed = [f"repeat {i + 1}: CPU p99 {a:.1f} ms > {TARGET_P99_MS:g}" for i, a in enumerate(p99) if a > TARGET_P99_MS]
    missed += [f"repeat {i + 1}: CPU p99.9 {b:.1f} ms > {TARGET_P999_MS:g}" for i, b in enumerate(p999)
               if b > TARGET_P999_MS]
    return {"repeats": len(runs), "cpu_p99_ms_median": float(np.median(p99)), "cpu_p99_ms_range": [min(p99), max(p99)],
            "cpu_p999_ms_median": float(np.median(p999)), "cpu_p999_ms_range": [min(p999), max(p999)],
            "cpu_median_ms_median": float(np.median([r["cpu_median_ms"] for r in runs])),
            "target_p99_ms": TARGET_P99_MS, "target_p999_ms": TARGET_P999_MS, "missed": missed}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="no scaling rows; Stone Soup on 60 windows only")
    ap.add_argument("--repeats", type=int, default=HEADLINE_REPEATS, help="repeats of the 20 x 10 headline")
    ap.add_argument("--markdown-only", action="store_true", help="rewrite fusion.md from fusion.json")
    args = ap.parse_args(argv)
    if args.markdown_only:
        res = json.loads((RESULTS / "fusion.json").read_text())
        write_markdown(res, res["headline"]["windows"], res.get("warm", 20))
        return 0
    n_windows = 200  # the headline's p99.9 needs every one of its 180 timed windows
    warm = 20  # the first windows initiate tracks: keep them out of the steady-state figures
    results = {"headline": None, "scaling": [], "warm": warm, "quick": args.quick}
    grid = [(20, 10)] + ([] if args.quick else [(5, 10), (10, 10), (20, 2), (20, 5), (20, 20), (30, 10)])
    for n_roof, n_tg in grid:
        headline = (n_roof, n_tg) == (20, 10)
        nw = n_windows if headline else 80
        site, synth, targets, windows = scenario(n_roof, n_tg, nw)
        # The pre-generated messages of every window sit in memory (a service holds no such
        # backlog); the service's collector policy (GcPacer.settle: collect, freeze) takes them
        # and what is loaded out of the cyclic collector, and runs full collections only
        # between steps (idle), as the service loop does.
        pacer = GcPacer()
        pacer.settle()
        # the headline is run args.repeats times (the engine is deterministic: same tracks,
        # same GOSPA); the table quotes the repeat with the median CPU p99, the JSON all of them
        repeats = args.repeats if headline else 1
        runs, loads = [], []
        for _ in range(repeats):
            la = os.getloadavg()[0]
            runs.append(run_uavfuse(site, targets, windows, pacer))
            loads.append([round(la, 2), round(os.getloadavg()[0], 2)])
        per_run = [stats(r, warm) for r in runs]
        pick = int(np.argsort([st["cpu_p99_ms"] for st in per_run])[len(runs) // 2])
        ours = runs[pick]
        row = {"rooftops": n_roof, "targets": n_tg, "windows": nw,
               "detections_per_s": ours["detections"] / (nw * TICK_NS * 1e-9),
               "load_average_1min": os.getloadavg()[0], "uavfuse": per_run[pick],
               "uavfuse_tracks_at_end": ours["tracks_end"], "gc": pacer.as_status()}
        if repeats > 1:
            row["uavfuse_repeats"] = per_run
            row["load_average_1min_repeats"] = loads  # before, after each repeat
        if headline:
            row["check"] = headline_check(per_run)
        if headline or (not args.quick and n_roof <= 20 and n_tg <= 10):
            peer = windows[:60] if args.quick else windows
            ss = run_stonesoup(stonesoup_points(synth, peer), targets)
            row["stonesoup"] = stats(ss, warm)
            row["stonesoup_windows"] = len(peer)
        results["scaling"].append(row)
        pacer.restore()
        print(json.dumps(row), flush=True)
    results["headline"] = results["scaling"][0]
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "fusion.json").write_text(json.dumps(results, indent=2))
    write_markdown(results, n_windows, warm)
    print((RESULTS / "fusion.md").read_text())
    missed = results["headline"]["check"]["missed"]
    if missed:
        print("FUSION STEP TARGET MISSED: " + "; ".join(missed), file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
