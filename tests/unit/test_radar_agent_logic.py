"""The radar agent's processing edge without the bus: decode, reject, publish; the analyze command."""

import json

import numpy as np

from common.codec import decode, encode
from common.config import load_site
from common.dwell_file import save_dwell
from common.messages import RadarDetections
from common.sensors import build_radar_geometry
from services.cli import main
from services.radar.agent import RadarAgent
from simulators.radar_echo import dwell_message, synthesize_dwell
from simulators.targets import TargetState, draw_params
from tests.conftest import SITES


def _dwell():
    site = load_site(SITES / "demo.toml")
    r = site.radar("west-radar")
    g = build_radar_geometry(site, r)
    rng = np.random.default_rng(4)
    st = TargetState(1, draw_params("helicopter", rng), 0.0, g.rae_to_enu(110.0, r.yaw_rad, r.pitch_rad),
                     np.array([3.0, 3.0, 0.0]))
    return site, r, dwell_message(r, g, synthesize_dwell(r, g, [st], 0.0, rng), 2_000_000_000, 3)


def test_agent_rejects_bad_input_by_reason_and_publishes_good_dwells():
    site, r, msg = _dwell()
    agent = RadarAgent(site.site.name, r, None)
    assert agent.handle_payload(b"\xc1not msgpack", "t") is None
    assert agent.handle_payload(encode(msg.model_copy(update={"radar_id": "east-radar"})), "t") is None
    x = np.frombuffer(msg.samples, np.complex64).copy()
    x[0] = np.inf
    assert agent.handle_payload(encode(msg.model_copy(update={"samples": x.tobytes()})), "t") is None
    out = agent.handle_payload(encode(msg), "t")
    assert agent.rejects.as_dict() == {"malformed": 1, "wrong_radar": 1, "nan_samples": 1}
    det = decode(out, RadarDetections)
    assert det.rooftop == "west" and det.seq == 3 and len(det.detections) == 1
    assert det.stamp_ns == 2_000_000_000 + round(r.waveform.dwell_s / 2 * 1e9)  # the dwell centre
    assert abs(det.detections[0].range_m - 110.0) < r.waveform.range_bin_m
    assert agent.status()["dwells"] == 1


def test_analyze_command_prints_json_and_plots(tmp_path, capsys):
    _, _, msg = _dwell()
    save_dwell(tmp_path / "d.npz", msg)
    rc = main(["radar", "analyze", str(tmp_path / "d.npz"), "--json", "--plot", str(tmp_path / "p.png"),
               "--site", str(SITES / "demo.toml"), "--radar", "west-radar"])
    assert rc == 0
    line = json.loads(capsys.readouterr().out)
    assert line["file"].endswith("d.npz") and line["radar_id"] == "west-radar"
    rows = line["targets"]
    assert len(rows) == 1 and abs(rows[0]["range_m"] - 110.0) < 3.0
    assert set(rows[0]) >= {"range_m", "az_deg", "el_deg", "radial_velocity_mps", "snr_db", "flash_rate_hz",
                            "rotation_rate_hz", "blade_count", "class_scores"}
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert main(["radar", "analyze", str(tmp_path / "missing.npz")]) == 4


def test_analyze_takes_many_files_and_folders_and_prints_one_json_line_per_dwell(tmp_path, capsys):
    _, _, msg = _dwell()
    (tmp_path / "run").mkdir()
    for i in range(3):
        save_dwell(tmp_path / "run" / f"d{i}.npz", msg.model_copy(update={"seq": i}))
    save_dwell(tmp_path / "one.npz", msg.model_copy(update={"seq": 9}))
    rc = main(["radar", "analyze", str(tmp_path / "run"), str(tmp_path / "one.npz"), "--json"])
    assert rc == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["seq"] for x in lines] == [0, 1, 2, 9]
    assert all(len(x["targets"]) == 1 and abs(x["targets"][0]["range_m"] - 110.0) < 3.0 for x in lines)
    # a bad file among good ones: the others are still printed, the exit code says what failed
    (tmp_path / "run" / "d1.npz").write_bytes(b"not a dwell")
    assert main(["radar", "analyze", str(tmp_path / "run"), "--json"]) == 4
    assert [json.loads(x)["seq"] for x in capsys.readouterr().out.splitlines()] == [0, 2]


def test_analyze_refuses_a_plot_path_it_cannot_write_before_processing(tmp_path, capsys):
    _, _, msg = _dwell()
    save_dwell(tmp_path / "d.npz", msg)
    for bad, words in [(tmp_path / "missing" / "p.png", "does not exist"), (tmp_path / "p.jpgg", "must end in")]:
        assert main(["radar", "analyze", str(tmp_path / "d.npz"), "--json", "--plot", str(bad)]) == 2
        out = capsys.readouterr()
        assert words in out.err and not out.out, out  # refused before any dwell ran
        assert not bad.exists()


def test_analyze_plots_every_target_not_only_three(tmp_path, capsys):
    site = load_site(SITES / "demo.toml")
    r = site.radar("west-radar")
    g = build_radar_geometry(site, r)
    rng = np.random.default_rng(7)
    states = [TargetState(i, draw_params("quadrotor", rng), 0.0,
                          g.rae_to_enu(rng_m, r.yaw_rad + 0.05 * i, r.pitch_rad), np.array([4.0 + i, 0.0, 0.0]))
              for i, rng_m in enumerate((80.0, 130.0, 180.0, 230.0))]
    msg = dwell_message(r, g, synthesize_dwell(r, g, states, 0.0, rng), 2_000_000_000, 3)
    save_dwell(tmp_path / "d.npz", msg)
    assert main(["radar", "analyze", str(tmp_path / "d.npz"), "--json", "--plot", str(tmp_path / "p.png"),
                 "--site", str(SITES / "demo.toml")]) == 0
    n = len(json.loads(capsys.readouterr().out)["targets"])
    assert n >= 4, n
    import cv2

    h = cv2.imread(str(tmp_path / "p.png")).shape[0]
    assert h == 260 + n * (520 + 260), (h, n)  # the range profile, then spectrogram + cepstrum per target


def test_analyze_without_site_says_it_uses_the_default_gates_and_site_alone_takes_the_dwells_radar(
        tmp_path, capsys):
    _, _, msg = _dwell()
    save_dwell(tmp_path / "d.npz", msg)
    assert main(["radar", "analyze", str(tmp_path / "d.npz"), "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["settings"] == "defaults"
    assert "no --site: default detection settings" in out.err and "min_snr_db=10" in out.err, out.err
    assert main(["radar", "analyze", str(tmp_path / "d.npz"), "--json", "--site", str(SITES / "demo.toml")]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["settings"] == "site" and "default detection settings" not in out.err
    assert main(["radar", "analyze", str(tmp_path / "d.npz"), "--radar", "west-radar"]) == 2  # --radar needs --site
