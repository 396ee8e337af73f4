"""Validate a radar dwell and derive what the processing chain needs from its metadata.

Nothing about the waveform or the antenna layout is assumed: every quantity (range
bins, Doppler band, wavelength, receive positions, pointing) comes from the dwell.
A dwell that cannot be processed raises :class:`DwellError` with a short ``reason``
label (the agent's reject counter key). Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import C_MPS
from common.messages import RadarDwell
from common.radar_model import RadarGeometry

__all__ = ["MIN_DWELL_S", "MIN_UNAMBIGUOUS_SPEED_MPS", "Dwell", "DwellError", "check_dwell"]

# blade tips reach ~150 m/s: a chirp rate that cannot resolve that would fold the
# micro-Doppler spectrum onto itself and the features would be nonsense
MIN_UNAMBIGUOUS_SPEED_MPS = 150.0
MIN_DWELL_S = 0.02  # shorter than one flash period of the slowest rotor
MIN_CHIRPS = 64
MAX_ABS_SAMPLE = 1e12  # any unit (volts, ADC counts): beyond this |FFT|^2 overflows float32


class DwellError(ValueError):
    """A dwell the chain refuses; ``reason`` is a short counter label."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True)
class Dwell:
    """A checked dwell: samples plus derived waveform quantities (SI units).

    Attributes
    ----------
    samples : (M, K, N) complex64 beat samples (rx channel, chirp, fast-time sample).
    wavelength_m, slope_hz_per_s, range_bin_m, range_offset_m, prf_hz : waveform.
    rx_positions_m : (M, 2) receive phase centres in the antenna plane (horizontal, vertical).
    geometry : radar pose from the dwell metadata (position, boresight az/el; roll 0).
    noise_power_w : thermal noise per complex sample if the producer gave it, else None.
    stamp_ns, seq, radar_id : from the message.
    """

    samples: np.ndarray
    wavelength_m: float
    slope_hz_per_s: float
    sample_rate_hz: float
    range_bin_m: float
    range_offset_m: float
    prf_hz: float
    rx_positions_m: np.ndarray
    geometry: RadarGeometry
    noise_power_w: float | None
    stamp_ns: int
    seq: int
    radar_id: str

    @property
    def dwell_s(self) -> float:
        return self.samples.shape[1] / self.prf_hz

    def range_axis_m(self) -> np.ndarray:
        """(N,) range at the centre of each FFT bin: offset + bin * c / (2 B_sampled)."""
        return self.range_offset_m + np.arange(self.samples.shape[2]) * self.range_bin_m


def check_dwell(msg: RadarDwell) -> Dwell:
    """Validate ``msg`` beyond its schema and derive the processing quantities."""
    M, K, N = msg.shape
    if N < 8:
        raise DwellError("bad_shape", f"{N} samples per chirp; need at least 8")
    if K < MIN_CHIRPS:
        raise DwellError("bad_shape", f"{K} chirps; need at least {MIN_CHIRPS}")
    sampled_s = N / msg.sample_rate_hz
    if sampled_s > msg.chirp_duration_s * (1 + 1e-6):
        raise DwellError("aliasing", f"{N} samples at {msg.sample_rate_hz:g} Hz outlast the "
                                     f"{msg.chirp_duration_s:g} s ramp")
    lam = C_MPS / msg.carrier_hz
    v_max = lam / (4 * msg.chirp_interval_s)
    if v_max < MIN_UNAMBIGUOUS_SPEED_MPS:
        raise DwellError("aliasing", f"chirp interval {msg.chirp_interval_s:g} s resolves radial speeds "
                                     f"to {v_max:.0f} m/s only; blade tips need {MIN_UNAMBIGUOUS_SPEED_MPS:.0f}")
    if K * msg.chirp_interval_s < MIN_DWELL_S:
        raise DwellError("bad_shape", f"dwell of {K * msg.chirp_interval_s * 1e3:.1f} ms is shorter than "
                                      f"{MIN_DWELL_S * 1e3:.0f} ms")
    x = np.frombuffer(msg.samples, dtype="<c8").reshape(M, K, N)
    amax = float(np.abs(x.view(np.float32)).max())  # NaN and inf propagate through max
    if not np.isfinite(amax):
        raise DwellError("nan_samples", "samples contain NaN or infinity")
    if amax > MAX_ABS_SAMPLE:
        raise DwellError("out_of_range", f"sample magnitude {amax:.3g} exceeds {MAX_ABS_SAMPLE:g} "
                                         "(the FFT power would overflow float32)")
    slope = msg.bandwidth_hz / msg.chirp_duration_s
    range_bin = C_MPS / (2 * slope * sampled_s)
    geom = RadarGeometry.from_pose(msg.position_enu_m, msg.boresight_az_rad, msg.boresight_el_rad, 0.0)
    return Dwell(x, lam, slope, msg.sample_rate_hz, range_bin, msg.range_offset_m, 1.0 / msg.chirp_interval_s,
                 np.asarray(msg.rx_positions_m, float), geom, msg.noise_power_w, msg.stamp_ns, msg.seq, msg.radar_id)
