"""The .npz dwell format: round trip, validation by the wire model, typed errors."""

import numpy as np
import pytest

from common.config import load_site
from common.dwell_file import DwellFileError, dwell_samples, load_dwell, save_dwell
from common.sensors import build_radar_geometry
from simulators.radar_echo import dwell_message, synthesize_dwell
from tests.conftest import SITES


def _msg():
    site = load_site(SITES / "demo.toml")
    r = site.radar("east-radar")
    g = build_radar_geometry(site, r)
    x = synthesize_dwell(r, g, [], 0.0, np.random.default_rng(0), clutter=False)
    return dwell_message(r, g, x, 1_765_000_000_000_000_000, 42)


def test_round_trip_keeps_every_field(tmp_path):
    m = _msg()
    save_dwell(tmp_path / "d.npz", m)
    back = load_dwell(tmp_path / "d.npz")
    assert back == m
    assert np.array_equal(dwell_samples(back), dwell_samples(m))
    assert back.range_offset_m == 40.0 and back.radar_id == "east-radar"


def test_garbage_file_is_a_typed_error(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip file at all")
    with pytest.raises(DwellFileError) as e:
        load_dwell(p)
    assert e.value.reason == "not_npz"


def test_wrong_sample_type_and_inconsistent_metadata_are_rejected(tmp_path):
    m = _msg()
    save_dwell(tmp_path / "d.npz", m)
    with np.load(tmp_path / "d.npz") as z:
        fields = {k: z[k] for k in z.files}
    np.savez(tmp_path / "f64.npz", **{**fields, "samples": fields["samples"].astype(np.complex128)})
    with pytest.raises(DwellFileError) as e:
        load_dwell(tmp_path / "f64.npz")
    assert e.value.reason == "bad_samples"
    np.savez(tmp_path / "rx.npz", **{**fields, "rx_positions_m": np.zeros((2, 2))})  # 3 channels, 2 positions
    with pytest.raises(DwellFileError) as e:
        load_dwell(tmp_path / "rx.npz")
    assert e.value.reason == "invalid"
    del fields["carrier_hz"]
    np.savez(tmp_path / "missing.npz", **fields)
    with pytest.raises(DwellFileError) as e:
        load_dwell(tmp_path / "missing.npz")
    assert e.value.reason == "invalid"


def _fields(tmp_path):
    save_dwell(tmp_path / "d.npz", _msg())
    with np.load(tmp_path / "d.npz") as z:
        return {k: z[k] for k in z.files}


def _refused(path, reason: str) -> str:
    with pytest.raises(DwellFileError) as e:
        load_dwell(path)
    assert e.value.reason == reason, e.value
    return str(e.value)


def test_a_kind_or_any_extra_text_field_is_a_typed_error_not_a_traceback(tmp_path):
    fields = _fields(tmp_path)
    np.savez(tmp_path / "kind.npz", **fields, kind=np.asarray("radar_dwell"))
    assert load_dwell(tmp_path / "kind.npz").kind == "radar_dwell"  # the wire message's own kind is fine
    np.savez(tmp_path / "other_kind.npz", **fields, kind=np.asarray("camera_frame"))
    assert "camera_frame" in _refused(tmp_path / "other_kind.npz", "wrong_kind")
    np.savez(tmp_path / "note.npz", **fields, note=np.asarray("roof test"))
    assert "note" in _refused(tmp_path / "note.npz", "unknown_field")
    np.savez(tmp_path / "text.npz", **{**fields, "carrier_hz": np.asarray("24 GHz")})
    assert "carrier_hz must be a number" in _refused(tmp_path / "text.npz", "bad_field")


def test_a_text_file_says_it_is_not_a_dwell_archive(tmp_path):
    (tmp_path / "notes.npz").write_text("radar_id = west-radar\n")
    msg = _refused(tmp_path / "notes.npz", "not_npz")
    assert "text starting 'radar_id" in msg and "pickle" not in msg
    np.save(tmp_path / "arr.npy", np.zeros(3))
    assert "single .npy array" in _refused(tmp_path / "arr.npy", "not_npz")


def test_a_float_stamp_is_refused_not_converted(tmp_path):
    fields = _fields(tmp_path)
    np.savez(tmp_path / "f.npz", **{**fields, "stamp_ns": np.asarray(float(fields["stamp_ns"]))})
    assert "stamp_ns must be an integer" in _refused(tmp_path / "f.npz", "bad_field")
    np.savez(tmp_path / "seq.npz", **{**fields, "seq": np.asarray(42.5)})
    _refused(tmp_path / "seq.npz", "bad_field")


def test_a_stored_shape_that_contradicts_the_samples_is_refused(tmp_path):
    fields = _fields(tmp_path)
    real = list(fields["samples"].shape)
    np.savez(tmp_path / "ok.npz", **fields, shape=np.asarray(real))
    load_dwell(tmp_path / "ok.npz")
    np.savez(tmp_path / "bad.npz", **fields, shape=np.asarray([real[0], real[1] * 2, real[2] // 2]))
    assert str(real) in _refused(tmp_path / "bad.npz", "shape_mismatch")
