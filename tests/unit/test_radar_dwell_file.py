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
    assert e.value.reason == "unreadable"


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
