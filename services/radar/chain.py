"""The radar processing chain, wired: dwell -> per-target reports (pure; no I/O).

range FFT -> clutter suppression -> integrated profile -> OS-CFAR -> per target:
slow-time signals -> direction -> beamformed slow time -> Gabor spectrogram ->
micro-Doppler features -> class scores -> blade count / rotation rate -> ENU position
and covariance through :class:`common.radar_model.RadarGeometry`.

Every stage is timed (``ChainResult.timings_ms``) for the status line and the benchmark.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from common.config import RadarDetectionSettings
from services.radar.classifier import Classifier, feature_vector, gated_scores, probs_to_scores
from services.radar.detection import RangeDetection, detect_targets, integrate, suppress_clutter
from services.radar.direction import Direction, estimate_direction
from services.radar.dwell_check import Dwell
from services.radar.gabor import Spectrogram, gabor_spectrogram
from services.radar.microdoppler import MicroFeatures, blade_count_and_rate, microdoppler_features
from services.radar.range_profile import fast_time_window, range_fft
from services.radar.separation import beamform, slow_time_signals

__all__ = ["STAGES", "ChainResult", "TargetReport", "process_dwell"]

STAGES = ("range_fft", "clutter_cfar", "direction", "gabor", "microdoppler", "classify")


@dataclass
class TargetReport:
    detection: RangeDetection
    direction: Direction
    features: MicroFeatures
    spectrogram: Spectrogram
    class_scores: dict[str, float]
    blade_count: int | None
    rotation_rate_hz: float | None
    range_std_m: float
    p_enu_m: np.ndarray
    cov_enu_m2: np.ndarray

    @property
    def label(self) -> str:
        return max(self.class_scores, key=self.class_scores.get)


@dataclass
class ChainResult:
    targets: list[TargetReport]
    profile: np.ndarray  # (N,) integrated clutter-suppressed profile
    range_axis_m: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)


def _known_noise(dwell: Dwell) -> float | None:
    """Thermal noise per range bin after the windowed FFT, if the dwell states its noise."""
    if dwell.noise_power_w is None or dwell.noise_power_w <= 0:
        return None
    w = fast_time_window(dwell.samples.shape[2])
    return float(dwell.noise_power_w * np.sum(w.astype(np.float64) ** 2))


def process_dwell(dwell: Dwell, settings: RadarDetectionSettings, classifier: Classifier | None,
                  beamwidth_az_rad: float = np.radians(60.0), beamwidth_el_rad: float = np.radians(40.0),
                  workers: int | None = None) -> ChainResult:
    """Run the chain on one checked dwell."""
    tm: dict[str, float] = dict.fromkeys(STAGES, 0.0)
    t0 = time.perf_counter()
    X = range_fft(dwell.samples, workers=workers)
    t1 = time.perf_counter()
    tm["range_fft"] = (t1 - t0) * 1e3
    Xc = suppress_clutter(X)
    prof = integrate(Xc)
    axis = dwell.range_axis_m()
    M, K, _ = Xc.shape
    dets = detect_targets(prof, axis, guard=settings.cfar_guard_cells, train=settings.cfar_training_cells,
                          pfa=settings.cfar_pfa, looks=M * K, min_snr_db=settings.min_snr_db,
                          max_targets=settings.max_targets, known_noise=_known_noise(dwell))
    t2 = time.perf_counter()
    tm["clutter_cfar"] = (t2 - t1) * 1e3
    out = []
    for det in dets:
        ta = time.perf_counter()
        sig = slow_time_signals(Xc, det)
        dirn = estimate_direction(sig, dwell.rx_positions_m, dwell.wavelength_m, dwell.geometry, det.snr_db,
                                  beamwidth_az_rad, beamwidth_el_rad)
        x_kb = beamform(sig, dirn.channel_phase_rad)
        tb = time.perf_counter()
        noise = det.noise_level * M
        spec = gabor_spectrogram(x_kb, dwell.prf_hz, noise)
        tc = time.perf_counter()
        feats = microdoppler_features(x_kb, spec, dwell.prf_hz, dwell.wavelength_m, noise, dirn.el_rad)
        td = time.perf_counter()
        scores = probs_to_scores(gated_scores(classifier, feature_vector(feats, det.snr_db)[None],
                                              np.array([det.snr_db]), settings.microdoppler_min_snr_db)[0])
        label = max(scores, key=scores.get)
        blades, rate = blade_count_and_rate(label, feats) if max(scores.values()) > 0.5 else (None, None)
        range_std = dwell.range_bin_m * max(0.15, 1.0 / np.sqrt(10 ** (det.snr_db / 10)))
        p = dwell.geometry.rae_to_enu(det.range_m, dirn.az_rad, dirn.el_rad)
        cov = dwell.geometry.covariance_enu(det.range_m, dirn.az_rad, dirn.el_rad, range_std, dirn.az_std_rad,
                                            dirn.el_std_rad)
        te = time.perf_counter()
        tm["direction"] += (tb - ta) * 1e3
        tm["gabor"] += (tc - tb) * 1e3
        tm["microdoppler"] += (td - tc) * 1e3
        tm["classify"] += (te - td) * 1e3
        out.append(TargetReport(det, dirn, feats, spec, scores, blades, rate, float(range_std), np.asarray(p),
                                np.asarray(cov)))
    tm["total"] = (time.perf_counter() - t0) * 1e3
    return ChainResult(out, prof, axis, tm)
