"""Scoring a simulated run: what the system reported against what was true.

Inputs are the recorded messages (:mod:`services.sim.recorder`), the truth lines written
by playback (:mod:`simulators.truth`) and the scenario itself (for the truth at an
alert's capture time). Nothing here is seen by the agents.

* per sensor -- each truth line is one sensor tick; the detections message with the same
  sensor and ``stamp_ns`` is matched to the in-FOV targets with Hungarian assignment
  (camera: pixel distance to the projected true centre, gated at ``max(25 px, 3 x box
  size)``; radar: ENU distance, gated at ``max(1 m, 0.2 x range)``). Detection rate =
  matched / in-FOV; accuracy = argmax class = true class among matched detections that
  carry class scores; mean true-class score (the paper's tables); false alarms.
* fused -- every alert is matched to the nearest true target at its capture time (3D
  distance, or distance to the ray for a single-camera alert), gated at
  ``max(1 m, 3 x fusion.ray_gate_m)``. Accuracy = label = true class; localisation error;
  identity switches = changes of track id along each target's matched alerts; detection
  rate = share of 1 s bins with the target in some sensor's view that saw a matching alert
  (targets of a ``fusion.alerts.track_only_labels`` class, airplanes by default, raise no
  alerts by design and are left out of it).
* latency -- recorder arrival minus capture stamp (alerts: end to end; detections: agent).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = [
    "MessageIndex",
    "alert_gate_m",
    "match_alert",
    "match_tick",
    "percentile",
    "score_run",
    "tick_tolerance_ns",
]


def percentile(values, q: float) -> float | None:
    return None if len(values) == 0 else float(np.percentile(np.asarray(values, float), q))


def _argmax(scores: dict) -> str | None:
    if not scores:
        return None
    return max(scores.items(), key=lambda kv: kv[1])[0]


def _assign(cost: np.ndarray, gate: np.ndarray) -> list[tuple[int, int]]:
    """Hungarian assignment with per-pair gates; returns (row, col) pairs within the gate."""
    if cost.size == 0:
        return []
    big = 1e9
    c = np.where(cost <= gate, cost, big)
    rows, cols = linear_sum_assignment(c)
    return [(int(r), int(k)) for r, k in zip(rows, cols) if c[r, k] < big]


def match_tick(kind: str, truth: dict, det_msg: dict | None) -> list[tuple[dict, dict, float]]:
    """Match one sensor tick's detections to its in-FOV true targets.

    Returns (truth target, detection, error) triples; the error is in pixels (camera) or
    metres (radar).
    """
    sensor = truth["sensor"]
    targets = [t for t in truth["targets"] if t["in_fov"].get(sensor)]
    dets = det_msg["detections"] if det_msg else []
    if not targets or not dets:
        return []
    if kind == "camera":
        tp = np.array([t["uv_px"] for t in targets], float).reshape(-1, 2)
        dp = np.array([d["center_uv_px"] for d in dets], float).reshape(-1, 2)
        size = np.array([max(d["bbox_px"][2] - d["bbox_px"][0], d["bbox_px"][3] - d["bbox_px"][1]) for d in dets])
        gate = np.broadcast_to(np.maximum(25.0, 3.0 * size)[None, :], (len(tp), len(dp)))
    else:
        tp = np.array([t["p_enu_m"] for t in targets], float).reshape(-1, 3)
        dp = np.array([d["p_enu_m"] for d in dets], float).reshape(-1, 3)
        rng = np.array([t["range_m"] or 0.0 for t in targets], float)
        gate = np.broadcast_to(np.maximum(1.0, 0.2 * rng)[:, None], (len(tp), len(dp)))
    cost = np.linalg.norm(tp[:, None, :] - dp[None, :, :], axis=2)
    return [(targets[ti], dets[di], float(cost[ti, di])) for ti, di in _assign(cost, gate)]


def _score_sensor_tick(kind: str, truth: dict, det_msg: dict | None, acc: dict) -> None:
    sensor = truth["sensor"]
    n_dets = len(det_msg["detections"]) if det_msg else 0
    acc["ticks"] += 1
    acc["ticks_with_message"] += det_msg is not None
    acc["in_fov"] += sum(1 for t in truth["targets"] if t["in_fov"].get(sensor))
    pairs = match_tick(kind, truth, det_msg)
    acc["matched"] += len(pairs)
    acc["false_alarms"] += n_dets - len(pairs)
    for tgt, det, err in pairs:
        cls = tgt["cls"]
        scores = det["class_scores"]
        acc["error"].append(err)
        acc["true_score"][cls].append(float(scores.get(cls, 0.0)))
        guess = _argmax(scores)
        if guess is not None and max(scores.values()) > 0:
            acc["classified"] += 1
            acc["correct"] += guess == cls
            acc["per_class"][cls][0] += guess == cls
            acc["per_class"][cls][1] += 1


class MessageIndex:
    """Detections messages by sensor, found by the nearest capture stamp within a tolerance.

    Agents may stamp a dwell at its start or its middle; a frame or dwell is the message of
    the same sensor whose stamp lies within ``0.45 x`` the sensor's tick period.
    """

    def __init__(self, recorded: list[dict]):
        by: dict[str, list[tuple[int, dict]]] = defaultdict(list)
        for rec in recorded:
            typ = rec.get("type")
            if typ in ("camera_detections", "radar_detections"):
                m = rec["msg"]
                by[m["camera_id"] if typ == "camera_detections" else m["radar_id"]].append((m["stamp_ns"], m))
        self._stamps, self._msgs = {}, {}
        for sid, items in by.items():
            items.sort(key=lambda x: x[0])
            self._stamps[sid] = np.array([x[0] for x in items], np.int64)
            self._msgs[sid] = [x[1] for x in items]

    def find(self, sensor_id: str, stamp_ns: int, tol_ns: int) -> dict | None:
        st = self._stamps.get(sensor_id)
        if st is None or not len(st):
            return None
        i = int(np.searchsorted(st, stamp_ns))
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(st) and abs(int(st[j]) - stamp_ns) <= tol_ns:
                if best is None or abs(int(st[j]) - stamp_ns) < abs(int(st[best]) - stamp_ns):
                    best = j
        return None if best is None else self._msgs[sensor_id][best]


def tick_tolerance_ns(scenario, speed: float = 1.0) -> dict[str, int]:
    """Half (0.45 x) each sensor's tick period on the capture clock, ns."""
    return {sid: int(0.45e9 / (hz * speed)) for sid, hz in scenario.sensor_rates_hz.items()}


def _new_acc() -> dict:
    return {"ticks": 0, "ticks_with_message": 0, "in_fov": 0, "matched": 0, "false_alarms": 0, "classified": 0,
            "correct": 0, "error": [], "true_score": defaultdict(list), "per_class": defaultdict(lambda: [0, 0])}


def _finish_acc(kind: str, acc: dict) -> dict:
    return {
        "kind": kind,
        "ticks": acc["ticks"],
        "messages_received": acc["ticks_with_message"],
        "detection_rate": None if acc["in_fov"] == 0 else acc["matched"] / acc["in_fov"],
        "classification_accuracy": None if acc["classified"] == 0 else acc["correct"] / acc["classified"],
        "classified": acc["classified"],
        "false_alarms": acc["false_alarms"],
        "mean_true_class_score": {c: float(np.mean(v)) for c, v in acc["true_score"].items()},
        "per_class_accuracy": {c: ok / n for c, (ok, n) in acc["per_class"].items() if n},
        ("pixel_error_px" if kind == "camera" else "position_error_m"): percentile(acc["error"], 50),
    }


def _ray_distance(p: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> float:
    d = direction / np.linalg.norm(direction)
    v = p - origin
    return float(np.linalg.norm(v - max(float(v @ d), 0.0) * d))


def alert_gate_m(site) -> float:
    return max(1.0, 3.0 * site.fusion.ray_gate_m)


def match_alert(scenario, t0_ns: int, alert: dict, gate_m: float, speed: float = 1.0):
    """The true target an alert is about: (TargetState, distance m, scenario t_s) or None.

    ``speed``: the playback speed (capture stamps advance ``1 / speed`` ns per scenario ns).
    """
    t_s = (alert["stamp_ns"] - t0_ns) / 1e9 * speed
    states = scenario.states_at(t_s)
    if not states:
        return None
    if alert.get("p_enu_m") is not None:
        p = np.asarray(alert["p_enu_m"], float)
        d = [float(np.linalg.norm(s.p_enu_m - p)) for s in states]
    elif alert.get("ray_origin_enu_m") is not None and alert.get("ray_dir_enu") is not None:
        o, u = np.asarray(alert["ray_origin_enu_m"], float), np.asarray(alert["ray_dir_enu"], float)
        d = [_ray_distance(s.p_enu_m, o, u) for s in states]
    else:
        return None
    k = int(np.argmin(d))
    return None if d[k] > gate_m else (states[k], d[k], t_s)


def score_run(scenario, t0_ns: int, truth_records: list[dict], recorded: list[dict],
              play_wall_s: float | None = None, speed: float = 1.0) -> dict:
    """The run summary (see the module docstring); JSON-ready."""
    site = scenario.site
    kinds = {c.id: "camera" for c in site.cameras} | {r.id: "radar" for r in site.radars}
    index = MessageIndex(recorded)
    tol = tick_tolerance_ns(scenario, speed)
    alerts, arrivals = [], {"alert": [], "camera_detections": [], "radar_detections": []}
    counts = defaultdict(int)
    for rec in recorded:
        typ = rec.get("type")
        if typ in ("camera_detections", "radar_detections"):
            m = rec["msg"]
            arrivals[typ].append((rec["arrival_ns"] - m["stamp_ns"]) / 1e6)
            counts[typ] += 1
        elif typ == "alert":
            alerts.append(rec["msg"])
            if rec["msg"].get("event") != "lost":  # 'lost' is raised on purpose seconds after the last capture
                arrivals["alert"].append((rec["arrival_ns"] - rec["msg"]["stamp_ns"]) / 1e6)
            counts[typ] += 1
        elif typ == "track_list":
            counts[typ] += 1
    # -- per sensor ------------------------------------------------------------------
    accs: dict[str, dict] = {}
    fov_bins: dict[tuple[int, int], str] = {}  # (target, 1 s bin) -> cls, where some sensor saw it
    for tr in truth_records:
        sid = tr["sensor"]
        if sid not in kinds:
            continue
        acc = accs.setdefault(sid, _new_acc())
        _score_sensor_tick(kinds[sid], tr, index.find(sid, tr["stamp_ns"], tol[sid]), acc)
        for t in tr["targets"]:
            if t["in_fov"].get(sid):
                fov_bins[(t["target_id"], int(tr["t_s"]))] = t["cls"]
    sensors = {sid: _finish_acc(kinds[sid], acc) for sid, acc in sorted(accs.items())}
    quiet = set(site.fusion.alerts.track_only_labels)  # airplanes by default: tracks, never alerts
    alert_bins = {k for k, c in fov_bins.items() if c not in quiet}
    # -- fused -----------------------------------------------------------------------
    gate_m = alert_gate_m(site)
    loc_err, correct, classified = [], 0, 0
    seen_bins: set[tuple[int, int]] = set()
    id_seq: dict[int, list[int]] = defaultdict(list)
    true_scores: dict[str, list[float]] = defaultdict(list)
    unmatched = 0
    for a in sorted(alerts, key=lambda x: (x["stamp_ns"], x["alert_id"])):
        if a["event"] not in ("new", "update"):  # lost: raised by silence; zone/ack/escalate: zones_eval
            continue
        m = match_alert(scenario, t0_ns, a, gate_m, speed)
        if m is None:
            unmatched += 1
            continue
        s, dist, t_s = m
        if a.get("p_enu_m") is not None:
            loc_err.append(dist)
        seen_bins.add((s.target_id, int(t_s)))
        id_seq[s.target_id].append(a["track_id"])
        true_scores[s.cls].append(float(a["class_scores"].get(s.cls, 0.0)))
        if a["label"] != "unknown":
            classified += 1
            correct += a["label"] == s.cls
    switches = sum(sum(1 for x, y in zip(seq, seq[1:]) if x != y) for seq in id_seq.values())
    fused = {
        "alerts": len(alerts),
        "alerts_unmatched": unmatched,
        "classification_accuracy": None if classified == 0 else correct / classified,
        "detection_rate": None if not alert_bins else len(seen_bins & alert_bins) / len(alert_bins),
        "localisation_error_m": {"p50": percentile(loc_err, 50), "p90": percentile(loc_err, 90),
                                 "mean": None if not loc_err else float(np.mean(loc_err))},
        "identity_switches": switches,
        "targets_tracked": len(id_seq),
        "mean_true_class_score": {c: float(np.mean(v)) for c, v in true_scores.items()},
    }
    lat = {k: {"p50_ms": percentile(v, 50), "p99_ms": percentile(v, 99), "n": len(v)} for k, v in arrivals.items()}
    rates = {k: (v / play_wall_s if play_wall_s else None) for k, v in counts.items()}
    return {"scenario": scenario.name, "sensors": sensors, "fused": fused, "latency": lat,
            "messages": dict(counts), "messages_per_s": rates}
