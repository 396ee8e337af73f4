"""Evaluation: GOSPA, run scoring against truth, the paper's table, the eval command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from common.config import load_site
from services.cli import main as cli_main
from services.evaluation.metrics import gospa, identity_switches, rmse
from services.evaluation.paper_table import format_paper_table, paper_columns, paper_table
from services.evaluation.score import score_run
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
from services.fusion.engine import build_engine
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000


def test_gospa_properties():
    X = np.array([[0.0, 0, 0], [10, 0, 0]])
    assert gospa(X, X)["distance"] == 0.0
    g = gospa(X[:1], X, c_m=10.0)  # one missed target costs c^p / 2
    assert g["missed"] == 1 and g["false"] == 0
    assert g["distance"] == pytest.approx(np.sqrt(100 / 2))
    g = gospa(X + [3.0, 4.0, 0.0], X, c_m=10.0)
    assert g["assigned"] == 2 and g["distance"] == pytest.approx(np.sqrt(2 * 25.0))
    far = gospa(X + [50.0, 0, 0], X, c_m=10.0)  # beyond the cut-off: two misses and two false
    assert far["assigned"] == 0 and far["distance"] == pytest.approx(np.sqrt(4 * 50.0))
    assert gospa([], X)["missed"] == 2 and gospa(X, [])["false"] == 2


def test_rmse_and_switches():
    assert rmse([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]) == pytest.approx(np.sqrt(12.5))
    assert rmse([]) is None
    assert identity_switches({1: [(0, 5), (1, 5), (2, 7)], 2: [(0, 6)]}) == 1


def _alerts_json(alerts):
    return [a.model_dump(mode="json") for a in alerts]


def _records(msgs, kind):
    return [m.model_dump(mode="json") for m in msgs if m.kind == kind]


@pytest.mark.parametrize("scenario", ["good-short", "dark-short", "good-long"])
def test_paper_scenarios_fused_never_worse(scenario):
    """The paper's three scenarios on detection-level synthetic input: fused >= better sensor, >= 0.90."""
    site = load_site(SITES / "paper.toml")
    targets = [SyntheticTarget(1, "helicopter", np.array([2.5, 3.3, 2.9]), np.zeros(3), T0),
               SyntheticTarget(2, "quadrotor", np.array([-3.7, 3.1, 2.1]), np.zeros(3), T0)]
    cam_score, rad_score, cams, rads = {"good-short": (0.93, 0.91, None, None), "dark-short": (0.0, 0.92, [], None),
                                        "good-long": (0.9, 0.0, None, [])}[scenario]
    if scenario == "good-long":
        for t in targets:
            t.p0_enu_m = t.p0_enu_m * np.array([1.0, 2.2, 1.6])
    synth = DetectionSynth(site, np.random.default_rng(21), camera_score=cam_score, radar_score=rad_score,
                           range_std_m=0.05)
    out = run_synthetic(build_engine(site), synth, targets, T0, 3.0, camera_ids=cams, radar_ids=rads,
                        camera_fps=10, radar_hz=5)
    score = score_run(out["truth"], _alerts_json(out["alerts"]), _records(out["messages"], "camera_detections"),
                      _records(out["messages"], "radar_detections"), site,
                      track_records=[t.model_dump(mode="json") for t in out["tracks"]])
    f = score["fused"]
    singles = [s["recognition_accuracy"] for s in score["sensors"].values()]
    assert f["recognition_accuracy"] >= max(singles) - 1e-9 and f["recognition_accuracy"] >= 0.90
    assert f["fraction_correct"] == 1.0 and f["identity_switches"] == 0 and f["targets_tracked"] == 2
    assert f["detection_rate"] > 0.6
    cols = paper_columns(score, site)
    assert [c["cls"] for c in cols] == ["helicopter", "quadrotor"]
    text = format_paper_table(scenario, cols)
    assert paper_table(score, site, scenario) == text
    if scenario == "good-short":
        for c in cols:
            assert np.hypot(*(np.array(c["image_px"]) - c["transformed_px"])) < 30
            assert c["improvement"] is not None and c["improvement"] >= 0
    elif scenario == "dark-short":
        assert all(c["image_px"] is None and c["radar_score"] > 0.9 for c in cols)
        assert "Failed" in text
    else:
        assert all(c["radar_enu_m"] is None and c["camera_score"] > 0.85 for c in cols)


def test_demo_localisation_and_eval_command(tmp_path, capsys):
    site = load_site(SITES / "demo.toml")
    targets = [SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([3.0, 1.0, 0.0]), T0),
               SyntheticTarget(2, "helicopter", np.array([80.0, 90.0, 50.0]), np.array([-2.0, 0.0, 0.5]), T0)]
    synth = DetectionSynth(site, np.random.default_rng(5))
    out = run_synthetic(build_engine(site), synth, targets, T0, 6.0, tail_s=2.5)
    truth = tmp_path / "truth.jsonl"
    truth.write_text("\n".join(json.dumps(x) for x in [{"header": True, "site": "demo", "scenario": "syn"},
                                                         *out["truth"]]) + "\n")
    alerts = tmp_path / "alerts.jsonl"
    alerts.write_text("\n".join(json.dumps(a) for a in _alerts_json(out["alerts"])) + "\n")
    rc = cli_main(["eval", str(truth), str(alerts), "--json", "--check"])
    score = json.loads(capsys.readouterr().out)
    assert rc == 0
    f = score["fused"]
    assert f["identity_switches"] == 0 and f["targets_tracked"] == 2 and f["fraction_correct"] == 1.0
    assert f["localisation_rmse_m"] < 1.0 and f["gospa_mean_m"] < 3.0
    assert f["localisation_rmse_m"] <= 1.5 * f["predicted_rmse_m"]
    assert score["latency"]["capture_to_publish_ms"]["p99"] < 1000
    # a run whose labels are all wrong fails the check
    bad = [dict(a, label="bird", class_scores={"helicopter": 0.0, "quadrotor": 0.0, "bird": 1.0})
           for a in _alerts_json(out["alerts"])]
    alerts.write_text("\n".join(json.dumps(a) for a in bad) + "\n")
    assert cli_main(["eval", str(truth), str(alerts), "--check"]) == 5
