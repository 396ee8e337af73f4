"""Score a run against ground truth: per sensor, fused, localisation, identity, latency.

:func:`score_run` is the engine-level API (``uavfuse eval`` and ``uavfuse sim`` call it):

* **per sensor, from detections** -- each detection message is matched to the truth tick
  of the same sensor nearest its ``stamp_ns`` (within half a tick spacing); its in-view targets are assigned by Hungarian
  (camera: pixel distance to the true projected centre, gate ``max(25 px, 3 x box)``;
  radar: ENU distance, gate ``max(1 m, 0.2 x range)``). Detection rate = matched /
  in view; fraction correct = argmax class is the true class; recognition accuracy (the
  paper's) = mean score given to the true class.
* **per sensor, from alerts** -- the same two accuracies from each alert's per-sensor
  scores (available when only alerts were recorded).
* **fused** -- each non-``lost`` alert is matched to the nearest true target at its
  capture time (3D distance, or distance from the target to the ray of a bearing-only
  alert), gate ``max(1 m, 3 x ray_gate_m)``: fraction correct, recognition accuracy,
  localisation RMSE (and the RMSE the alerts' own covariances predict), identity
  switches, detection rate (share of 1 s bins with the target in some sensor's view that
  have a matching alert or confirmed track; targets of a ``fusion.alerts.track_only_labels``
  class, airplanes by default, count only when track lists were recorded), GOSPA (c = 10 m, p = 2; from track lists
  when recorded, else from the newest alert per track in each 1 s bin), latency (capture
  -> alert: ``published_ns - stamp_ns``, and recorder arrival when known; ``new`` and
  ``update`` alerts only, a ``lost`` alert is raised by silence). Zone, ``ack`` and
  ``escalate`` alerts (schema version 3) are scored by :mod:`services.evaluation.zones_eval`.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from scipy.optimize import linear_sum_assignment

from common.config import SiteConfig
from common.messages import CLASSES
from services.evaluation.metrics import gospa, identity_switches, rmse
from services.evaluation.truth import TruthTracks

__all__ = ["match_detections", "percentile", "score_run"]

BIN_NS = 1_000_000_000


def percentile(values, q: float) -> float | None:
    return None if len(values) == 0 else float(np.percentile(np.asarray(values, float), q))


def _argmax(scores: dict) -> str | None:
    return max(scores.items(), key=lambda kv: kv[1])[0] if scores else None


def _assign(cost: np.ndarray, gate: np.ndarray) -> list[tuple[int, int]]:
    if cost.size == 0:
        return []
    c = np.where(cost <= gate, cost, 1e9)
    r, k = linear_sum_assignment(c)
    return [(int(a), int(b)) for a, b in zip(r, k) if c[a, b] < 1e9]


def match_detections(msg: dict, tick: dict, kind: str) -> list[tuple[dict, dict]]:
    """(detection, truth target) pairs for one detection message and its truth tick."""
    sensor = tick["sensor"]
    targets = [t for t in tick["targets"] if (t.get("in_fov") or t.get("in_view") or {}).get(sensor)]
    dets = msg["detections"]
    if not targets or not dets:
        return []
    if kind == "camera":
        tp = np.array([t["uv_px"] if t.get("uv_px") else [np.nan, np.nan] for t in targets], float)
        dp = np.array([d["center_uv_px"] for d in dets], float)
        cost = np.linalg.norm(dp[:, None] - tp[None], axis=-1)
        size = np.array([max(d["bbox_px"][2] - d["bbox_px"][0], d["bbox_px"][3] - d["bbox_px"][1]) for d in dets])
        gate = np.maximum(25.0, 3.0 * size)[:, None] * np.ones(len(targets))[None]
    else:
        tp = np.array([t["p_enu_m"] for t in targets], float)
        dp = np.array([d["p_enu_m"] for d in dets], float)
        cost = np.linalg.norm(dp[:, None] - tp[None], axis=-1)
        gate = np.maximum(1.0, 0.2 * np.array([d["range_m"] for d in dets]))[:, None] * np.ones(len(targets))[None]
    cost = np.where(np.isfinite(cost), cost, np.inf)
    return [(dets[i], targets[j]) for i, j in _assign(cost, gate)]


class _Ticks:
    """Truth ticks per sensor; a detection message belongs to the nearest tick within half a
    tick spacing (an agent may stamp a dwell at its middle rather than its start)."""

    def __init__(self, truth_records):
        by: dict[str, list[dict]] = defaultdict(list)
        for r in truth_records:
            by[r["sensor"]].append(r)
        self.recs = {s: sorted(v, key=lambda r: int(r["stamp_ns"])) for s, v in by.items()}
        self.t = {s: np.array([int(r["stamp_ns"]) for r in v], dtype=np.int64) for s, v in self.recs.items()}
        self.tol = {s: (0.5 * float(np.median(np.diff(t))) if len(t) > 1 else 1e8) for s, t in self.t.items()}

    def get(self, sensor: str, stamp_ns: int) -> dict | None:
        t = self.t.get(sensor)
        if t is None or len(t) == 0:
            return None
        i = int(np.clip(np.searchsorted(t, stamp_ns), 1, len(t) - 1)) if len(t) > 1 else 0
        j = min((i - 1, i) if len(t) > 1 else (0,), key=lambda k: abs(int(t[k]) - stamp_ns))
        return self.recs[sensor][j] if abs(int(t[j]) - stamp_ns) <= self.tol[sensor] else None


def _sensor_scores_from_detections(truth_records, camera_records, radar_records, per_target) -> dict:
    ticks = _Ticks(truth_records)
    acc: dict[str, dict] = {}
    for kind, recs, sid_key in (("camera", camera_records, "camera_id"), ("radar", radar_records, "radar_id")):
        for m in recs:
            sid = m[sid_key]
            tick = ticks.get(sid, int(m["stamp_ns"]))
            if tick is None:
                continue
            a = acc.setdefault(sid, {"kind": kind, "in_view": 0, "matched": 0, "classified": 0, "correct": 0,
                                     "true_scores": [], "detections": 0})
            a["in_view"] += sum(bool((t.get("in_fov") or t.get("in_view") or {}).get(sid)) for t in tick["targets"])
            a["detections"] += len(m["detections"])
            for det, tgt in match_detections(m, tick, kind):
                a["matched"] += 1
                sc = det.get("class_scores") or {}
                if sc:
                    a["classified"] += 1
                    a["correct"] += _argmax(sc) == tgt["cls"]
                a["true_scores"].append(float(sc.get(tgt["cls"], 0.0)))
                slot = per_target[tgt["target_id"]].setdefault(sid, {"uv": [], "p": [], "scores": []})
                slot["scores"].append(float(sc.get(tgt["cls"], 0.0)))
                (slot["uv"] if kind == "camera" else slot["p"]).append(
                    det["center_uv_px"] if kind == "camera" else det["p_enu_m"])
    out = {}
    for sid, a in sorted(acc.items()):
        out[sid] = {
            "kind": a["kind"], "in_view": a["in_view"], "matched": a["matched"],
            "detection_rate": a["matched"] / a["in_view"] if a["in_view"] else None,
            "false_alarms": a["detections"] - a["matched"],
            "fraction_correct": a["correct"] / a["classified"] if a["classified"] else None,
            "recognition_accuracy": float(np.mean(a["true_scores"])) if a["true_scores"] else None,
        }
    return out


def _match_alert(a: dict, present: dict[int, np.ndarray], gate_m: float) -> tuple[int | None, float]:
    if not present:
        return None, float("inf")
    ids = list(present)
    P = np.array([present[i] for i in ids])
    if a.get("p_enu_m") is not None:
        d = np.linalg.norm(P - np.asarray(a["p_enu_m"], float), axis=1)
    elif a.get("ray_origin_enu_m") is not None:
        o, u = np.asarray(a["ray_origin_enu_m"], float), np.asarray(a["ray_dir_enu"], float)
        u = u / np.linalg.norm(u)
        v = P - o
        d = np.linalg.norm(v - np.maximum(v @ u, 0.0)[:, None] * u, axis=1)
    else:
        return None, float("inf")
    k = int(np.argmin(d))
    return (ids[k], float(d[k])) if d[k] <= gate_m else (None, float(d[k]))


def score_run(truth_records: list[dict], alert_records: list[dict], camera_records: list[dict] | None,
              radar_records: list[dict] | None, site: SiteConfig, track_records: list[dict] | None = None,
              arrival_ns: dict[int, int] | None = None, gospa_c_m: float = 10.0) -> dict:
    """The run's scores (module doc); JSON-ready. ``*_records`` are message dicts."""
    truth = TruthTracks(truth_records)
    gate_m = max(1.0, 3.0 * site.fusion.ray_gate_m)
    per_target: dict[int, dict] = defaultdict(dict)
    sensors = _sensor_scores_from_detections(truth_records, camera_records or [], radar_records or [], per_target)
    # -- fused, from alerts ------------------------------------------------------------
    errs, pred_var, lat_ms, arr_ms = [], [], [], []
    correct = classified = matched = unmatched = 0
    true_scores: list[float] = []
    ids: dict[int, list[tuple[int, int]]] = defaultdict(list)
    covered: set[tuple[int, int]] = set()
    alert_sensor: dict[str, dict] = {}
    fused_by_target: dict[int, list[float]] = defaultdict(list)
    per_bin_alerts: dict[int, dict[int, dict]] = defaultdict(dict)
    for a in sorted(alert_records, key=lambda x: (x["stamp_ns"], x["alert_id"])):
        if a["event"] not in ("new", "update"):  # lost: raised by silence; zone, ack, escalate: scored apart
            continue
        lat_ms.append((a["published_ns"] - a["stamp_ns"]) / 1e6)
        if arrival_ns and a["alert_id"] in arrival_ns:
            arr_ms.append((arrival_ns[a["alert_id"]] - a["stamp_ns"]) / 1e6)
        per_bin_alerts[a["stamp_ns"] // BIN_NS][a["track_id"]] = a
        tid, _ = _match_alert(a, truth.present(a["stamp_ns"]), gate_m)
        if tid is None:
            unmatched += 1
            continue
        matched += 1
        cls = truth.cls[tid]
        ids[tid].append((a["stamp_ns"], a["track_id"]))
        covered.add((tid, a["stamp_ns"] // BIN_NS))
        s = float(a["class_scores"].get(cls, 0.0))
        true_scores.append(s)
        fused_by_target[tid].append(s)
        if a["label"] != "unknown":
            classified += 1
        correct += a["label"] == cls
        if a.get("p_enu_m") is not None:
            errs.append(np.asarray(a["p_enu_m"], float) - truth.position(tid, a["stamp_ns"]))
            if a.get("cov_enu_m2") is not None:
                pred_var.append(float(np.trace(np.asarray(a["cov_enu_m2"], float).reshape(3, 3))))
        for sid, sc in (a.get("sensor_scores") or {}).items():
            st = alert_sensor.setdefault(sid, {"n": 0, "correct": 0, "true": []})
            st["n"] += 1
            st["correct"] += _argmax(sc) == cls
            st["true"].append(float(sc.get(cls, 0.0)))
    # -- coverage and GOSPA --------------------------------------------------------------
    bins = set()
    quiet = set(site.fusion.alerts.track_only_labels)
    for tid in truth.ids:
        if not track_records and truth.cls.get(tid) in quiet:
            continue  # a track-only class (airplane) raises no alert by design: only track lists show it
        for t, seen in truth.visible.get(tid, []):
            if seen:
                bins.add((tid, t // BIN_NS))
    gospas = []
    if track_records:
        for tl in track_records:
            est = [tr["p_enu_m"] for tr in tl["tracks"] if tr["state"] == "confirmed" and tr.get("p_enu_m")]
            t = tl["stamp_ns"]
            present = {k: p for k, p in truth.present(t).items() if truth.seen_by_any(k, t)}
            gospas.append(gospa(est, list(present.values()), gospa_c_m)["distance"])
            for tid, p in present.items():
                if est and np.min(np.linalg.norm(np.asarray(est) - p, axis=1)) <= gate_m:
                    covered.add((tid, t // BIN_NS))
    else:
        for b, by_track in sorted(per_bin_alerts.items()):
            t = b * BIN_NS + BIN_NS // 2
            est = [a["p_enu_m"] for a in by_track.values() if a.get("p_enu_m") is not None]
            present = {k: p for k, p in truth.present(t).items() if (k, b) in bins}
            gospas.append(gospa(est, list(present.values()), gospa_c_m)["distance"])
    fused = {
        "alerts": len(alert_records), "alerts_matched": matched, "alerts_unmatched": unmatched,
        "fraction_correct": correct / matched if matched else None,
        "fraction_correct_of_labelled": correct / classified if classified else None,
        "recognition_accuracy": float(np.mean(true_scores)) if true_scores else None,
        "detection_rate": len(covered & bins) / len(bins) if bins else None,
        "localisation_rmse_m": rmse(errs), "localisation_p50_m": percentile(np.linalg.norm(errs, axis=1), 50)
        if errs else None,
        "predicted_rmse_m": float(np.sqrt(np.mean(pred_var))) if pred_var else None,
        "gospa_mean_m": float(np.mean(gospas)) if gospas else None, "gospa_c_m": gospa_c_m,
        "identity_switches": identity_switches(ids), "targets_tracked": len(ids), "targets": len(truth.ids),
    }
    per_sensor_alerts = {sid: {"fraction_correct": st["correct"] / st["n"], "recognition_accuracy": float(
        np.mean(st["true"])), "alerts": st["n"]} for sid, st in sorted(alert_sensor.items())}
    latency = {"capture_to_publish_ms": {"p50": percentile(lat_ms, 50), "p99": percentile(lat_ms, 99),
                                         "n": len(lat_ms)},
               "capture_to_arrival_ms": {"p50": percentile(arr_ms, 50), "p99": percentile(arr_ms, 99),
                                         "n": len(arr_ms)}}
    return {"site": site.site.name, "sensors": sensors, "sensors_from_alerts": per_sensor_alerts, "fused": fused,
            "latency": latency, "per_target": {int(k): {"cls": truth.cls.get(k), "sensors": v,
                                                        "fused_true_scores": fused_by_target.get(k, [])}
                                               for k, v in per_target.items()} | {
                int(k): {"cls": truth.cls[k], "sensors": {}, "fused_true_scores": v}
                for k, v in fused_by_target.items() if k not in per_target},
            "classes": list(CLASSES)}
