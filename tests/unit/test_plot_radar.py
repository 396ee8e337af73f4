"""Plot-level radars: the [[plot_radars]] entry, fusion's view of it, and the report converter."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from common.config import ConfigError, validate_site
from common.sensors import build_radar_geometry
from services.fusion.observations import SensorSuite, scores_vector
from services.interop.plots import PlotBridge, parse_listen
from services.interop.plots_convert import PlotError, parse_report, to_message
from tests.conftest import SITES

PLOT = {"id": "roof-plots", "rooftop": "north", "yaw_deg": 180.0, "pitch_deg": 10.0, "max_range_m": 1500.0,
        "min_range_m": 20.0, "sector_az_deg": 120.0, "sector_el_deg": 60.0, "update_rate_hz": 2.0,
        "accuracy": {"range_std_m": 2.0, "az_std_deg": 0.5, "el_std_deg": 1.0}}


def site_with(*plots, drop_others: bool = False):
    data = tomllib.loads((SITES / "demo.toml").read_text())
    if drop_others:
        data["cameras"], data["radars"] = [], []
    data["plot_radars"] = list(plots)
    return validate_site(data, "test")


def report(**kw) -> bytes:
    body = {"format": "uavfuse-plots/1", "radar_id": "roof-plots", "stamp_ns": 1_766_260_000_000_000_000,
            "plots": [{"range_m": 180.0, "az_deg": 175.0, "el_deg": 5.0, "snr_db": 15.0}]}
    body.update(kw)
    return json.dumps(body).encode()


def test_a_site_of_plot_radars_only_is_valid_and_fusion_covers_it():
    site = site_with(PLOT, drop_others=True)
    assert [r.id for r in site.all_radars] == ["roof-plots"] and site.plot_radar("roof-plots").dwell_rate_hz == 2.0
    suite = SensorSuite(site)
    north = np.array([100.0, 170.0, 35.0])
    ahead = north + [0.0, -300.0, 40.0]      # south of the roof, in the 120 deg sector
    behind = north + [0.0, 300.0, 40.0]      # north: outside
    far = north + [0.0, -1600.0, 100.0]      # beyond max range
    assert suite.kind_of["roof-plots"] == "radar"
    assert suite.sees_many("roof-plots", np.array([ahead, behind, far])).tolist() == [True, False, False]
    assert suite.sees("roof-plots", ahead) and not suite.sees("roof-plots", behind)


@pytest.mark.parametrize("change, field", [
    ({"min_range_m": 2000.0}, "plot_radars.0"),
    ({"sector_az_deg": 400.0}, "plot_radars.0.sector_az_deg"),
    ({"rooftop": "nowhere"}, "plot_radars.0.rooftop"),
    ({"id": "west-cam1"}, "plot_radars.0.id"),
    ({"accuracy": {"range_std_m": 0.0, "az_std_deg": 1.0, "el_std_deg": 1.0}}, "plot_radars.0.accuracy.range_std_m"),
])
def test_bad_plot_radar_entries_are_refused_with_their_field_path(change, field):
    with pytest.raises(ConfigError) as e:
        site_with({**PLOT, **change})
    assert any(path.startswith(field) for path, _ in e.value.problems), e.value.problems


def test_a_site_angle_plot_lands_where_the_radar_model_says():
    site = site_with(PLOT)
    radar = site.plot_radar("roof-plots")
    geo = build_radar_geometry(site, radar)
    rep = parse_report(report(), radar)
    msg, outside = to_message(rep, radar, geo, "demo", 7)
    assert outside == 0 and msg.seq == 7 and msg.radar_id == "roof-plots" and msg.rooftop == "north"
    d = msg.detections[0]
    rae = geo.enu_to_rae(np.array(d.p_enu_m))[0]
    np.testing.assert_allclose(rae, [180.0, np.radians(175.0), np.radians(5.0)], atol=1e-6)
    cov = np.array(d.cov_enu_m2).reshape(3, 3)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the range error lies along the line of sight: 2 m there, 180 m x 0.5 deg = 1.6 m across in azimuth
    los = (np.array(d.p_enu_m) - geo.position_enu_m) / 180.0
    assert abs(np.sqrt(los @ cov @ los) - 2.0) < 0.05
    assert scores_vector(d.class_scores) is None  # no class given: position only


def test_boresight_angles_turn_into_site_angles():
    site = site_with({**PLOT, "angles": "boresight"})
    radar, geo = site.plot_radar("roof-plots"), None
    geo = build_radar_geometry(site, radar)
    rep = parse_report(report(plots=[{"range_m": 300.0, "az_deg": 0.0, "el_deg": 0.0}]), radar)
    d = to_message(rep, radar, geo, "demo", 0)[0].detections[0]
    assert abs(d.az_rad - np.pi) < 1e-6 and abs(d.el_rad - np.radians(10.0)) < 1e-6  # the boresight itself


def test_plots_outside_the_coverage_are_dropped_and_counted():
    site = site_with(PLOT)
    radar = site.plot_radar("roof-plots")
    bridge = PlotBridge("demo", radar, build_radar_geometry(site, radar))
    plots = [{"range_m": 180.0, "az_deg": 175.0, "el_deg": 5.0},     # in
             {"range_m": 180.0, "az_deg": 10.0, "el_deg": 5.0},      # behind the panel
             {"range_m": 5.0, "az_deg": 175.0, "el_deg": 5.0},       # blind range
             {"range_m": 1800.0, "az_deg": 175.0, "el_deg": 5.0}]    # beyond max range
    assert bridge.handle(report(plots=plots), "test") is not None
    assert bridge.outside == 3 and bridge.plots == 1 and bridge.rejects.counts["outside_coverage"] == 1


@pytest.mark.parametrize("payload, reason", [
    (b"\xff\xfe not json", "not_json"),
    (b"[1, 2]", "invalid"),
    (report(radar_id="someone-else"), "wrong_radar"),
    (report(t_s=1.7e9), "invalid"),  # both stamp_ns and t_s
    (report(plots=[{"range_m": 100.0, "az_deg": 1.0, "el_deg": 1.0, "class_scores": {"drone": 1.0}}]), "invalid"),
    (report(plots=[{"range_m": "100", "az_deg": 1.0, "el_deg": 1.0}]), "invalid"),
    (b"{" + b" " * 70_000 + b"}", "too_large"),
])
def test_bad_reports_get_a_reason_and_the_bridge_carries_on(payload, reason):
    site = site_with(PLOT)
    radar = site.plot_radar("roof-plots")
    with pytest.raises(PlotError) as e:
        parse_report(payload, radar)
    assert e.value.reason == reason
    bridge = PlotBridge("demo", radar, build_radar_geometry(site, radar))
    assert bridge.handle(payload, "test") is None and bridge.rejects.counts[reason] == 1
    assert bridge.handle(report(), "test") is not None and bridge.reports == 1


def test_class_scores_in_our_names_pass_through():
    site = site_with(PLOT)
    radar = site.plot_radar("roof-plots")
    rep = parse_report(report(plots=[{"range_m": 180.0, "az_deg": 175.0, "el_deg": 5.0,
                                      "class_scores": {"quadrotor": 0.8, "bird": 0.2}}]), radar)
    d = to_message(rep, radar, build_radar_geometry(site, radar), "demo", 0)[0].detections[0]
    assert d.class_scores == {"quadrotor": 0.8, "bird": 0.2}


def test_listen_address_is_checked():
    assert parse_listen("127.0.0.1:0") == ("127.0.0.1", 0)
    for bad in ("4790", "host:", "h:99999"):
        with pytest.raises(ValueError):
            parse_listen(bad)
