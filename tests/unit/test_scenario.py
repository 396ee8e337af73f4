"""Scenario model: validation with field paths, trajectories, determinism, truth and FOV."""

from __future__ import annotations

import glob
import json
from pathlib import Path

import numpy as np
import pytest

from common.config import ConfigError
from simulators.scenario import Scenario, load_scenario, validate_scenario
from simulators.trajectories import Circle, Hover, StraightPass, Waypoints, random_manoeuvres
from simulators.truth import FovModel, TruthWriter, radar_max_range_m, read_truth, sensor_schedule

ROOT = Path(__file__).resolve().parents[2]
SCEN = ROOT / "deploy" / "scenarios"


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = f"""
[scenario]
name = "t"
site = "{ROOT / 'deploy/sites/paper.toml'}"
duration_s = 10.0
seed = 3
"""


def test_every_shipped_scenario_loads_and_has_targets():
    paths = sorted(glob.glob(str(SCEN / "*.toml")))
    names = {Path(p).stem for p in paths}
    assert {"paper-good-short", "paper-poor-short", "paper-good-long"} <= names
    assert any(n.startswith("city-") for n in names)
    for p in paths:
        sc = load_scenario(p)
        assert sc.site_path is not None and sc.site_path.is_file()
        seen = set()
        for t in np.linspace(0, sc.duration_s, 9, endpoint=False):
            seen |= {s.target_id for s in sc.states_at(float(t))}
        assert seen, p


def test_paper_scenarios_ranges_and_light():
    expect = {"paper-good-short": (2.6, 3.5, "day"), "paper-poor-short": (2.6, 3.5, "night"),
              "paper-good-long": (7.5, 8.5, "day")}
    for name, (lo, hi, light) in expect.items():
        sc = load_scenario(SCEN / f"{name}.toml")
        assert sc.spec.scenario.light == light
        classes = set()
        fov = FovModel(sc.site)
        for t in np.arange(0, sc.duration_s, 0.5):
            for s in sc.states_at(float(t)):
                r = float(np.linalg.norm(s.p_enu_m - fov.radars["rad0"].position_enu_m))
                assert lo <= r <= hi, (name, t, r)
                flags = fov.in_fov(s.p_enu_m)
                assert flags["cam0"][0] and flags["rad0"][0]
                classes.add(s.cls)
        assert classes == {"helicopter", "quadrotor"}


def test_city_demo_has_birds_and_handover():
    sc = load_scenario(SCEN / "city-demo.toml")
    assert "bird" in {p.cls for p in sc.target_params.values()}
    assert len(sc.states_at(20.0)) >= 3
    fov = FovModel(sc.site)
    # target 3 is first seen by west-cam1 and not west-cam2, later by west-cam2 and not west-cam1
    seq = []
    for t in np.arange(5.0, 40.0, 0.5):
        s = [x for x in sc.states_at(float(t)) if x.target_id == 3][0]
        f = fov.in_fov(s.p_enu_m)
        seq.append((bool(f["west-cam1"][0]), bool(f["west-cam2"][0])))
    assert (True, False) in seq and (False, True) in seq
    assert seq.index((True, False)) < seq.index((False, True))


def test_validation_reports_field_paths(tmp_path):
    bad = BASE + """
colour = "red"
[[targets]]
class = "helicopter"
params = { wing_span_m = 0.5 }
trajectory = { type = "hover", center_enu_m = [0, 4, 2] }
[[targets]]
class = "plane"
trajectory = { type = "circle", center_enu_m = [0, 4, 2], radius_m = -1, speed_mps = 3 }
"""
    with pytest.raises(ConfigError) as ei:
        load_scenario(_write(tmp_path, bad))
    paths = [p for p, _ in ei.value.problems]
    assert "scenario.colour" in paths
    assert any(p.startswith("targets.0") for p in paths)  # wing span on a helicopter
    assert any(p.startswith("targets.1.class") for p in paths)
    assert any("radius_m" in p for p in paths)


def test_unknown_trajectory_field_and_bad_site(tmp_path):
    bad = BASE.replace(str(ROOT / "deploy/sites/paper.toml"), "nope.toml") + """
[[targets]]
class = "bird"
trajectory = { type = "hover", center_enu_m = [0, 4, 2] }
"""
    with pytest.raises(ConfigError) as ei:
        load_scenario(_write(tmp_path, bad))
    assert ei.value.problems[0][0] == "scenario.site"
    with pytest.raises(ConfigError) as ei:
        validate_scenario({"scenario": {"name": "x", "site": "a", "duration_s": 1},
                           "targets": [{"class": "bird", "trajectory": {"type": "hover", "center_enu_m": [0, 0, 0],
                                                                        "speed": 3}}]})
    assert any("speed" in p for p, _ in ei.value.problems)


def test_unphysical_tip_speed_rejected():
    with pytest.raises(ConfigError) as ei:
        validate_scenario({"scenario": {"name": "x", "site": "a", "duration_s": 1},
                           "targets": [{"class": "helicopter", "params": {"blade_length_m": 0.6, "rate_hz": 60},
                                        "trajectory": {"type": "hover", "center_enu_m": [0, 0, 0]}}]})
    assert "tip speed" in str(ei.value)


def test_overrides_reach_target_physics_and_determinism(tmp_path):
    text = BASE + """
[[targets]]
class = "helicopter"
params = { blades = 3, blade_length_m = 0.4, rate_hz = 25.0 }
trajectory = { type = "random", start_enu_m = [0, 4, 2], box_min_enu_m = [-2, 3, 1], box_max_enu_m = [2, 6, 3] }
[[targets]]
class = "bird"
params = { flap_rate_hz = 5.0 }
trajectory = { type = "hover", center_enu_m = [1, 5, 2] }
"""
    p = _write(tmp_path, text)
    a, b = load_scenario(p), load_scenario(p)
    heli = a.target_params[1]
    assert heli.rotors[0].blades == 3 and heli.rotors[0].rate_hz == 25.0 and heli.rotors[0].blade_length_m == 0.4
    assert a.target_params[2].flap_rate_hz == 5.0
    for t in (0.0, 1.3, 7.7):
        sa, sb = a.states_at(t), b.states_at(t)
        for x, y in zip(sa, sb):
            np.testing.assert_array_equal(x.p_enu_m, y.p_enu_m)
    other = load_scenario(_write(tmp_path, text.replace("seed = 3", "seed = 4"), "o.toml"))
    assert not np.allclose(a.states_at(5.0)[0].p_enu_m, other.states_at(5.0)[0].p_enu_m)


def _numeric_velocity(traj, t, h=1e-4):
    return (traj.sample(t + h)[0] - traj.sample(t - h)[0]) / (2 * h)


@pytest.mark.parametrize("traj", [
    Waypoints(np.array([[0, 0, 10], [30, 40, 10], [30, 40, 20]]), np.array([5.0, 2.0])),
    Hover(np.array([1.0, 2.0, 3.0]), 0.3, 4.0),
    Circle(np.array([0.0, 0.0, 50.0]), 20.0, 8.0, 0.3, False),
    StraightPass(np.array([0.0, 0.0, 5.0]), 1.0, 7.0, 0.5),
    random_manoeuvres([0, 0, 40], [-50, -50, 30], [50, 50, 60], (3.0, 9.0), 60.0, np.random.default_rng(1)),
])
def test_velocity_is_the_derivative_of_position(traj):
    for t in (0.37, 2.9, 6.1, 11.3):
        p, v, yaw = traj.sample(t)
        np.testing.assert_allclose(v, _numeric_velocity(traj, t), atol=1e-3)
        if np.hypot(v[0], v[1]) > 0.5 and not isinstance(traj, Hover):
            assert yaw == pytest.approx(np.arctan2(v[0], v[1]) % (2 * np.pi), abs=1e-6)


def test_waypoint_speeds_and_hold_at_end():
    w = Waypoints(np.array([[0, 0, 0], [30, 40, 0]]), np.array([5.0]))  # 50 m at 5 m/s = 10 s
    assert np.linalg.norm(w.sample(3.0)[1]) == pytest.approx(5.0)
    np.testing.assert_allclose(w.sample(10.0)[0], [30, 40, 0])
    np.testing.assert_allclose(w.sample(25.0)[0], [30, 40, 0])
    np.testing.assert_allclose(w.sample(25.0)[1], 0.0)
    c = Circle(np.zeros(3), 10.0, 5.0)
    for t in (0.0, 3.0, 9.0):
        assert np.linalg.norm(c.sample(t)[0][:2]) == pytest.approx(10.0)
        assert np.linalg.norm(c.sample(t)[1]) == pytest.approx(5.0)


def test_random_manoeuvres_stay_in_box_and_last():
    lo, hi = np.array([-10, -10, 5]), np.array([10, 10, 15])
    w = random_manoeuvres([0, 0, 10], lo, hi, (2.0, 4.0), 30.0, np.random.default_rng(5))
    assert w.period_s >= 30.0
    for t in np.linspace(0, 30, 200):
        p = w.sample(float(t))[0]
        assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9)
        assert 2.0 - 1e-9 <= np.linalg.norm(w.sample(float(t))[1]) <= 4.0 + 1e-9


def test_schedule_and_truth_file(tmp_path):
    sc = load_scenario(SCEN / "paper-good-short.toml")
    ticks = sensor_schedule(sc.site, 2.0)
    cams = [t for t in ticks if t.kind == "camera"]
    rads = [t for t in ticks if t.kind == "radar"]
    fps, dwell_hz = sc.site.camera("cam0").fps, sc.site.radar("rad0").dwell_rate_hz
    assert len(cams) == round(2.0 * fps) and len(rads) == round(2.0 * dwell_hz)
    assert cams[1].t_s == pytest.approx(1 / fps)
    thin = sensor_schedule(sc.site, 2.0, rates_hz={"cam0": 2.0}, rate_scale=0.5)
    assert len([t for t in thin if t.kind == "camera"]) == 2
    assert [t.t_s for t in ticks] == sorted(t.t_s for t in ticks)
    out = tmp_path / "truth.jsonl"
    with TruthWriter(out, sc, t0_ns=1_000_000_000) as tw:
        for tick in ticks:
            tw.write(tick, sc.states_at(tick.t_s))
    header, recs = read_truth(out)
    assert header["scenario"] == "paper-good-short" and header["sensors"] == {"cam0": "camera", "rad0": "radar"}
    assert len(recs) == len(ticks)
    r = next(x for x in recs if x["kind"] == "camera" and x["seq"] == 5)
    assert r["stamp_ns"] == 1_000_000_000 + 500_000_000
    tgt = r["targets"][0]
    cam = FovModel(sc.site).cameras["cam0"]
    uv, _ = cam.project(np.array([tgt["p_enu_m"]]))
    np.testing.assert_allclose(tgt["uv_px"], uv[0], atol=1e-3)
    assert tgt["in_fov"] == {"cam0": True, "rad0": True}
    rr = next(x for x in recs if x["kind"] == "radar")
    assert rr["targets"][0]["range_m"] == pytest.approx(np.linalg.norm(rr["targets"][0]["p_enu_m"]), abs=1e-4)
    json.dumps(header)


def test_radar_fov_uses_beamwidth_and_range_window():
    sc = load_scenario(SCEN / "paper-good-short.toml")
    fov = FovModel(sc.site)
    cfg = sc.site.radar("rad0")
    w = cfg.waveform
    assert radar_max_range_m(cfg) == pytest.approx(w.range_offset_m + w.samples_per_chirp * w.range_bin_m)
    assert radar_max_range_m(cfg) < 12.0
    g = fov.radars["rad0"]
    ok = g.rae_to_enu(5.0, 0.0, np.radians(30.0))           # on boresight, 5 m
    far = g.rae_to_enu(12.0, 0.0, np.radians(30.0))         # beyond 9.6 m
    side = g.rae_to_enu(5.0, np.radians(85.0), np.radians(30.0))  # outside the 120 deg beam
    flags = fov.radar_in_fov("rad0", np.array([ok, far, side]))
    assert flags.tolist() == [True, False, False]
    cam_flags = fov.in_fov(np.array([[0.3, 4.0, 2.0], [0.3, -4.0, 2.0]]))["cam0"]
    assert cam_flags.tolist() == [True, False]


def test_states_respect_appearance_window():
    sc = load_scenario(SCEN / "paper-good-short.toml")
    assert [s.cls for s in sc.states_at(5.9)] == ["helicopter"]
    assert [s.cls for s in sc.states_at(6.0)] == ["quadrotor"]
    assert isinstance(sc, Scenario) and sc.light_lux < 100_000


def test_an_airplane_target_loads_and_its_physics_is_checked(tmp_path):
    text = BASE + """
[[targets]]
class = "airplane"
params = { wing_span_m = 34.0 }
trajectory = { type = "straight", start_enu_m = [-3000, 2000, 1200], heading_deg = 90, speed_mps = 120 }
"""
    sc = load_scenario(_write(tmp_path, text))
    (st,) = sc.states_at(1.0)
    assert st.cls == "airplane" and st.params.wing_span_m == 34.0 and st.params.rotors == ()
    assert np.linalg.norm(st.v_enu_mps) == pytest.approx(120.0)
    for target, why in (({"class": "airplane", "trajectory": {"type": "hover", "center_enu_m": [0, 0, 500]}}, "hover"),
                        ({"class": "airplane", "params": {"wing_span_m": 2.0},
                          "trajectory": {"type": "straight", "start_enu_m": [0, 0, 500], "heading_deg": 0,
                                         "speed_mps": 80}}, "wing_span_m"),
                        ({"class": "bird", "params": {"wing_span_m": 5.0},  # a bird stays under 3 m
                          "trajectory": {"type": "hover", "center_enu_m": [0, 4, 2]}}, "wing_span_m"),
                        ({"class": "airplane", "params": {"flap_rate_hz": 3.0},
                          "trajectory": {"type": "straight", "start_enu_m": [0, 0, 500], "heading_deg": 0,
                                         "speed_mps": 80}}, "do not apply")):
        with pytest.raises(ConfigError, match=why):
            validate_scenario({"scenario": {"name": "x", "site": "a", "duration_s": 1}, "targets": [target]})
