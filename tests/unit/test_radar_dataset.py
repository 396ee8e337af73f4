"""The classifier's simulated scenes: a second target within two range bins, and a roof under the radar."""

import numpy as np

from common.config import load_site
from services.radar_training.dataset import CROWD_WEAKER_DB, draw_world
from tests.conftest import SITES


def test_a_crowded_scene_has_a_weaker_second_target_within_two_bins_and_a_roof_below():
    site = load_site(SITES / "demo.toml")
    radar = site.radar("west-radar")
    rng = np.random.default_rng(8)
    for _ in range(10):
        w = draw_world(site, radar, rng, crowd_probability=1.0, multipath_probability=1.0)
        assert len(w.states) == 2 and w.crowd == w.states[1].params.cls
        r = [np.linalg.norm(np.asarray(s.p_enu_m) - w.geom.position_enu_m) for s in w.states]
        assert abs(r[1] - r[0]) <= 2.0 * radar.waveform.range_bin_m + 1e-9
        ratio_db = 10 * np.log10(w.states[0].params.body_rcs_m2 / w.states[1].params.body_rcs_m2)
        assert CROWD_WEAKER_DB[0] - 1e-9 <= ratio_db <= CROWD_WEAKER_DB[1] + 1e-9
        assert w.multipath is not None and 1.0 <= w.geom.position_enu_m[2] - w.multipath.surface_z_enu_m <= 4.0
    w = draw_world(site, radar, rng, crowd_probability=0.0, multipath_probability=0.0)
    assert len(w.states) == 1 and w.crowd == "" and w.multipath is None
