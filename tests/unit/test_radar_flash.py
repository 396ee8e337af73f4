"""Published flash rates: within a few percent or null, never a bird's 'flash rate'."""

import numpy as np
import pytest

from common.config import load_site
from common.sensors import build_radar_geometry
from services.radar.chain import process_dwell
from services.radar.classifier import DEFAULT_MODEL_PATH, Classifier
from services.radar.dwell_check import check_dwell
from services.radar.report import to_detection
from services.radar_training.dataset import true_flash_rates
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params
from tests.conftest import SITES

pytestmark = pytest.mark.skipif(not DEFAULT_MODEL_PATH.is_file(), reason="no radar classifier model")


def _run(cls, seed, speed_mps=6.0, range_m=120.0, **fixed):
    site = load_site(SITES / "demo.toml")
    r = site.radar("west-radar")
    g = build_radar_geometry(site, r)
    rng = np.random.default_rng(seed)
    params = draw_params(cls, rng, **fixed)
    hd = rng.uniform(0, 2 * np.pi)
    st = TargetState(1, params, 0.0, g.rae_to_enu(range_m, r.yaw_rad + 0.1, r.pitch_rad),
                     speed_mps * np.array([np.sin(hd), np.cos(hd), 0.0]))
    x = synthesize_dwell(r, g, [st], 0.0, rng)
    res = process_dwell(check_dwell(dwell_message(r, g, x, 0, 0)), r.detection, Classifier())
    t = max(res.targets, key=lambda t: t.detection.snr_db)
    return t, params


@pytest.mark.parametrize("cls,seed", [("helicopter", 1), ("helicopter", 2), ("quadrotor", 3), ("quadrotor", 4)])
def test_a_rotor_flash_rate_is_published_within_3_percent_or_null(cls, seed):
    t, params = _run(cls, seed)
    md = to_detection(t).micro_doppler
    assert t.label == cls
    assert md.flash_confidence is not None and 0 <= md.flash_confidence <= 1
    if md.flash_rate_hz is None:
        assert md.rotation_rate_hz is None and md.blade_count is None
    else:
        assert min(abs(md.flash_rate_hz - f) / f for f in true_flash_rates(params)) < 0.03
        assert md.rotation_rate_hz is not None


def test_a_bird_has_no_flash_rate_and_no_wingbeat_from_one_short_dwell():
    t, _params = _run("bird", 5, speed_mps=8.0, range_m=90.0, wing_span_m=1.0)
    md = to_detection(t).micro_doppler
    assert t.label == "bird"
    assert md.flash_rate_hz is None and md.rotation_rate_hz is None and md.blade_count is None
    assert md.wingbeat_hz is None  # an 82 ms dwell holds under one beat of a 2-12 Hz wingbeat
