"""Tracker lifecycle on detections made from synthetic truth: what gets confirmed (and alerts)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from common.config import load_site
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget, run_synthetic
from services.fusion.engine import build_engine
from services.fusion.tracker import TrackerParams
from tests.conftest import SITES

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def demo():
    return load_site(SITES / "demo.toml")


def run_with_radar_outliers(site, params: TrackerParams) -> tuple[dict, SyntheticTarget, SyntheticTarget]:
    """One quadrotor seen by every sensor; west-radar also reports it 10 m off, every dwell,
    with its usual (small) covariance -- a direction-finding outlier that persists while
    the geometry does, as recorded in the city-demo run. The other sensors see nothing there."""
    real = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([2.0, 0.5, 0.0]), T0)
    phantom = SyntheticTarget(2, "quadrotor", real.p0_enu_m + np.array([0.0, 10.0, 0.0]), real.v_enu_mps, T0)
    out = run_synthetic(build_engine(site, params=params), DetectionSynth(site, np.random.default_rng(11)),
                        [real], T0, 3.0, camera_fps=5.0, radar_hz=4.0, tail_s=3.0,
                        visible=lambda s, _t: [real, phantom] if s == "west-radar" else [real])
    return out, real, phantom


def near(p, target, t_ns, tol_m=3.0) -> bool:
    return p is not None and float(np.linalg.norm(np.asarray(p) - target.p_at(t_ns))) < tol_m


def test_track_fed_by_one_radars_outliers_is_not_confirmed(demo):
    out, real, phantom = run_with_radar_outliers(demo, TrackerParams())
    # the outliers do start a track (tentative), but it never confirms, so it never alerts
    at_phantom = [tr for tl in out["tracks"] for tr in tl.tracks if near(tr.p_enu_m, phantom, tr.stamp_ns)]
    assert at_phantom and all(tr.state == "tentative" for tr in at_phantom)
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) == 1 and near(new[0].p_enu_m, real, new[0].stamp_ns) and new[0].label == "quadrotor"
    assert {a.track_id for a in out["alerts"]} == {new[0].track_id}


def test_without_the_support_rule_the_outliers_raise_a_second_alert(demo):
    """The same run with the support requirement off: the mechanism the rule stops."""
    out, _, phantom = run_with_radar_outliers(demo, replace(TrackerParams(), confirm_min_support=0.0))
    new = [a for a in out["alerts"] if a.event == "new"]
    assert len(new) >= 2  # the ghost confirms, is dropped by its quality, restarts and confirms again
    assert sum(near(a.p_enu_m, phantom, a.stamp_ns) for a in new) == len(new) - 1
