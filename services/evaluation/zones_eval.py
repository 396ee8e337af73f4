"""Zone events scored against the simulator's truth: entries found, delay, false zone alerts.

Truth: :func:`simulators.truth.zone_visits` (when each target's true position is inside each
zone; the fusion engine never sees it). Events: the ``zone_*`` alerts of a run.

* **true entry** -- a visit of a target whose class a rule of that zone names (an *alerting
  class* there). A visit that starts at the target's first appearance (it appears inside) is
  an *initial* visit, scored apart: no sensor could have seen it cross the boundary.
* **found** -- a ``zone_enter`` alert for that zone, one-to-one, whose position lies within
  ``GATE_M`` of the target's true position at the alert's capture time (a bearing-only alert:
  within ``GATE_M`` of its ray), published from ``EARLY_S`` before to ``LATE_S`` after the true
  entry. Delay = ``published_ns`` - true entry time (capture clock).
* **false zone alert** -- a ``zone_enter``, ``zone_dwell`` or ``escalate`` of severity
  ``warning`` or ``critical`` that no true, non-allow-listed visit of an alerting-class target
  explains (same zone, the target inside within ``EARLY_S`` .. ``LATE_S`` of the alert's capture
  time, within ``GATE_M``): a bird, an allow-listed flight raised above ``info``, or a track where
  no target was. Counted per hour of simulated time.

:func:`synthetic_run` replays a scenario's true trajectories through the engine with detections
from the site's sensor models (``services.evaluation.synthetic``: pixel and radar noise, a
per-sensor detection probability); :func:`score_zone_events` scores any run's alerts.
"""

from __future__ import annotations

import numpy as np

from services.evaluation.synthetic import DetectionSynth, run_synthetic

__all__ = ["EARLY_S", "GATE_M", "LATE_S", "ScenarioTarget", "replay_recorded", "score_zone_events", "summarise",
           "synthetic_run", "zone_lines", "zone_summary"]

GATE_M = 15.0   # alert position to the true target
EARLY_S = 2.0   # an entry event may come this early (the covariance straddles the edge)
LATE_S = 5.0    # ... or this late and still count as found (its delay is measured)
ALERTING = ("zone_enter", "zone_dwell", "escalate")


class ScenarioTarget:
    """A scenario target seen as :class:`services.evaluation.synthetic.SyntheticTarget` (``p_at``)."""

    def __init__(self, scenario, target_id: int, cls: str, size_m: float, t0_ns: int):
        self.scenario, self.target_id, self.cls, self.size_m, self.t0_ns = scenario, target_id, cls, size_m, t0_ns
        self.v_enu_mps = np.zeros(3)

    def state(self, t_ns: int):
        for s in self.scenario.states_at((t_ns - self.t0_ns) * 1e-9):
            if s.target_id == self.target_id:
                self.v_enu_mps = np.asarray(s.v_enu_mps, float)
                return s
        return None

    def p_at(self, t_ns: int) -> np.ndarray:
        s = self.state(t_ns)
        return np.full(3, 1e5) if s is None else np.asarray(s.p_enu_m, float)  # absent: far outside every view


def synthetic_run(scenario, seed: int, t0_ns: int = 1_800_000_000_000_000_000, p_detect: float = 0.85,
                  camera_score: float = 0.75, radar_score: float = 0.7) -> dict:
    """The engine over the scenario's true trajectories, detections from the sensor models.

    Each sensor misses each target with probability ``1 - p_detect`` per frame or dwell; the
    rates are the scenario's (``camera_fps``, ``radar_dwell_rate_hz``) or the site's.
    Returns :func:`services.evaluation.synthetic.run_synthetic`'s dict plus ``t0_ns``.
    """
    from services.fusion.engine import build_engine

    site = scenario.site
    rng = np.random.default_rng(seed)
    synth = DetectionSynth(site, rng, camera_score=camera_score, radar_score=radar_score)
    targets = [ScenarioTarget(scenario, tid, p.cls, p.size_m, t0_ns) for tid, p in scenario.target_params.items()]
    rates = scenario.sensor_rates_hz
    cam_fps = min(rates[c.id] for c in site.cameras)
    rad_hz = min(rates[r.id] for r in site.radars)
    drop = np.random.default_rng(seed + 10_000)

    def visible(_sensor, t_ns):
        return [t for t in targets if t.state(t_ns) is not None and drop.uniform() < p_detect]

    engine = build_engine(site)
    out = run_synthetic(engine, synth, targets, t0_ns, scenario.duration_s, camera_fps=cam_fps, radar_hz=rad_hz,
                        visible=visible, tail_s=3.0)
    out["t0_ns"] = t0_ns
    return out


def replay_recorded(recorded_path, scenario, tick_s: float = 0.02) -> dict:
    """The engine over a recorded run's detections (the run recorder's JSON lines: the rendered
    frames' detector output and the radar agents' dwells), each admitted at its recorded
    arrival time, the engine stepped every ``tick_s`` of that clock. Returns ``{"alerts"}``."""
    import json

    from common.messages import CameraDetections, RadarDetections
    from services.fusion.engine import build_engine

    msgs = []
    with open(recorded_path, encoding="utf-8") as f:
        for line in f:
            rec = json.loads(line)
            if rec.get("type") == "camera_detections":
                msgs.append((rec["arrival_ns"], CameraDetections.model_validate(rec["msg"])))
            elif rec.get("type") == "radar_detections":
                msgs.append((rec["arrival_ns"], RadarDetections.model_validate(rec["msg"])))
    msgs.sort(key=lambda m: m[0])
    engine = build_engine(scenario.site, scenario.site_path.parent if scenario.site_path else None)
    alerts, i, tick = [], 0, int(tick_s * 1e9)
    now = msgs[0][0] if msgs else 0
    end = (msgs[-1][0] if msgs else 0) + int(3e9)
    while now <= end:
        while i < len(msgs) and msgs[i][0] <= now:
            arrival, m = msgs[i]
            (engine.admit_camera if m.kind == "camera_detections" else engine.admit_radar)(m, arrival)
            i += 1
        alerts += engine.step(now).alerts
        now += tick
    return {"alerts": alerts}


def _alert_pos(a) -> np.ndarray | None:
    return None if a.p_enu_m is None else np.asarray(a.p_enu_m, float)


def _near(a, p_true: np.ndarray) -> bool:
    p = _alert_pos(a)
    if p is not None:
        return float(np.linalg.norm(p - p_true)) <= GATE_M
    if a.ray_origin_enu_m is None:
        return False
    o, d = np.asarray(a.ray_origin_enu_m, float), np.asarray(a.ray_dir_enu, float)
    rel = p_true - o
    return float(np.linalg.norm(rel - (rel @ d) * d)) <= GATE_M


def score_zone_events(scenario, alerts: list, t0_ns: int) -> dict:
    """Entries found, their delays and the false zone alerts of one run (see the module docstring)."""
    from simulators.truth import zone_visits

    site = scenario.site
    visits = zone_visits(scenario)
    alerting = {z.name: {c for r in z.rules for c in r.classes} for z in site.zones}
    allowed = {z.name: [a for a in site.allow if z.name in a.zones] for z in site.zones}
    starts = {tid: s for tid, (_c, s, _e) in scenario.appearances.items()}
    events = [a for a in alerts if a.event.startswith("zone_") or a.event == "escalate"]
    enters = [a for a in events if a.event == "zone_enter"]
    used: set[int] = set()
    rows = []
    for v in visits:
        if v["cls"] not in alerting[v["zone"]]:
            continue
        t_ns = t0_ns + int(v["enter_s"] * 1e9)
        found = None
        for a in sorted(enters, key=lambda a: a.published_ns):
            if a.alert_id in used or a.zone != v["zone"]:
                continue
            if not (t_ns - EARLY_S * 1e9 <= a.published_ns <= t_ns + LATE_S * 1e9):
                continue
            st = ScenarioTarget(scenario, v["target_id"], v["cls"], 0.0, t0_ns).state(a.stamp_ns)
            if st is not None and _near(a, np.asarray(st.p_enu_m, float)):
                found = a
                used.add(a.alert_id)
                break
        is_allowed = any(not e.classes or v["cls"] in e.classes for e in allowed[v["zone"]])
        rows.append({**v, "initial": v["enter_s"] <= starts[v["target_id"]] + 1e-6, "allowed": is_allowed,
                     "found": found is not None, "delay_s": None if found is None else (found.published_ns - t_ns) * 1e-9,
                     "severity": None if found is None else found.severity})
    false = []
    for a in events:
        if a.event not in ALERTING or a.severity not in ("warning", "critical"):
            continue
        ok = False
        for v in visits:
            if v["zone"] != a.zone or v["cls"] not in alerting[v["zone"]]:
                continue
            if any(not e.classes or v["cls"] in e.classes for e in allowed[v["zone"]]):
                continue  # an allow-listed flight must stay info
            enter_ns = t0_ns + int(v["enter_s"] * 1e9)
            exit_ns = t0_ns + int((v["exit_s"] if v["exit_s"] is not None else 1e9) * 1e9)
            if enter_ns - EARLY_S * 1e9 <= a.stamp_ns <= exit_ns + LATE_S * 1e9:
                st = ScenarioTarget(scenario, v["target_id"], v["cls"], 0.0, t0_ns).state(a.stamp_ns)
                if st is not None and _near(a, np.asarray(st.p_enu_m, float)):
                    ok = True
                    break
        if not ok:
            false.append({"alert_id": a.alert_id, "event": a.event, "zone": a.zone, "label": a.label,
                          "severity": a.severity, "allowed": a.allowed, "t_s": round((a.stamp_ns - t0_ns) * 1e-9, 2)})
    return {"scenario": scenario.name, "duration_s": scenario.duration_s, "entries": rows, "false_alerts": false,
            "zone_events": {e: sum(a.event == e for a in events) for e in ("zone_enter", "zone_dwell", "zone_exit",
                                                                           "zone_approach", "escalate")}}


def summarise(scores: list[dict]) -> dict:
    """Totals over runs: entry recall (crossings; initial visits apart), delays, false alerts per hour."""
    cross = [r for s in scores for r in s["entries"] if not r["initial"]]
    init = [r for s in scores for r in s["entries"] if r["initial"]]
    delays = [r["delay_s"] for r in cross if r["found"]]
    hours = sum(s["duration_s"] for s in scores) / 3600.0
    n_false = sum(len(s["false_alerts"]) for s in scores)
    allowed = [r for r in cross + init if r["allowed"] and r["found"]]
    return {"runs": len(scores), "simulated_h": round(hours, 3),
            "entries": len(cross), "entries_found": sum(r["found"] for r in cross),
            "entry_recall": None if not cross else round(sum(r["found"] for r in cross) / len(cross), 4),
            "delay_median_s": None if not delays else round(float(np.median(delays)), 3),
            "delay_p90_s": None if not delays else round(float(np.percentile(delays, 90)), 3),
            "initial_visits": len(init), "initial_found": sum(r["found"] for r in init),
            "false_alerts": n_false, "false_alerts_per_h": None if hours == 0 else round(n_false / hours, 2),
            "allowed_entries_info": sum(r["severity"] == "info" for r in allowed), "allowed_entries": len(allowed)}


def zone_summary(scenario, recorded: list[dict], t0_ns: int, speed: float = 1.0) -> dict | None:
    """A recorded sim run's zone events (counts by event, severity and zone) and their score
    against the truth (None for a site without zones; no score at a playback speed other than 1)."""
    from common.messages import Alert

    if not scenario.site.zones:
        return None
    alerts = []
    for r in recorded:
        if r.get("type") == "alert":
            try:
                alerts.append(Alert.model_validate(r["msg"]))
            except ValueError:
                continue
    counts: dict[str, int] = {}
    for a in alerts:
        if a.event.startswith("zone_") or a.event in ("escalate", "ack"):
            k = f"{a.event} {a.zone or '-'} {a.severity}"
            counts[k] = counts.get(k, 0) + 1
    out = {"events": dict(sorted(counts.items()))}
    if abs(speed - 1.0) < 1e-9:
        s = score_zone_events(scenario, alerts, int(t0_ns))
        out["score"] = summarise([s])
        out["false_alerts"] = s["false_alerts"]
    return out


def zone_lines(z: dict | None) -> list[str]:
    """The summary's zone lines (``services.sim.run_cmd.summary_lines``)."""
    if not z:
        return []
    ev = ", ".join(f"{k} x{v}" for k, v in z["events"].items()) or "none"
    out = [f"zone events (event zone severity): {ev}"]
    sc = z.get("score")
    if sc:
        out.append(f"zones vs truth: entries found {sc['entries_found']}/{sc['entries']}, median delay "
                   f"{sc['delay_median_s']} s, initial visits found {sc['initial_found']}/{sc['initial_visits']}, "
                   f"false zone alerts {sc['false_alerts']}, allow-listed entries raised as info "
                   f"{sc['allowed_entries_info']}/{sc['allowed_entries']}")
    return out
