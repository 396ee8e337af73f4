import argparse
import copy
import tomllib

import numpy as np
import pytest

from common.config import ConfigError, load_site, validate_site
from tests.conftest import SITES


def _demo() -> dict:
    return tomllib.loads((SITES / "demo.toml").read_text())


@pytest.mark.parametrize("name", ["demo.toml", "paper.toml"])
def test_shipped_sites_validate(name):
    site = load_site(SITES / name)
    assert site.rooftops and (site.cameras or site.radars)


def test_demo_site_has_the_promised_coverage():
    site = load_site(SITES / "demo.toml")
    assert len(site.rooftops) >= 3 and len(site.cameras) >= 4 and len(site.radars) >= 2
    assert len({c.rooftop for c in site.cameras}) >= 3


def test_every_problem_is_reported_with_its_path():
    data = _demo()
    data["cameras"][0]["hfov_deg"] = "wide"
    data["radars"][1]["waveform"]["carrier_hz"] = -1
    data["fusion"]["rule"] = "vote"
    data["bus"]["surprise"] = 1
    with pytest.raises(ConfigError) as ei:
        validate_site(data)
    paths = {p for p, _ in ei.value.problems}
    assert "cameras.0.hfov_deg" in paths
    assert "radars.1.waveform.carrier_hz" in paths
    assert "fusion.rule" in paths
    assert "bus.surprise" in paths
    assert any("unknown field" in r for p, r in ei.value.problems if p == "bus.surprise")


def test_cross_references_are_checked():
    data = _demo()
    data["cameras"][0]["rooftop"] = "nowhere"
    with pytest.raises(ConfigError, match="unknown rooftop"):
        validate_site(data)
    data = _demo()
    data["radars"][0]["id"] = data["cameras"][0]["id"]
    with pytest.raises(ConfigError, match="unique"):
        validate_site(data)


def test_intrinsics_need_fov_or_K():
    data = _demo()
    del data["cameras"][0]["vfov_deg"]
    with pytest.raises(ConfigError, match="hfov_deg and vfov_deg, or K"):
        validate_site(data)
    data = _demo()
    cam = data["cameras"][0]
    del cam["hfov_deg"], cam["vfov_deg"]
    cam["K"] = [[1000.0, 0.0, 640.0], [0.0, 1000.0, 360.0], [0.0, 0.0, 1.0]]
    assert validate_site(data).cameras[0].K is not None


def test_waveform_consistency():
    data = _demo()
    data["radars"][0]["waveform"]["chirp_interval_s"] = 1e-6
    with pytest.raises(ConfigError, match="chirp_interval_s"):
        validate_site(data)


def test_tls_endpoint_needs_certificates(tmp_path):
    data = _demo()
    data["bus"]["connect"] = ["tls/127.0.0.1:7447"]
    with pytest.raises(ConfigError, match="needs \\[bus.tls\\]"):
        validate_site(data)


def test_tls_paths_resolve_relative_to_the_file(tmp_path):
    text = (SITES / "demo.toml").read_text() + (
        '\n[bus.tls]\nroot_ca_certificate = "ca.crt"\nprivate_key = "k.key"\ncertificate = "c.crt"\n')
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match="does not exist"):
        load_site(f)
    for n in ("ca.crt", "k.key", "c.crt"):
        (tmp_path / n).write_text("x")
    site = load_site(f)
    assert site.bus.tls.root_ca_certificate == str(tmp_path / "ca.crt")


def test_garbage_files_give_config_errors(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_bytes(b"\xff\xfe not toml [[[")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_site(f)
    with pytest.raises(ConfigError, match="cannot read"):
        load_site(tmp_path / "missing.toml")


def test_wgs84_rooftops_are_accepted():
    data = _demo()
    data["rooftops"][0] = {"id": "north", "wgs84": {"lat_deg": 51.508, "lon_deg": -0.127, "alt_m": 40.0}}
    site = validate_site(data)
    from common.sensors import rooftop_enu_m

    p = rooftop_enu_m(site, "north")
    assert abs(p[1] - 66.7) < 2.0 and abs(p[2] - 29.0) < 0.1


def test_config_is_immutable():
    site = load_site(SITES / "demo.toml")
    with pytest.raises(Exception):
        site.fusion.rule = "min"
    copy.deepcopy(site)


@pytest.mark.parametrize("n_coeffs", [6, 7, 9, 13])
def test_distortion_lengths_opencv_cannot_use_are_refused_at_load(n_coeffs):
    data = _demo()
    data["cameras"][1]["distortion"] = [0.01] * n_coeffs
    with pytest.raises(ConfigError) as ei:
        validate_site(data)
    assert [p for p, _ in ei.value.problems] == ["cameras.1.distortion"]
    assert "4, 5, 8, 12 or 14" in ei.value.problems[0][1]


@pytest.mark.parametrize("n_coeffs", [4, 5, 8, 12, 14])
def test_distortion_lengths_opencv_accepts_load_and_build(n_coeffs):
    from common.camera_model import DISTORTION_LENGTHS
    from common.sensors import build_camera

    assert n_coeffs in DISTORTION_LENGTHS  # the config's list is the camera model's
    data = _demo()
    data["cameras"][1]["distortion"] = [-0.05, 0.01] + [0.001] * (n_coeffs - 2)
    site = validate_site(data)
    cam = build_camera(site, site.cameras[1])
    p = cam.position_enu_m + 200.0 * cam.optical_axis_enu + [5.0, -3.0, 4.0]
    uv, front = cam.project(p[None])
    o, d = cam.pixel_to_ray(uv)
    assert front[0] and np.linalg.norm(np.cross(d[0], p - o)) < 1e-4


def test_track_only_labels_default_to_airplane_and_are_validated():
    site = load_site(SITES / "demo.toml")
    assert site.fusion.alerts.track_only_labels == ("airplane",)
    data = _demo()
    data.setdefault("fusion", {}).setdefault("alerts", {})["track_only_labels"] = []
    assert validate_site(data).fusion.alerts.track_only_labels == ()  # airplanes alert too
    for bad, why in ((["jet"], "not among the classes"), (["bird", "bird"], "twice")):
        data["fusion"]["alerts"]["track_only_labels"] = bad
        with pytest.raises(ConfigError, match=why) as ei:
            validate_site(data)
        assert ei.value.problems[0][0].startswith("fusion.alerts")


def test_every_problem_in_one_pass_named_by_id(tmp_path, capsys):
    """Field errors, a duplicate id and an unknown rooftop together (they used to come one at
    a time: the references only after every field was fixed)."""
    import tomllib

    from common.config_checks import named_path
    from services.config_cmd import run

    text = (SITES / "demo.toml").read_text()
    data = tomllib.loads(text)
    data["cameras"][1]["hfov_deg"] = "wide"               # a field error
    data["cameras"][2]["id"] = data["cameras"][0]["id"]    # a duplicate sensor id
    data["radars"][0]["rooftop"] = "nowhere"              # an unknown rooftop
    with pytest.raises(ConfigError) as ei:
        validate_site(data)
    paths = {p for p, _ in ei.value.problems}
    assert {"cameras.1.hfov_deg", "cameras.2.id", "radars.0.rooftop"} <= paths, ei.value.problems
    assert named_path(data, "cameras.1.hfov_deg") == f"cameras[{data['cameras'][1]['id']}].hfov_deg"
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('hfov_deg = ', 'hfov_deg = "wide" #', 1).replace('id = "east-radar"', 'id = "west-radar"'))
    assert run(argparse.Namespace(action="validate", file=str(bad))) == 2
    err = capsys.readouterr().err
    assert "cameras[west-cam1].hfov_deg (cameras.0.hfov_deg)" in err and "duplicate sensor id 'west-radar'" in err, err


def test_missing_certificates_say_which_step_makes_them(tmp_path):
    site = tmp_path / "site.toml"
    site.write_text((SITES / "demo.toml").read_text().split("[bus]")[0] + """
[bus]
connect = ["tls/127.0.0.1:7447"]
secure = true

[bus.tls]
root_ca_certificate = "certs/ca.crt"
private_key = "certs/router.key"
certificate = "certs/router.crt"
""")
    with pytest.raises(ConfigError) as ei:
        load_site(site)
    assert [p for p, _ in ei.value.problems] == ["bus.tls.root_ca_certificate", "bus.tls.private_key",
                                                 "bus.tls.certificate"]
    assert all("uavfuse certs init" in r for _, r in ei.value.problems)


@pytest.mark.parametrize("path,value", [(("cameras", 0, "pitch_deg"), "10"), (("radars", 0, "dwell_rate_hz"), "5"),
                                        (("bus", "multicast_scouting"), "yes"),
                                        (("cameras", 0, "image_size_px"), ["1280", "720"])])
def test_numbers_given_as_text_are_refused(path, value):
    """pydantic's lax mode turned "10" into 10.0: the site format does no coercion."""
    demo_data = _demo()
    node = demo_data
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    with pytest.raises(ConfigError) as ei:
        validate_site(demo_data)
    assert [p for p, _ in ei.value.problems] == [".".join(map(str, path))], ei.value.problems
    assert "no coercion" in ei.value.problems[0][1]


def test_pose_fields_are_required_in_a_site_file():
    """A missing yaw_deg used to default to north without a word."""
    data = _demo()
    del data["cameras"][1]["yaw_deg"]
    del data["radars"][0]["pitch_deg"]
    with pytest.raises(ConfigError) as ei:
        validate_site(data)
    assert [p for p, _ in ei.value.problems] == ["cameras.1.yaw_deg", "radars.0.pitch_deg"], ei.value.problems
