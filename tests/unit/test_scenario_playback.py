"""Playback: deterministic frames and dwells, delivery times, truth lines, rate thinning."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from common import keys
from common.codec import decode
from common.messages import CameraFrame, RadarDwell
from simulators.playback import Player, play, production_lead_s, render_to_disk
from simulators.scenario import load_scenario
from simulators.truth import read_truth

ROOT = Path(__file__).resolve().parents[2]


def _short(tmp_path: Path, duration_s: float = 1.0, extra: str = "") -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f"""
[scenario]
name = "pb"
site = "{ROOT / 'deploy/sites/paper.toml'}"
duration_s = {duration_s}
seed = 9
{extra}
camera_fps = 4.0
radar_dwell_rate_hz = 2.0
[[targets]]
class = "quadrotor"
trajectory = {{ type = "hover", center_enu_m = [0.3, 3.5, 2.0] }}
""")
    return p


def test_frames_are_deterministic_and_show_the_target(tmp_path):
    sc = load_scenario(_short(tmp_path))
    a, b = Player(sc, ["cam0"]), Player(sc, ["cam0"])
    tick = a.ticks[1]
    ma, la = a.produce(tick, 123)
    mb, _ = b.produce(tick, 123)
    assert ma.jpeg == mb.jpeg and ma.stamp_ns == 123 and ma.seq == tick.seq
    img = cv2.imdecode(np.frombuffer(ma.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (1080, 1920, 3)
    uv, _ = a.cameras["cam0"].project(sc.states_at(tick.t_s)[0].p_enu_m[None])
    assert np.allclose(la[0].center_uv_px, uv[0], atol=1.0)
    other = Player(sc, ["cam0"]).produce(a.ticks[2], 123)[0]
    assert other.jpeg != ma.jpeg


def test_scenario_scenery_shows_only_below_the_horizon(tmp_path):
    from simulators.backgrounds import pixel_dirs_enu

    plain = Player(load_scenario(_short(tmp_path)), ["cam0"])
    sc = load_scenario(_short(tmp_path, extra="scenery = true"))
    land = Player(sc, ["cam0"])
    assert sc.scenery and not plain.scenario.scenery
    tick = land.ticks[1]
    states = sc.states_at(tick.t_s)
    (a, la), (b, lb) = plain.render_camera(tick, states), land.render_camera(tick, states)
    assert [x.bbox_px for x in la] == [x.bbox_px for x in lb]
    changed = np.any(a != b, axis=2)
    below = pixel_dirs_enu(land.cameras["cam0"])[..., 2] < 0
    assert changed.any() and not np.any(changed & ~below)


def test_play_publishes_every_stream_on_its_key_with_capture_stamps(tmp_path):
    sc = load_scenario(_short(tmp_path, 1.0))
    player = Player(sc)
    got = []
    t0 = time.time_ns() + 100_000_000
    stats = play(player, lambda k, p: got.append((k, p, time.time_ns())), t0_ns=t0, speed=1.0,
                 truth_path=tmp_path / "truth.jsonl", max_lag_s=5.0)
    cam_key, rad_key = keys.frames("paper", "lab", "camera", "cam0"), keys.frames("paper", "lab", "radar", "rad0")
    frames = [decode(p, CameraFrame, max_bytes=16 << 20) for k, p, _ in got if k == cam_key]
    dwells = [(decode(p, RadarDwell, max_bytes=128 << 20), t) for k, p, t in got if k == rad_key]
    assert len(frames) == 4 and len(dwells) == 2 and stats.late_skipped == 0
    assert [f.stamp_ns for f in frames] == [t0 + int(k * 0.25e9) for k in range(4)]
    dwell_s = sc.site.radar("rad0").waveform.dwell_s
    for d, arrived in dwells:
        assert d.shape[0] == len(sc.site.radar("rad0").waveform.rx_positions_m)
        assert arrived >= d.stamp_ns + dwell_s * 1e9 - 5e6  # delivered once the dwell is complete
    header, recs = read_truth(tmp_path / "truth.jsonl")
    assert header["t0_ns"] == t0 and len(recs) == 6


def test_render_to_disk_writes_frames_labels_dwells_truth(tmp_path):
    sc = load_scenario(_short(tmp_path, 0.5))
    out = render_to_disk(Player(sc), tmp_path / "out")
    assert out["counts"] == {"cam0": 2, "rad0": 1}
    assert len(list((tmp_path / "out" / "camera" / "cam0").glob("*.jpg"))) == 2
    assert (tmp_path / "out" / "camera" / "cam0" / "labels.jsonl").read_text().count("\n") == 2
    from common.dwell_file import load_dwell

    d = load_dwell(tmp_path / "out" / "radar" / "rad0" / "000000.npz")
    assert d.radar_id == "rad0"


def test_unknown_sensor_is_refused(tmp_path):
    sc = load_scenario(_short(tmp_path))
    with pytest.raises(ValueError, match="unknown sensors"):
        Player(sc, ["nope"])
    assert [t.sensor_id for t in Player(sc, ["rad0"]).ticks] == ["rad0", "rad0"]


def test_production_starts_about_half_a_period_ahead_but_never_too_late():
    # half a period ahead of delivery (the idle middle), at speed x faster in wall time
    assert production_lead_s(0.02, 0.5) == pytest.approx(0.225)
    assert production_lead_s(0.02, 0.5, speed=2.0) == pytest.approx(0.1125)
    # a slow producer (or a sensor's first tick, period 0) still starts early enough to be on time
    assert production_lead_s(0.2, 0.1) == pytest.approx(0.31)
    assert production_lead_s(0.05, 0.0) == pytest.approx(0.085)
    # never more than a second ahead
    assert production_lead_s(0.02, 10.0) == 1.0
