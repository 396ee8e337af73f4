"""Random FMCW radar configurations for training and evaluation (carrier, bins, channels, dwell).

:func:`draw_radar` returns a :class:`common.config.RadarConfig` that the agent accepts
(unambiguous radial speed >= 150 m/s, dwell >= 20 ms, >= 64 chirps) with

* carrier 9-77 GHz (log-uniform),
* range bin 0.15-3 m (log-uniform; sweep bandwidth from it),
* 1-4 receive channels at half-wavelength spacing (1: no angles; 2: azimuth; 3: L; 4: 2x2),
* chirp interval from 1 to 1.6 times the shortest the aliasing rule allows (capped at 60 us),
* dwell 20-90 ms, 32 or 64 samples per chirp,

and the pose, link budget and detection settings of a base radar (the demo's), so a
drawn target can be placed in its beam. :data:`HELD_OUT_RADAR` is a configuration the
training never draws (a 35 GHz, 0.5 m-bin, 2-channel radar with 8 ms-short chirps... see
:func:`held_out_radar`).
"""

from __future__ import annotations

import numpy as np

from common.config import C_MPS, RadarConfig

__all__ = ["draw_radar", "held_out_radar", "in_training_region"]

V_UNAMBIGUOUS_MIN_MPS = 150.0
MAX_CHIRPS = 8192  # keeps a 77 GHz dwell's cost near the demo radar's (dwell >= 20 ms still)


def _layout(m: int, lam: float) -> list[list[float]]:
    d = 0.5 * lam
    return {1: [[0.0, 0.0]], 2: [[0.0, 0.0], [d, 0.0]], 3: [[0.0, 0.0], [d, 0.0], [0.0, d]],
            4: [[0.0, 0.0], [d, 0.0], [0.0, d], [d, d]]}[m]


def make_radar(base: RadarConfig, carrier_hz: float, range_bin_m: float, channels: int, dwell_s: float,
               samples_per_chirp: int = 64, interval_factor: float = 1.0, rid: str = "trainradar") -> RadarConfig:
    """A radar like ``base`` with the given waveform parameters (SI units)."""
    lam = C_MPS / carrier_hz
    t_max = lam / (4 * V_UNAMBIGUOUS_MIN_MPS * 1.02)
    interval = min(t_max, 60e-6) / interval_factor if interval_factor > 1 else min(t_max, 60e-6)
    duration = 0.85 * interval
    fs = samples_per_chirp / (0.95 * duration)
    bandwidth = C_MPS / (2 * 0.95 * range_bin_m)
    k = int(min(MAX_CHIRPS, max(64, round(max(dwell_s, 0.02) / interval))))
    if k * interval < 0.02 and k < MAX_CHIRPS:  # rounded under the agent's 20 ms minimum (check_dwell refuses it)
        k += 1
    wf = base.waveform.model_copy(update={
        "carrier_hz": carrier_hz, "bandwidth_hz": bandwidth, "chirp_duration_s": duration,
        "chirp_interval_s": interval, "sample_rate_hz": fs, "samples_per_chirp": samples_per_chirp,
        "chirps_per_dwell": k, "range_offset_m": max(0.0, 30.0 - 8 * range_bin_m),
        "rx_positions_m": _layout(channels, lam)})
    wf = type(wf).model_validate(wf.model_dump())
    return base.model_copy(update={"waveform": wf, "id": rid})


def draw_radar(base: RadarConfig, rng: np.random.Generator) -> RadarConfig:
    """A random radar in the training region, like ``base`` otherwise."""
    while True:
        carrier = float(np.exp(rng.uniform(np.log(9e9), np.log(77e9))))
        bin_m = float(np.exp(rng.uniform(np.log(0.15), np.log(3.0))))
        channels = int(rng.integers(1, 5))
        dwell = float(rng.uniform(0.02, 0.09))
        n = int(rng.choice([32, 64]))
        if in_training_region(carrier, bin_m, channels):
            return make_radar(base, carrier, bin_m, channels, dwell, n, float(rng.uniform(1.0, 1.6)))


def in_training_region(carrier_hz: float, range_bin_m: float, channels: int) -> bool:
    """False in the held-out corner (30-40 GHz with 0.3-0.7 m bins and 2 channels)."""
    return not (30e9 <= carrier_hz <= 40e9 and 0.3 <= range_bin_m <= 0.7 and channels == 2)


def held_out_radar(base: RadarConfig) -> RadarConfig:
    """A configuration never drawn in training: 35 GHz, 0.5 m bins, 2 channels, 40 ms dwell."""
    return make_radar(base, 35e9, 0.5, 2, 0.04, 64, 1.0, rid="heldout35g")
