"""Radar dwells as ``.npz`` files: the same fields as :class:`common.messages.RadarDwell`.

A file holds one dwell (see ``common/README.md``, "Radar dwell format"): the array ``samples``
(complex64, shape (rx channels, chirps, samples per chirp)) plus one array per metadata
field of the wire message (0-d arrays for scalars, ``rx_positions_m`` as (M, 2) float64,
``position_enu_m`` as (3,)). Loading validates through the same pydantic model as the
wire path, so a file and a Zenoh message are accepted or refused by the same rules.

Refused with a :class:`DwellFileError` whose ``reason`` names the problem: ``not_npz`` (a text
file or anything that is not a zip archive), ``unknown_field`` (a field the dwell format does
not have; ``kind`` is allowed only as ``"radar_dwell"``, else ``wrong_kind``), ``bad_field`` (a
text where a number belongs, or an integer field such as ``stamp_ns`` stored as a float: no
silent conversion), ``shape_mismatch`` (a stored ``shape`` that is not the samples' shape),
``bad_samples``, ``missing_field``, ``too_large``, ``unreadable`` and ``invalid`` (the wire
model's own checks).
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
_ARRAYS = ("rx_positions_m", "position_enu_m")
FIELDS = frozenset((*_SCALARS, *_ARRAYS, "samples", "shape", "kind"))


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
        with open(p, "rb") as f:
            head = f.read(64)
        if not head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
            raise DwellFileError("not_npz", f"{p} is not a .npz archive ({_looks_like(head)}); a dwell is written by "
                                            "numpy.savez (common/README.md, 'Radar dwell format')")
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
    unknown = sorted(set(data) - FIELDS)
    if unknown:
        raise DwellFileError("unknown_field", f"{p}: field(s) {', '.join(unknown)} are not in the dwell format "
                                              f"(common/README.md, 'Radar dwell format')")
    obj: dict = {"kind": _kind(p, data.pop("kind", None))}
    stored_shape = data.pop("shape", None)
    if stored_shape is not None and (stored_shape.dtype.kind not in "iu" or list(stored_shape.ravel()) != list(x.shape)):
        raise DwellFileError("shape_mismatch", f"{p}: shape {stored_shape.tolist()} but the samples are "
                                               f"{list(x.shape)} (rx channels, chirps, samples per chirp)")
    for k, v in data.items():
        obj[k] = _field(p, k, v)
    obj["shape"] = list(x.shape)
    obj["samples"] = np.ascontiguousarray(x, dtype="<c8").tobytes()
    try:
        return RadarDwell.model_validate(obj)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(s) for s in first["loc"])
        raise DwellFileError("invalid", f"{p}: {err.error_count()} error(s); first at {loc}: {first['msg']}") from None


def _kind(p: Path, v: np.ndarray | None) -> str:
    if v is None or (v.ndim == 0 and v.dtype.kind == "U" and str(v) == "radar_dwell"):
        return "radar_dwell"
    raise DwellFileError("wrong_kind", f"{p}: kind {v.tolist()!r} is not a radar dwell (only 'radar_dwell')")


def _field(p: Path, k: str, v: np.ndarray):
    """One metadata array -> the wire model's value, refusing what would need a conversion."""
    if k in _ARRAYS:
        if v.dtype.kind not in "iuf":
            raise DwellFileError("bad_field", f"{p}: {k} must be numbers (metres), got {v.dtype}")
        return v.astype(float).tolist()
    if v.ndim != 0:
        raise DwellFileError("bad_field", f"{p}: {k} must be a single value, got shape {list(v.shape)}")
    if k == "radar_id":
        if v.dtype.kind != "U":
            raise DwellFileError("bad_field", f"{p}: radar_id must be text, got {v.dtype}")
        return str(v)
    if v.dtype.kind not in ("iu" if k in _INTS else "iuf"):
        want = "an integer" + (" (ns since the Unix epoch)" if k == "stamp_ns" else "") if k in _INTS else "a number"
        raise DwellFileError("bad_field", f"{p}: {k} must be {want}, got {v.dtype} {v.tolist()!r}")
    return int(v) if k in _INTS else float(v)


def _looks_like(head: bytes) -> str:
    if head.startswith(b"\x93NUMPY"):
        return "a single .npy array"
    if not head:
        return "empty"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return f"starts with bytes {head[:8].hex()}"
    return f"text starting {text[:24]!r}"
