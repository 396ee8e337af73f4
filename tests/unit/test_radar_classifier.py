"""The radar classifier: an ONNX model trained here, run by onnxruntime, on fresh simulated dwells."""

import dataclasses
import json

import numpy as np
import onnx
import pytest

from common.config import load_site
from common.sensors import build_radar_geometry
from services.radar.chain import process_dwell
from services.radar.classifier import (
    DEFAULT_MODEL_PATH,
    FEATURE_NAMES,
    RADAR_CLASSES,
    Classifier,
    ClassifierModelError,
    feature_vector,
)
from services.radar.dwell_check import check_dwell
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params
from tests.conftest import ROOT, SITES

CLASSES = RADAR_CLASSES  # the radar scores these three (not the wire's airplane)


def test_model_is_an_onnx_graph_over_the_feature_vector():
    model = onnx.load(str(DEFAULT_MODEL_PATH))
    onnx.checker.check_model(model)
    assert [i.name for i in model.graph.input] == ["features"]
    clf = Classifier()
    rng = np.random.default_rng(0)
    p = clf.probs(rng.normal(size=(5, len(FEATURE_NAMES))).astype(np.float32))
    assert p.shape == (5, 3) and np.allclose(p.sum(axis=1), 1, atol=1e-5) and (p >= 0).all()


def test_classifies_fresh_high_snr_dwells():
    site = load_site(SITES / "demo.toml")
    r = site.radar("east-radar")  # the model was trained on west-radar and rad0 dwells only
    g = build_radar_geometry(site, r)
    clf = Classifier()
    rng = np.random.default_rng(777)
    right = 0
    for k in range(9):
        cls = CLASSES[k % 3]
        st = TargetState(k, draw_params(cls, rng), 0.0,
                         g.rae_to_enu(rng.uniform(70, 150), r.yaw_rad + rng.uniform(-0.3, 0.3), r.pitch_rad),
                         rng.uniform(-6, 6, 3))
        while cls == "bird" and abs(g.radial_velocity_mps(st.p_enu_m, st.v_enu_mps)[0]) < 0.3:
            # a bird slower than 0.3 m/s radially is dropped with still clutter (services.radar.chain._is_still_clutter)
            st = dataclasses.replace(st, v_enu_mps=rng.uniform(-6, 6, 3))
        x = synthesize_dwell(r, g, [st], 0.0, rng)
        res = process_dwell(check_dwell(dwell_message(r, g, x, 0, k)), r.detection, clf)
        assert len(res.targets) >= 1
        t = max(res.targets, key=lambda t: t.detection.snr_db)
        right += t.label == cls
        assert abs(sum(t.class_scores.values()) - 1) < 1e-6
    assert right >= 8


def test_recall_precision_table_for_fusion():
    table = json.loads((ROOT / "deploy" / "models" / "radar_recall_precision.json").read_text())
    for key in ("recall", "precision"):
        assert set(table[key]) == set(CLASSES)
        assert all(0.0 <= v <= 1.0 for v in table[key].values())


def test_confidence_falls_with_snr_and_no_gate_hides_a_weak_dwell():
    """The calibrated model: the same micro-Doppler read at a weaker SNR is never more certain (the
    temperature never falls as the SNR falls), its confidence on the calibration split falls band by
    band with the SNR (a weak echo's features are noisier: the MLP is less sure of them even where the
    fitted temperature is flat), and the demo radar reports it from its detection floor."""
    site = load_site(SITES / "demo.toml")
    r = site.radar("west-radar")
    g = build_radar_geometry(site, r)
    rng = np.random.default_rng(31)
    st = TargetState(1, draw_params("quadrotor", rng), 0.0, g.rae_to_enu(100.0, r.yaw_rad, r.pitch_rad),
                     np.array([3.0, 1.0, 0.0]))
    res = process_dwell(check_dwell(dwell_message(r, g, synthesize_dwell(r, g, [st], 0.0, rng), 0, 0)),
                        r.detection, Classifier())
    t = max(res.targets, key=lambda t: t.detection.snr_db)
    clf = Classifier()
    tops = [clf.probs(feature_vector(t.features, snr)[None])[0].max() for snr in (30.0, 15.0, 7.0)]
    # the MLP never sees the SNR: it acts through the temperature alone, which never rises with the SNR
    assert tops[0] >= tops[1] >= tops[2] > 1.0 / 3.0 + 0.02
    card = json.loads(DEFAULT_MODEL_PATH.with_suffix(".json").read_text())
    log_t = card["log_temperature"]
    assert all(a >= b for a, b in zip(log_t, log_t[1:]))
    conf = list(card["calibration_mean_top_score_per_band"].values())  # bands in SNR order, weakest first
    assert all(a <= b + 0.01 for a, b in zip(conf, conf[1:])) and conf[0] < conf[-1] - 0.1
    assert r.detection.microdoppler_min_snr_db <= r.detection.min_snr_db


def test_a_model_of_other_features_is_refused(tmp_path):
    import shutil

    shutil.copy(DEFAULT_MODEL_PATH, tmp_path / "m.onnx")
    card = json.loads(DEFAULT_MODEL_PATH.with_suffix(".json").read_text())
    card["features"] = card["features"][:-1]
    (tmp_path / "m.json").write_text(json.dumps(card))
    with pytest.raises(ClassifierModelError, match="retrain"):
        Classifier(tmp_path / "m.onnx")
