"""Radar dwells as ``.npz`` files: the same fields as :class:`common.messages.RadarDwell`.

A file holds one dwell (see ``common/README.md``, "Radar dwell format"): the array ``samples``
(complex64, shape (rx channels, chirps, samples per chirp)) plus one array per metadata
field of the wire message (0-d arrays for scalars, ``rx_positions_m`` as (M, 2) float64,
``position_enu_m`` as (3,)). Loading validates through the same pydantic model as the
wire path, so a file and a Zenoh message are accepted or refused by the same rules.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from common.messages import RadarDwell

__all__ = ["DwellFileError", "dwell_samples", "load_dwell", "save_dwell"]

_SCALARS = ("radar_id", "stamp_ns", "seq", "carrier_hz", "bandwidth_hz", "chirp_duration_s", "chirp_interval_s",
            "sample_rate_hz", "range_offset_m", "boresight_az_rad", "boresight_el_rad", "noise_power_w",
            "schema_version")
_INTS = ("stamp_ns", "seq", "schema_version")


class DwellFileError(ValueError):
    """A ``.npz`` dwell that cannot be read or does not hold a valid dwell (``reason`` label)."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


def dwell_samples(dwell: RadarDwell) -> np.ndarray:
    """The dwell's samples as a read-only complex64 array (rx, chirps, samples)."""
    return np.frombuffer(dwell.samples, dtype="<c8").reshape(dwell.shape)


def save_dwell(path: str | Path, dwell: RadarDwell) -> None:
    """Write ``dwell`` to ``path`` (``.npz``, uncompressed)."""
    fields = {k: np.asarray(getattr(dwell, k)) for k in _SCALARS if getattr(dwell, k) is not None}
    fields["radar_id"] = np.asarray(dwell.radar_id, dtype="U32")
    fields["rx_positions_m"] = np.asarray(dwell.rx_positions_m, float)
    fields["position_enu_m"] = np.asarray(dwell.position_enu_m, float)
    fields["samples"] = dwell_samples(dwell)
    np.savez(path, **fields)


def load_dwell(path: str | Path, max_bytes: int = 64 * 2**20) -> RadarDwell:
    """Read and validate a ``.npz`` dwell; :class:`DwellFileError` on any problem."""
    p = Path(path)
    try:
        if p.stat().st_size > max_bytes + 65536:
            raise DwellFileError("too_large", f"{p} is {p.stat().st_size} bytes")
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except DwellFileError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise DwellFileError("unreadable", f"{p}: {type(err).__name__}: {err}") from None
    if "samples" not in data:
        raise DwellFileError("missing_field", f"{p}: no 'samples' array")
    x = data.pop("samples")
    if x.dtype != np.complex64 or x.ndim != 3:
        raise DwellFileError("bad_samples", f"{p}: samples must be complex64 with 3 axes, got {x.dtype} {x.shape}")
    obj: dict = {"kind": "radar_dwell"}
    for k, v in data.items():
        if k in ("rx_positions_m", "position_enu_m"):
            obj[k] = v.astype(float).tolist()
        elif v.ndim == 0:
            obj[k] = int(v) if k in _INTS else (str(v) if k == "radar_id" else float(v))
        else:
            obj[k] = v.tolist()
    obj["shape"] = list(x.shape)
    obj["samples"] = np.ascontiguousarray(x, dtype="<c8").tobytes()
    try:
        return RadarDwell.model_validate(obj)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(s) for s in first["loc"])
        raise DwellFileError("invalid", f"{p}: {err.error_count()} error(s); first at {loc}: {first['msg']}") from None
