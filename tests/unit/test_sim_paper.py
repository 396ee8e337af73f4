"""The paper tables' "proposed system" row: the track's class belief, beside the window's rule output."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim.paper import THERMAL_ROWS, claims, format_table, paper_table, thermal_table
from tests.unit.test_scenario_scoring import T0, _recorded, _world


def _track_lists(sc, belief: float | None, window: float) -> list[dict]:
    """Track lists every 0.2 s: one confirmed track on each target (true class ``window`` in
    the window's fused scores, ``belief`` in the belief; no belief field when None)."""
    out = []
    for t in np.arange(0.1, sc.duration_s, 0.2):
        tracks = []
        for s in sc.states_at(float(t)):
            tr = {"track_id": s.target_id, "stamp_ns": T0 + int(t * 1e9), "state": "confirmed",
                  "p_enu_m": (s.p_enu_m + 0.1).tolist(), "class_scores": {s.cls: window}}
            if belief is not None:
                tr["belief"] = {s.cls: belief}
            tracks.append(tr)
        out.append({"arrival_ns": T0 + int(t * 1e9) + 100_000_000, "type": "track_list",
                    "msg": {"stamp_ns": T0 + int(t * 1e9), "tracks": tracks}})
    return out


def test_the_proposed_system_row_is_the_belief_and_the_window_output_is_kept():
    sc, truth = _world("paper-good-short")
    rec = _recorded(sc, truth, cam_score=0.9, radar_score=0.8) + _track_lists(sc, belief=0.97, window=0.6)
    t = paper_table(sc, T0, truth, rec)
    for v in t["values"]:
        assert v["fused"] == pytest.approx(0.97) and v["fused_window"] == pytest.approx(0.6)
        assert v["improved"] == pytest.approx((0.97 - 0.8) / 0.8)
    assert t["cells"][0]["Recognition accuracy by the proposed system"] == "0.97"
    lines = claims({"Table 1": t})
    belief_line = next(c for c in lines if c.startswith("fused score (track belief)"))
    window_line = next(c for c in lines if c.startswith("window's rule output"))
    assert belief_line.endswith("4/4 cells -- holds")
    assert window_line.endswith("0/4 cells -- does NOT hold")  # 0.6 against a camera at 0.9


def test_recordings_without_the_belief_fall_back_to_the_window_output():
    sc, truth = _world("paper-good-short")
    rec = _recorded(sc, truth, cam_score=0.9, radar_score=0.8) + _track_lists(sc, belief=None, window=0.6)
    v = paper_table(sc, T0, truth, rec)["values"][0]
    assert v["fused"] == pytest.approx(0.6) and v["fused_window"] == pytest.approx(0.6)


def test_alerts_give_their_belief_when_no_track_lists_were_recorded():
    sc, truth = _world("paper-good-short")
    rec = _recorded(sc, truth, cam_score=0.9, radar_score=0.8)  # alerts: class_scores 0.9 for the true class
    for r in rec:
        if r["type"] == "alert":
            r["msg"]["belief"] = {r["msg"]["label"]: 0.99}
    v = paper_table(sc, T0, truth, rec)["values"][0]
    assert v["fused"] == pytest.approx(0.99) and v["fused_window"] == pytest.approx(0.9)


def test_table_2t_adds_the_thermal_cameras_rows_and_checks_its_claim():
    sc, truth = _world("paper-poor-short-thermal")
    rec = _recorded(sc, truth, cam_score=0.85, radar_score=0.8) + _track_lists(sc, belief=0.9, window=0.85)
    for r in rec:  # the night: the visible camera sends empty messages, the thermal camera and the radar work
        if r["type"] == "camera_detections" and r["msg"]["camera_id"] == "cam0":
            r["msg"]["detections"] = []
    t = thermal_table(sc, T0, truth, rec)
    assert t["thermal_camera"] == "tcam0"
    for cell, v in zip(t["cells"], t["values"], strict=True):
        assert cell["Coordinate in the image"] == "Failed" and v["camera"] is None
        assert cell["Recognition accuracy by the thermal camera"] == "0.85" and v["thermal"] == pytest.approx(0.85)
        assert cell["Coordinate in the thermal image"].startswith("(")
        assert v["improved"] == pytest.approx((0.9 - 0.8) / 0.8) and cell["Improved accuracy"] == "12.5%"
    lines = claims({"Table 2T": t})
    assert any(c.startswith("Table 2T") and c.count("-- holds") == 3 for c in lines), lines
    assert next(c for c in lines if c.startswith("fused score")).endswith("4/4 cells -- holds")
    assert format_table("Table 2T", "x", t["cells"], rows=THERMAL_ROWS)[6].startswith("Coordinate in the thermal image")
