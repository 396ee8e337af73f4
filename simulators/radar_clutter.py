"""Ground clutter scenes for the radar simulator: buildings and wind-blown trees.

A :class:`ClutterScene` is the stationary world around one radar, drawn once per site
(seeded) and kept over dwells, so its zero-Doppler echo is coherent from dwell to dwell as
a real scene's is (what a clutter map learns):

* buildings: strong point scatterers (walls, roof edges, 1-100 m^2), fixed phase, zero
  Doppler;
* trees: a stable part (trunk and branches) plus a wind-driven part whose Doppler spectrum
  is Gaussian around zero with velocity standard deviation ``sway_std_mps`` (0.05-0.3 m/s in
  light to strong wind; Billingsley's measured spectra are of this width near the peak),
  holding ``ac_fraction`` of the tree's power. The swaying part is a fresh random process in
  every dwell (drawn from the dwell's generator); only the stable part repeats.

Scatterers sit in the beam, on or near the ground, at any range of the radar's window. The
echo follows the same signal convention as :mod:`simulators.radar_echo` (beat tone per
range, channel phases from the line of sight). Pure numpy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.config import C_MPS, RadarConfig
from common.radar_model import RadarGeometry

__all__ = ["ClutterScene", "clutter_scene_echo", "draw_clutter_scene"]


@dataclass(frozen=True)
class ClutterScene:
    """Stationary scatterers around one radar (site ENU frame).

    Attributes
    ----------
    p_enu_m : (J, 3) scatterer positions, metres.
    rcs_m2 : (J,) radar cross-sections, square metres.
    phase_rad : (J,) fixed echo phase of the stable part.
    sway_std_mps : (J,) radial velocity standard deviation of the swaying part (0: a building).
    ac_fraction : (J,) share of the scatterer's power in the swaying part (0: a building).
    """

    p_enu_m: np.ndarray
    rcs_m2: np.ndarray
    phase_rad: np.ndarray
    sway_std_mps: np.ndarray
    ac_fraction: np.ndarray

    @property
    def n_trees(self) -> int:
        return int(np.count_nonzero(self.ac_fraction > 0))


def draw_clutter_scene(radar: RadarConfig, geom: RadarGeometry, rng: np.random.Generator,
                       n_buildings: int = 4, n_trees: int = 8, wind_sway_mps: tuple[float, float] = (0.05, 0.3),
                       exclude_range_m: tuple[float, float] | None = None) -> ClutterScene:
    """Draw buildings and trees in the radar's beam and range window.

    Parameters
    ----------
    radar, geom : the radar and its geometry.
    rng : seeded generator (the scene; keep it apart from the per-dwell generator).
    n_buildings, n_trees : how many of each.
    wind_sway_mps : range of the trees' radial sway standard deviation, m/s.
    exclude_range_m : (lo, hi) ranges kept free of clutter, metres (None: none).
    """
    wf = radar.waveform
    n = n_buildings + n_trees
    lo = wf.range_offset_m + 1.0 * wf.range_bin_m
    hi = wf.range_offset_m + (wf.samples_per_chirp - 1.0) * wf.range_bin_m
    r = rng.uniform(lo, hi, n)
    if exclude_range_m is not None:
        a, b = exclude_range_m
        bad = (r > a) & (r < b)
        r[bad] = np.where(rng.uniform(size=bad.sum()) < 0.5, rng.uniform(lo, max(lo, a), bad.sum()),
                          rng.uniform(min(b, hi), hi, bad.sum()))
    bw_az = np.radians(radar.link.beamwidth_az_deg)
    az = radar.yaw_rad + rng.uniform(-0.4, 0.4, n) * bw_az
    h = max(geom.position_enu_m[2], 1.0)
    el = -np.arcsin(np.clip(h * rng.uniform(0.3, 1.0, n) / r, 0.0, 0.99))  # on and above the ground
    p = geom.rae_to_enu(r, az, el)
    is_tree = np.arange(n) >= n_buildings
    rcs = np.where(is_tree, 10 ** rng.uniform(-1.0, 0.5, n), 10 ** rng.uniform(0.0, 2.0, n))
    sway = np.where(is_tree, rng.uniform(*wind_sway_mps, n), 0.0)
    ac = np.where(is_tree, rng.uniform(0.1, 0.5, n), 0.0)
    return ClutterScene(np.asarray(p, float).reshape(n, 3), rcs, rng.uniform(0, 2 * np.pi, n), sway, ac)


def _sway_process(K: int, prf_hz: float, f_std_hz: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(J, K) unit-power complex Gaussian processes with Gaussian Doppler spectra of std ``f_std_hz``."""
    f = np.fft.fftfreq(K, 1.0 / prf_hz)
    psd = np.exp(-0.5 * (f[None, :] / np.maximum(f_std_hz[:, None], 1e-3)) ** 2)
    psd /= psd.sum(axis=1, keepdims=True)
    w = (rng.standard_normal((f_std_hz.size, K)) + 1j * rng.standard_normal((f_std_hz.size, K))) / np.sqrt(2)
    return np.fft.ifft(w * np.sqrt(psd), axis=1) * K  # E|x|^2 = K^2 sum(psd) / K^2 = 1


def clutter_scene_echo(radar: RadarConfig, geom: RadarGeometry, scene: ClutterScene, t_k: np.ndarray,
                       rng: np.random.Generator, received_power_w, beam_gain, channel_phases) -> np.ndarray:
    """Beat samples (M, K, N) complex64 of the scene during one dwell.

    The radar-equation, beam and channel helpers are passed in from
    :mod:`simulators.radar_echo` (one forward model for targets and clutter).
    """
    wf = radar.waveform
    K, N = len(t_k), wf.samples_per_chirp
    rel = scene.p_enu_m - geom.position_enu_m
    r = np.linalg.norm(rel, axis=1)
    fb = 2 * wf.slope_hz_per_s * (r - wf.range_offset_m) / C_MPS
    ok = (fb >= 0) & (fb < wf.sample_rate_hz)
    M = len(wf.rx_positions_m)
    out = np.zeros((M, K, N), np.complex64)
    if not ok.any():
        return out
    rab = geom.enu_to_boresight(scene.p_enu_m[ok])
    gain = beam_gain(radar, rab[:, 1], rab[:, 2])
    amp = np.sqrt(received_power_w(radar, scene.rcs_m2[ok], r[ok], gain))  # (J,)
    ac = scene.ac_fraction[ok]
    sway = _sway_process(K, 1.0 / wf.chirp_interval_s, 2 * scene.sway_std_mps[ok] / wf.wavelength_m, rng)
    slow = amp[:, None] * (np.sqrt(1 - ac)[:, None] * np.exp(1j * scene.phase_rad[ok])[:, None]
                           + np.sqrt(ac)[:, None] * sway)  # (J, K)
    u_b = rel[ok] @ geom.R_enu_from_bore
    u_b /= np.linalg.norm(u_b, axis=1, keepdims=True)
    c = channel_phases(radar, u_b)  # (M, J)
    F = np.exp(2j * np.pi * fb[ok][:, None] * np.arange(N)[None, :] / wf.sample_rate_hz)  # (J, N)
    for m in range(M):
        out[m] = ((slow * c[m][:, None]).T @ F).astype(np.complex64)
    return out
