"""Scoring a run and the paper tables, on recorded messages made from the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.sensors import build_cameras
from services.sim.paper import claims, format_table, paper_table
from services.sim.scoring import match_tick, score_run
from simulators.scenario import load_scenario
from simulators.truth import FovModel, sensor_schedule, truth_record

ROOT = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000


def _world(name: str):
    sc = load_scenario(ROOT / "deploy" / "scenarios" / f"{name}.toml")
    fov = FovModel(sc.site)
    truth = [truth_record(t, sc.states_at(t.t_s), fov, T0 + int(round(t.t_s * 1e9)), sc.name)
             for t in sensor_schedule(sc.site, sc.duration_s, rates_hz=sc.sensor_rates_hz)]
    return sc, truth


def _recorded(sc, truth, cam_score=0.9, radar_score=0.8, camera_works=True, wrong_class=False, id_switch_at=None):
    """Messages a perfect-ish system would have sent (and the fusion's alerts)."""
    rng = np.random.default_rng(0)
    out = []
    for tr in truth:
        dets = []
        for t in tr["targets"]:
            if not t["in_fov"][tr["sensor"]]:
                continue
            cls = t["cls"] if not wrong_class else ("bird" if t["cls"] != "bird" else "quadrotor")
            if tr["kind"] == "camera":
                if not camera_works:
                    continue
                u, v = np.asarray(t["uv_px"]) + rng.normal(0, 1.0, 2)
                dets.append({"bbox_px": [u - 10, v - 8, u + 10, v + 8], "center_uv_px": [u, v],
                             "class_scores": {cls: cam_score}, "score": 0.9, "track_id": 1})
            else:
                p = np.asarray(t["p_enu_m"]) + rng.normal(0, 0.05, 3)
                dets.append({"p_enu_m": p.tolist(), "class_scores": {cls: radar_score}})
        if tr["kind"] == "camera":
            msg = {"camera_id": tr["sensor"], "stamp_ns": tr["stamp_ns"], "detections": dets}
            out.append({"arrival_ns": tr["stamp_ns"] + 40_000_000, "type": "camera_detections", "msg": msg})
        else:
            msg = {"radar_id": tr["sensor"], "stamp_ns": tr["stamp_ns"], "detections": dets}
            out.append({"arrival_ns": tr["stamp_ns"] + 90_000_000, "type": "radar_detections", "msg": msg})
    aid = 0
    for t in np.arange(0.1, sc.duration_s, 0.5):
        for s in sc.states_at(float(t)):
            cls = s.cls if not wrong_class else "bird"
            track = s.target_id + (100 if id_switch_at is not None and t > id_switch_at else 0)
            fused = max(cam_score if camera_works else 0.0, radar_score)
            a = {"alert_id": aid, "track_id": track, "event": "update", "stamp_ns": T0 + int(t * 1e9),
                 "p_enu_m": (s.p_enu_m + 0.1).tolist(), "label": cls, "class_scores": {cls: fused}}
            out.append({"arrival_ns": a["stamp_ns"] + 120_000_000, "type": "alert", "msg": a})
            aid += 1
    return out


def test_match_tick_gates_camera_by_pixels():
    tr = {"sensor": "c", "targets": [{"in_fov": {"c": True}, "uv_px": [100.0, 100.0], "cls": "bird"}]}
    near = {"detections": [{"center_uv_px": [110.0, 104.0], "bbox_px": [100, 100, 104, 104]}]}
    far = {"detections": [{"center_uv_px": [300.0, 100.0], "bbox_px": [296, 96, 304, 104]}]}
    assert len(match_tick("camera", tr, near)) == 1 and match_tick("camera", tr, far) == []


def test_score_run_perfect_system():
    sc, truth = _world("city-demo")
    s = score_run(sc, T0, truth, _recorded(sc, truth), play_wall_s=sc.duration_s)
    for v in s["sensors"].values():
        if v["detection_rate"] is not None:
            assert v["detection_rate"] == pytest.approx(1.0) and v["classification_accuracy"] == pytest.approx(1.0)
    f = s["fused"]
    assert f["classification_accuracy"] == 1.0 and f["identity_switches"] == 0 and f["alerts_unmatched"] == 0
    assert f["localisation_error_m"]["p50"] == pytest.approx(np.sqrt(3) * 0.1, rel=1e-3)
    assert f["targets_tracked"] == 5 and f["detection_rate"] > 0.9
    assert s["latency"]["alert"]["p50_ms"] == pytest.approx(120.0)


def test_score_run_sees_wrong_classes_and_id_switches():
    sc, truth = _world("city-demo")
    s = score_run(sc, T0, truth, _recorded(sc, truth, wrong_class=True, id_switch_at=20.0))
    assert s["fused"]["classification_accuracy"] < 0.5
    assert s["fused"]["identity_switches"] >= 4
    cams = [v for v in s["sensors"].values() if v["kind"] == "camera" and v["classified"]]
    assert all(v["classification_accuracy"] < 0.5 for v in cams)


def test_paper_table_cells_and_claims():
    sc, truth = _world("paper-good-short")
    t = paper_table(sc, T0, truth, _recorded(sc, truth, cam_score=0.9, radar_score=0.8))
    assert len(t["cells"]) == 4
    v = t["values"][0]
    assert v["camera"] == pytest.approx(0.9) and v["radar"] == pytest.approx(0.8) and v["fused"] == pytest.approx(0.9)
    assert v["improved"] == pytest.approx((0.9 - 0.8) / 0.8)
    cam = build_cameras(sc.site)["cam0"]
    proj, _ = cam.project(np.array([v["radar_enu_m"]]))
    assert np.linalg.norm(proj[0] - np.array(v["uv_px"])) < 15  # the paper's "transformed coordinate" check
    assert t["cells"][0]["Improved accuracy"] == "12.5%"
    assert any("holds" in c for c in claims({"Table 1": t}))
    dark = paper_table(sc, T0, truth, _recorded(sc, truth, camera_works=False))
    assert dark["cells"][0]["Recognition accuracy by YOLOv3"] == "Failed"
    assert "does NOT hold" in claims({"Table 1": dark})[0]
    assert len(format_table("Table 1", "x", t["cells"])) == 11


def test_paper_fused_column_samples_every_fused_window_when_track_lists_were_recorded():
    sc, truth = _world("paper-good-short")
    rec = _recorded(sc, truth, cam_score=0.9, radar_score=0.8)  # alerts carry 0.9 for the true class
    # track lists every 0.2 s: confirmed tracks say 0.6, a tentative one (not fused output yet) says 0.0
    for t in np.arange(0.1, sc.duration_s, 0.2):
        tracks = []
        for s in sc.states_at(float(t)):
            for state, score in (("confirmed", 0.6), ("tentative", 0.0)):
                tracks.append({"track_id": s.target_id, "stamp_ns": T0 + int(t * 1e9), "state": state,
                               "p_enu_m": (s.p_enu_m + 0.1).tolist(), "class_scores": {s.cls: score}})
        rec.append({"arrival_ns": T0 + int(t * 1e9) + 100_000_000, "type": "track_list",
                    "msg": {"stamp_ns": T0 + int(t * 1e9), "tracks": tracks}})
    v = paper_table(sc, T0, truth, rec)["values"][0]
    assert v["fused"] == pytest.approx(0.6)  # from the track lists' confirmed tracks, not the 1 Hz alerts
    assert paper_table(sc, T0, truth, _recorded(sc, truth))["values"][0]["fused"] == pytest.approx(0.9)


def test_a_track_only_class_missing_from_the_alerts_is_not_a_missed_detection():
    """Airplanes are tracks, not alerts (fusion.alerts.track_only_labels): the alert-based
    detection rate leaves them out instead of counting every airplane second as missed."""
    sc, truth = _world("city-demo")
    gone = sc.states_at(10.0)[0].target_id
    rec = [r for r in _recorded(sc, truth) if not (r["type"] == "alert" and r["msg"]["track_id"] == gone)]
    missed = score_run(sc, T0, truth, rec)["fused"]["detection_rate"]
    for tr in truth:
        for t in tr["targets"]:
            if t["target_id"] == gone:
                t["cls"] = "airplane"
    s = score_run(sc, T0, truth, rec)["fused"]
    assert s["detection_rate"] > missed and s["detection_rate"] > 0.9
    assert s["classification_accuracy"] == 1.0
