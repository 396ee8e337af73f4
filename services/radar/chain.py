"""The radar processing chain, wired: dwell -> per-target reports (pure; no I/O).

range FFT -> clutter suppression -> integrated profile -> OS-CFAR (less the bins the
clutter map has learned as moving clutter; beside a detection dropped as swaying clutter,
once more on the profile without the sway band: :mod:`services.radar.beside_clutter`) ->
per target: slow-time signals -> direction ->
beamformed slow time -> (a body at zero Doppler, :mod:`services.radar.clutter_map`: the
un-notched slow time less the learned clutter echo) -> Gabor spectrogram -> micro-Doppler
features -> stationary clutter dropped -> class scores -> blade count / rotation rate ->
ENU position and covariance through :class:`common.radar_model.RadarGeometry`.

The clutter map is state over dwells: :func:`process_dwell` takes the previous one and
returns the next in ``ChainResult.clutter_map`` (None in: a single dwell on its own).

Every stage is timed (``ChainResult.timings_ms``) for the status line and the benchmark.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from dataclasses import dataclass, field

import numpy as np

from common.config import RadarDetectionSettings
from services.radar.beside_clutter import profile_without_sway, sway_neighbourhood
from services.radar.classifier import (
    RADAR_CLASSES,
    Classifier,
    feature_vector,
    gated_scores,
    probs_to_scores,
)
from services.radar.clutter_map import (
    BODY_RATIO,
    CLUTTER_V_MAX_MPS,
    ClutterMap,
    doppler_notch,
    map_key,
    update_clutter_map,
    zero_doppler_excess,
)
from services.radar.detection import (
    MAINLOBE_BINS,
    RangeDetection,
    detect_targets,
    integrate,
    suppress_clutter_with_static,
)
from services.radar.direction import Direction, estimate_direction
from services.radar.dwell_check import Dwell
from services.radar.gabor import Spectrogram, gabor_spectrogram
from services.radar.microdoppler import (
    MicroFeatures,
    blade_count_and_rate,
    body_doppler_hz,
    body_spectrum,
    hann_window,
    microdoppler_features,
)
from services.radar.range_profile import fast_time_window, range_fft
from services.radar.separation import beamform, slow_time_signals

__all__ = ["STAGES", "ChainResult", "TargetReport", "process_dwell"]

STAGES = ("range_fft", "clutter_cfar", "direction", "gabor", "microdoppler", "classify")
RESID_CLUTTER_FACTOR = 0.0  # off: at 4 (6 dB over the learned moving clutter) it learned a weak slow target missed in some dwells out of existence (paper Table 3)
BODY_OVER_BLADES = 1e3  # a body's zero-Doppler power stays within 30 dB of its blades' (notch residual)
STATIC_DOMINANT = 1.0  # zero-Doppler power over notch residual that makes a still, bladeless echo clutter
SLOW_BAND_FACTOR = 1.5  # body Doppler within this many clutter bands: measured on the un-notched signal
CLUTTER_IN_BAND_SHARE = 0.5  # residual power within the clutter band that, with no micro-Doppler, is clutter
FAR_BAND_FACTOR = 3.0  # Doppler beyond this many clutter bands (3 m/s) is no tree's sway
FAR_MIN_SNR = 1.2  # mean per-chirp SNR there below which a swaying echo is clutter (noise alone: ~0.27)
STILL_CENTRE_MPS = 0.3  # a swaying echo's in-band power centred closer to zero Doppler than this is a tree's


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
    body_at_zero_doppler: bool = False  # the zero-Doppler line was kept as the target's body

    @property
    def label(self) -> str:
        return max(self.class_scores, key=self.class_scores.get)


@dataclass
class ChainResult:
    targets: list[TargetReport]
    profile: np.ndarray  # (N,) integrated clutter-suppressed profile
    range_axis_m: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)
    clutter_map: ClutterMap | None = None  # learned over this and earlier dwells
    rejected_clutter: int = 0  # detections dropped as stationary clutter


def _known_noise(dwell: Dwell) -> float | None:
    """Thermal noise per range bin after the windowed FFT, if the dwell states its noise."""
    if dwell.noise_power_w is None or dwell.noise_power_w <= 0:
        return None
    w = fast_time_window(dwell.samples.shape[2])
    return float(dwell.noise_power_w * np.sum(w.astype(np.float64) ** 2))


def _is_still_clutter(feats: MicroFeatures, in_band_share: float, static_power: float, resid_power: float,
                      far_snr: float, centre_mps) -> bool:
    """A detection whose power sits at and around zero Doppler: a tree or a wall.

    ``in_band_share``: the share of its notch residual within the clutter band (wind sway);
    ``static_power`` over ``resid_power``: its zero-Doppler line against that residual;
    ``far_snr``: the mean per-chirp SNR of what lies beyond :data:`FAR_BAND_FACTOR` clutter
    bands (3 m/s) from zero Doppler (:func:`_far_snr`). Clutter when most of the residual
    sways in the band and either it has no flash rate to publish, nothing beyond reaches
    :data:`FAR_MIN_SNR` (a "flash band" found is then the sway's tail or noise: trees gave
    flash confidences of 0-0.16; the paper site's slowly drifting 4 m helicopters, whose faint
    blades give a far SNR of only 0.4-0.6, 0.95-0.99) and its in-band power is centred on zero
    Doppler (``centre_mps()``, called only then: the power-weighted mean radial speed within
    the band, below :data:`STILL_CENTRE_MPS`; a slow bird's body line sits off zero), or there
    is no micro-Doppler and a zero-Doppler line dominates. A bird slower than 0.3 m/s
    radially with nothing beyond 3 m/s, or in the bins of a tree that outshines it, is lost
    with the tree. A bird slower than 3 m/s in the
    bins of a tree that outshines it is lost with the tree.
    """
    if in_band_share <= CLUTTER_IN_BAND_SHARE:
        return False
    no_flash = feats.published_flash_rate_hz is None
    return (no_flash and far_snr < FAR_MIN_SNR and abs(centre_mps()) < STILL_CENTRE_MPS) or (feats.tip_doppler_hz <= 0 and static_power > STATIC_DOMINANT * resid_power)


def _far_snr(spectrum: tuple[np.ndarray, np.ndarray], far_hz: float, noise_bin: float) -> float:
    """Mean per-chirp SNR of a dwell-long Doppler spectrum (:func:`body_spectrum`: noise-subtracted, Hann,
    noise ``noise_bin`` per chirp over the target's bins) beyond +-``far_hz``."""
    P, f = spectrum
    w2 = float(np.sum(hann_window(P.size, "float32") ** 2))
    return float(P[np.abs(f) > far_hz].sum() / max(noise_bin * w2 * P.size, 1e-300))


def _band_centre_mps(x_kb: np.ndarray, prf_hz: float, band_hz: float, wavelength_m: float) -> float:
    """Power-weighted mean radial speed of slow time (K, B) within the clutter band +-``band_hz``, m/s."""
    P, f = body_spectrum(x_kb, prf_hz, 0.0)
    m = np.abs(f) <= band_hz
    return float(-(P[m] * f[m]).sum() / max(P[m].sum(), 1e-300) * wavelength_m / 2)


@dataclass
class _Dwell:
    """What every target of one dwell is measured against (the chain's intermediate arrays)."""

    dwell: Dwell
    settings: RadarDetectionSettings
    classifier: Classifier | None
    beamwidths_rad: tuple[float, float]
    X: np.ndarray  # (M, K, N) range spectra
    Xc: np.ndarray  # (M, K, N) clutter-suppressed
    S: np.ndarray  # (M, N) zero-Doppler echo
    prof: np.ndarray  # (N,) integrated profile of Xc
    excess: np.ndarray  # (N,) zero-Doppler power beyond the learned clutter
    ref: np.ndarray  # (N,) what clutter alone leaves there
    learned: np.ndarray | None  # (M, N) learned clutter echo
    band_hz: float  # the clutter (sway) band, +-Hz
    tm: dict[str, float]


def _target(c: _Dwell, det: RangeDetection) -> TargetReport | None:
    """One detection -> its report, or None when it is stationary clutter."""
    dwell, M = c.dwell, c.Xc.shape[0]
    ta = time.perf_counter()
    sig = slow_time_signals(c.Xc, det)
    dirn = estimate_direction(sig, dwell.rx_positions_m, dwell.wavelength_m, dwell.geometry, det.snr_db,
                              *c.beamwidths_rad)
    x_kb = beamform(sig, dirn.channel_phase_rad)
    noise = det.noise_level * M
    k = det.peak_bin
    # what sways in the clutter band (trees, up to tens of dB above a bird) is never the
    # target's body unless it hovers: judge the body's Doppler without it
    p_all = float(np.vdot(x_kb, x_kb).real)
    x_full = x_kb
    x_kb = doppler_notch(x_kb, dwell.prf_hz, c.band_hz)
    in_band = 1.0 - float(np.vdot(x_kb, x_kb).real) / max(p_all, 1e-300)
    spectrum = body_spectrum(x_kb, dwell.prf_hz, noise)  # reused by the features unless the body is kept
    f_body = body_doppler_hz(x_kb, dwell.prf_hz, noise, spectrum)
    far_snr = _far_snr(spectrum, FAR_BAND_FACTOR * c.band_hz, noise * x_kb.shape[1])
    if abs(f_body) <= SLOW_BAND_FACTOR * c.band_hz:
        # a slow target: the notch's hole, centred on zero, pulls the blades' centre of
        # symmetry towards zero; measured on the full signal, it is the body's own
        f_full = body_doppler_hz(x_full, dwell.prf_hz, noise)
        if abs(f_full) <= SLOW_BAND_FACTOR * c.band_hz:
            f_body = f_full
    # a body at zero Doppler: well above what clutter leaves there, yet not so far above the
    # target's own moving (blade) power that it can only be a wall sharing the bin
    body_zero = bool(BODY_RATIO * c.ref[k] < c.excess[k] < BODY_OVER_BLADES * c.prof[k]) and abs(f_body) <= c.band_hz
    if body_zero:  # a hovering body: keep its zero-Doppler line, less the learned clutter echo
        raw = c.X[:, :, list(det.bins)]
        if c.learned is not None:
            raw = raw - c.learned[:, None, list(det.bins)]
        x_kb = beamform(raw, dirn.channel_phase_rad)
        snr = 10 ** (det.snr_db / 10) + max(c.excess[k] - c.ref[k], 0.0) / max(det.noise_level, 1e-300)
        det = dataclasses.replace(det, snr_db=float(10 * np.log10(snr)))
    tb = time.perf_counter()
    spec = gabor_spectrogram(x_kb, dwell.prf_hz, noise)
    tc = time.perf_counter()
    feats = microdoppler_features(x_kb, spec, dwell.prf_hz, dwell.wavelength_m, noise, dirn.el_rad,
                                  None if body_zero else f_body, None if body_zero else spectrum)
    td = time.perf_counter()
    c.tm["direction"] += (tb - ta) * 1e3
    c.tm["gabor"] += (tc - tb) * 1e3
    c.tm["microdoppler"] += (td - tc) * 1e3
    if _is_still_clutter(feats, in_band, float((c.S[:, k].real**2 + c.S[:, k].imag**2).mean()), float(c.prof[k]),
                         far_snr, functools.partial(_band_centre_mps, x_full, dwell.prf_hz, c.band_hz,
                                                    dwell.wavelength_m)):
        return None
    st, clf = c.settings, c.classifier
    scores = probs_to_scores(gated_scores(clf, feature_vector(feats, det.snr_db)[None], np.array([det.snr_db]),
                                          st.microdoppler_min_snr_db)[0],
                             clf.classes if clf is not None else RADAR_CLASSES)
    label = max(scores, key=scores.get)
    blades, rate = blade_count_and_rate(label, feats) if max(scores.values()) > 0.5 and \
        feats.published_flash_rate_hz is not None else (None, None)
    range_std = dwell.range_bin_m * max(0.15, 1.0 / np.sqrt(10 ** (det.snr_db / 10)))
    p = dwell.geometry.rae_to_enu(det.range_m, dirn.az_rad, dirn.el_rad)
    cov = dwell.geometry.covariance_enu(det.range_m, dirn.az_rad, dirn.el_rad, range_std, dirn.az_std_rad,
                                        dirn.el_std_rad)
    c.tm["classify"] += (time.perf_counter() - td) * 1e3
    return TargetReport(det, dirn, feats, spec, scores, blades, rate, float(range_std), np.asarray(p),
                        np.asarray(cov), body_zero)


def _measure(c: _Dwell, dets: list[RangeDetection], out: list[TargetReport], clutter_bins: list[int]) -> None:
    """Each detection's report onto ``out``, or its peak bin onto ``clutter_bins`` when it is clutter."""
    for det in dets:
        rep = _target(c, det)
        if rep is None:
            clutter_bins.append(det.peak_bin)
        else:
            out.append(rep)


def process_dwell(dwell: Dwell, settings: RadarDetectionSettings, classifier: Classifier | None,
                  beamwidth_az_rad: float = np.radians(60.0), beamwidth_el_rad: float = np.radians(40.0),
                  workers: int | None = None, clutter_map: ClutterMap | None = None) -> ChainResult:
    """Run the chain on one checked dwell (``clutter_map``: the previous dwell's, or None)."""
    tm: dict[str, float] = dict.fromkeys(STAGES, 0.0)
    t0 = time.perf_counter()
    X = range_fft(dwell.samples, workers=workers)
    t1 = time.perf_counter()
    tm["range_fft"] = (t1 - t0) * 1e3
    Xc, S = suppress_clutter_with_static(X)  # S: the zero-Doppler echo (slow-time mean), (M, N)
    prof = integrate(Xc)
    axis = dwell.range_axis_m()
    M, K, _ = Xc.shape
    key = map_key(X.shape, dwell.wavelength_m, dwell.range_bin_m, dwell.range_offset_m, dwell.geometry.position_enu_m)
    detect = functools.partial(detect_targets, range_axis_m=axis, guard=settings.cfar_guard_cells,
                               train=settings.cfar_training_cells, pfa=settings.cfar_pfa, looks=M * K,
                               min_snr_db=settings.min_snr_db, max_targets=settings.max_targets,
                               known_noise=_known_noise(dwell))
    dets = detect(prof)
    if clutter_map is not None and clutter_map.key == key:
        dets = [d for d in dets if clutter_map.count_n[d.peak_bin] < 1
                or prof[d.peak_bin] > RESID_CLUTTER_FACTOR * clutter_map.resid_n[d.peak_bin]]
    noise_bin = dets[0].noise_level if dets else float(np.median(prof))
    excess, ref = zero_doppler_excess(S, clutter_map, key, noise_bin, K)
    learned = clutter_map.static_mn if clutter_map is not None and clutter_map.key == key else None
    band_hz = 2 * CLUTTER_V_MAX_MPS / dwell.wavelength_m
    t2 = time.perf_counter()
    tm["clutter_cfar"] = (t2 - t1) * 1e3
    c = _Dwell(dwell, settings, classifier, (beamwidth_az_rad, beamwidth_el_rad), X, Xc, S, prof, excess, ref,
               learned, band_hz, tm)
    out: list[TargetReport] = []
    clutter_bins: list[int] = []  # detections found to be still clutter: the map learns them
    _measure(c, dets, out, clutter_bins)
    if clutter_bins:  # beside a tree dropped as clutter: its sway no longer hides a target there
        t3 = time.perf_counter()
        near = sway_neighbourhood(clutter_bins, prof.size)
        seen = [d.peak_bin for d in dets]
        again = [d for d in detect(profile_without_sway(X, prof, near, dwell.prf_hz, band_hz))
                 if d.peak_bin in near and all(abs(d.peak_bin - b) > MAINLOBE_BINS for b in seen)]
        tm["clutter_cfar"] += (time.perf_counter() - t3) * 1e3
        _measure(c, again, out, clutter_bins)
        dets = dets + again
    cmap = update_clutter_map(clutter_map, key, S, prof, [d.peak_bin for d in dets if d.peak_bin not in clutter_bins])
    tm["total"] = (time.perf_counter() - t0) * 1e3
    return ChainResult(out, prof, axis, tm, cmap, len(clutter_bins))
