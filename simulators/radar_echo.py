"""FMCW radar echo synthesis: targets -> complex beat samples of one dwell.

Signal model (the contract documented in ``common/README.md``, "Radar dwell format"): complex (I/Q)
dechirped beat samples ``x[m, k, n]`` for receive channel m, chirp k (slow time,
``t_k = t0 + k * chirp_interval_s``) and fast-time sample n (``n / sample_rate_hz`` after
the ramp start). A scatterer at range R contributes

    a * exp(+j 2 pi f_b n / fs) * exp(-j 4 pi R_k / lambda) * c_m,
    f_b = 2 S (R - range_offset_m) / c,   c_m = exp(+j 2 pi (h_m u_x + v_m u_z) / lambda)

with S the chirp slope, (h_m, v_m) the channel's position in the antenna plane and
(u_x, u_z) the line of sight in the radar boresight frame (x right, z up). An
approaching scatterer therefore has a positive Doppler ``f_D = -2 v_r / lambda``. Beat
frequencies outside the complex IF band [0, fs) are removed by the receiver's filter.

Amplitudes follow the radar equation with the site's link budget,
``P_r = P_t G^2 lambda^2 sigma g(theta)^2 / ((4 pi)^3 R^4 L)`` (g the Gaussian beam
pattern), against thermal noise ``k T0 F fs`` per complex sample.

Efficiency (stop-and-hop): per scatterer only the slow-time phase is evaluated exactly;
the fast-time beat tone of a target uses its body range per chirp; the dwell is built
from outer products per target and channel, and the ground clutter as one matrix
product per channel. No I/O.
"""

from __future__ import annotations

import zlib

import numpy as np

from common.config import C_MPS, RadarConfig
from common.messages import RadarDwell
from common.radar_model import RadarGeometry
from simulators.radar_clutter import ClutterScene, clutter_scene_echo
from simulators.radar_multipath import Multipath, bounce_paths
from simulators.radar_scatterers import line_echo, target_scatterers
from simulators.targets import TargetState

__all__ = [
    "BOLTZMANN",
    "CLUTTER_SIGMA0",
    "T0_K",
    "beam_gain",
    "dwell_message",
    "ground_seed",
    "noise_power_w",
    "received_power_w",
    "synthesize_dwell",
]

BOLTZMANN = 1.380649e-23
T0_K = 290.0
CLUTTER_SIGMA0 = 0.01  # ground reflectivity (m^2 per m^2), -20 dB: urban ground at low grazing


def _cis(phase_rad: np.ndarray) -> np.ndarray:
    """exp(j phase) for a float32 phase array, complex64 (SIMD cos/sin; ~20x faster than complex exp)."""
    out = np.empty(phase_rad.shape, np.complex64)
    out.real = np.cos(phase_rad)
    out.imag = np.sin(phase_rad)
    return out


def noise_power_w(radar: RadarConfig) -> float:
    """Thermal noise power per complex beat sample, watts (k T0 F fs)."""
    f = 10 ** (radar.link.noise_figure_db / 10)
    return BOLTZMANN * T0_K * f * radar.waveform.sample_rate_hz


def beam_gain(radar: RadarConfig, az_bore_rad, el_bore_rad) -> np.ndarray:
    """One-way power pattern relative to boresight (Gaussian with the -3 dB beamwidths)."""
    bw_az = np.radians(radar.link.beamwidth_az_deg)
    bw_el = np.radians(radar.link.beamwidth_el_deg)
    az, el = np.asarray(az_bore_rad, float), np.asarray(el_bore_rad, float)
    return np.exp(-4 * np.log(2) * ((az / bw_az) ** 2 + (el / bw_el) ** 2))


def received_power_w(radar: RadarConfig, rcs_m2, range_m, gain_one_way=1.0) -> np.ndarray:
    """Radar equation: received power for RCS ``rcs_m2`` at ``range_m``, watts."""
    link = radar.link
    pt = 10 ** ((link.tx_power_dbm - 30) / 10)
    g = 10 ** (link.antenna_gain_dbi / 10)
    loss = 10 ** (link.system_loss_db / 10)
    lam = radar.waveform.wavelength_m
    r = np.asarray(range_m, float)
    return pt * g * g * lam**2 * np.asarray(rcs_m2, float) * np.asarray(gain_one_way) ** 2 / (
        (4 * np.pi) ** 3 * r**4 * loss)


def _channel_phases(radar: RadarConfig, u_bore: np.ndarray) -> np.ndarray:
    """(M, ...) receive-channel phasors for boresight-frame unit vectors u_bore (..., 3)."""
    rx = np.asarray(radar.waveform.rx_positions_m, float)  # (M, 2): horizontal, vertical
    k = 2 * np.pi / radar.waveform.wavelength_m
    proj = rx[:, 0].reshape((-1,) + (1,) * (u_bore.ndim - 1)) * u_bore[..., 0] + \
        rx[:, 1].reshape((-1,) + (1,) * (u_bore.ndim - 1)) * u_bore[..., 2]
    return np.exp(1j * k * proj)


def _target_paths(radar: RadarConfig, geom: RadarGeometry, state: TargetState, t_k: np.ndarray,
                  multipath: Multipath | None = None) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The target's echo paths: [(slow time (K,) in sqrt(W), effective range (K,) m, mid-dwell
    arrival direction in the boresight frame (3,))]; the direct path first, then (with
    ``multipath``) the roof-bounce paths of :func:`simulators.radar_multipath.bounce_paths`."""
    lam = radar.waveform.wavelength_m
    sc = target_scatterers(state, t_k)
    mid = len(t_k) // 2
    pos = geom.position_enu_m

    def look(p_mid: np.ndarray) -> tuple[float, np.ndarray]:
        rab = geom.enu_to_boresight(p_mid)[0]
        rel = p_mid - pos
        return float(beam_gain(radar, rab[1], rab[2])), rel @ geom.R_enu_from_bore / np.linalg.norm(rel)

    r_body = np.linalg.norm(sc.body_enu_m - pos, axis=1)
    gain, u_b = look(sc.body_enu_m[mid])
    # points: exact slow-time phase per scatterer
    rp = np.linalg.norm(sc.point_enu_m - pos, axis=-1)  # (P, K)
    s = (np.sqrt(sc.point_rcs_m2)[:, None] * np.exp(-1j * 4 * np.pi * rp / lam)).sum(axis=0)
    if sc.line_rcs_m2.size:
        le = line_echo(sc.line_start_enu_m, sc.line_end_enu_m, pos, lam)
        s = s + (np.sqrt(sc.line_rcs_m2)[:, None] * le).sum(axis=0)
    out = [(s * np.sqrt(received_power_w(radar, 1.0, r_body, gain)), r_body, u_b)]
    if multipath is not None:
        img_enu_m, paths = bounce_paths(sc, multipath, pos, lam)
        g_img, u_img = look(img_enu_m[mid])
        for echo, r_eff, from_image, legs, weight in paths:
            g_one_way = np.sqrt(gain * g_img) if legs == 1 else g_img
            amp = np.sqrt(received_power_w(radar, 1.0, r_eff, g_one_way))
            out.append((weight * echo * amp, r_eff, u_img if from_image else u_b))
    return out


def ground_seed(radar: RadarConfig, geom: RadarGeometry, ground_z_enu_m: float) -> int:
    """Seed of one radar's ground: the same pose, waveform and ground give the same patches."""
    wf = radar.waveform
    key = (*np.round(geom.position_enu_m, 2), round(radar.yaw_rad, 4), round(radar.pitch_rad, 4), wf.carrier_hz,
           wf.range_bin_m, wf.range_offset_m, wf.samples_per_chirp, round(ground_z_enu_m, 2))
    return zlib.crc32(repr(key).encode())


def _clutter(radar: RadarConfig, geom: RadarGeometry, t_k: np.ndarray, ground_z_enu_m: float,
             n_fast: np.ndarray, seed: int) -> np.ndarray | None:
    """Ground clutter, (M, K, N) complex, or None when the ground is not in the window.

    The patches (range within their bin, phase) are drawn from ``seed``, not from the dwell's
    generator: the ground under a fixed radar is the same in every dwell, a zero-Doppler echo
    coherent from dwell to dwell (what a clutter map learns); what sways in the wind is the
    trees of :mod:`simulators.radar_clutter`. (Until 2026-12-21 the phases were drawn anew in
    every dwell, a ground no clutter map could learn.)
    """
    rng = np.random.default_rng(seed)
    wf = radar.waveform
    h = geom.position_enu_m[2] - ground_z_enu_m
    if h <= 0:
        return None
    nb = wf.samples_per_chirp
    r = wf.range_offset_m + (np.arange(nb) + rng.uniform(0, 1, nb)) * wf.range_bin_m
    ok = r > h * 1.01
    if not ok.any():
        return None
    r = r[ok]
    el_g = -np.arcsin(h / r)
    n_az = 1  # one patch scatterer per range bin across the beam (its RCS is the whole patch)
    bw_az = np.radians(radar.link.beamwidth_az_deg)
    az_off = (np.arange(n_az) - (n_az - 1) / 2) * bw_az / n_az
    az = radar.yaw_rad + az_off[None, :] + np.zeros_like(r)[:, None]  # (J, A)
    el = np.broadcast_to(el_g[:, None], az.shape)
    p = geom.rae_to_enu(np.broadcast_to(r[:, None], az.shape), az, el)
    rab = geom.enu_to_boresight(p.reshape(-1, 3)).reshape(az.shape + (3,))
    gain = beam_gain(radar, rab[..., 1], rab[..., 2])
    area = r[:, None] * wf.range_bin_m * (bw_az / n_az)
    amp = np.sqrt(received_power_w(radar, CLUTTER_SIGMA0 * area, r[:, None], gain))  # (J, A)
    phase0 = rng.uniform(0, 2 * np.pi, amp.shape)
    u_b = (p - geom.position_enu_m) @ geom.R_enu_from_bore
    u_b /= np.linalg.norm(u_b, axis=-1, keepdims=True)
    c = _channel_phases(radar, u_b)  # (M, J, A)
    echo = (amp * np.exp(1j * phase0)).astype(np.complex64)  # (J, A): the same in every chirp
    fb = 2 * wf.slope_hz_per_s * (r - wf.range_offset_m) / C_MPS
    F = _cis((2 * np.pi * fb[:, None] * n_fast[None, :] / wf.sample_rate_hz).astype(np.float32))  # (J, N)
    c = c.astype(np.complex64)
    out = np.empty((c.shape[0], len(t_k), nb), np.complex64)
    for m in range(c.shape[0]):
        out[m] = ((echo * c[m]).sum(axis=1) @ F)[None, :]
    return out


def synthesize_dwell(radar: RadarConfig, geom: RadarGeometry, states: list[TargetState], t0_s: float,
                     rng: np.random.Generator, clutter: bool = True, noise: bool = True,
                     ground_z_enu_m: float | None = None, scene: ClutterScene | None = None,
                     multipath: Multipath | None = None) -> np.ndarray:
    """Complex beat samples of one dwell starting at ``t0_s``.

    Parameters
    ----------
    radar : the radar's config (waveform, link budget, pose).
    geom : its geometry, from :func:`common.sensors.build_radar_geometry`.
    states : targets (any time stamp; each is moved along its velocity to every chirp).
    t0_s : dwell start on the targets' clock, seconds.
    rng : seeded generator (noise, the trees' sway); the ground patches come from
        :func:`ground_seed` (the same ground in every dwell).
    clutter, noise : switch the ground clutter / thermal noise off for physics tests.
    ground_z_enu_m : ground height in the site frame (default: min(0, radar z - 10 m)).
    scene : buildings and wind-blown trees (:func:`simulators.radar_clutter.draw_clutter_scene`),
        added whenever given (``clutter`` switches the ground patches); None (default): none.
    multipath : the roof under the radar (:class:`simulators.radar_multipath.Multipath`): every
        target's roof-bounce echoes are added; None (default): the direct echo only.

    Returns
    -------
    (rx channels, chirps, samples per chirp) complex64 ndarray, sqrt(watt) units.
    """
    wf = radar.waveform
    M, K, N = len(wf.rx_positions_m), wf.chirps_per_dwell, wf.samples_per_chirp
    t_k = t0_s + np.arange(K) * wf.chirp_interval_s
    n_fast = np.arange(N, dtype=float)
    out = np.zeros((M, K, N), np.complex64)
    paths = [p for st in states for p in _target_paths(radar, geom, st, t_k, multipath)]
    for s, r_body, u_b in paths:
        fb = 2 * wf.slope_hz_per_s * (r_body - wf.range_offset_m) / C_MPS  # (K,)
        inband = (fb >= 0) & (fb < wf.sample_rate_hz)
        if not inband.any():
            continue
        s = np.where(inband, s, 0.0).astype(np.complex64)
        # fast-time beat tone per chirp; its phase stays below 2 pi N, so float32 is exact enough
        phase = (2 * np.pi * np.outer(fb / wf.sample_rate_hz, n_fast)).astype(np.float32)  # (K, N)
        tk = s[:, None] * _cis(phase)
        c = _channel_phases(radar, u_b[None, :])[:, 0].astype(np.complex64)  # (M,)
        for m in range(M):
            out[m] += c[m] * tk
    if clutter:
        gz = min(0.0, geom.position_enu_m[2] - 10.0) if ground_z_enu_m is None else ground_z_enu_m
        cl = _clutter(radar, geom, t_k, gz, n_fast, ground_seed(radar, geom, gz))
        if cl is not None:
            out += cl.astype(np.complex64)
    if scene is not None:
        out += clutter_scene_echo(radar, geom, scene, t_k, rng, received_power_w, beam_gain, _channel_phases)
    if noise:
        sigma = np.float32(np.sqrt(noise_power_w(radar) / 2))
        w = rng.standard_normal((2, M, K, N), dtype=np.float32)
        out.real += sigma * w[0]
        out.imag += sigma * w[1]
    return out


def dwell_message(radar: RadarConfig, geom: RadarGeometry, samples: np.ndarray, stamp_ns: int,
                  seq: int) -> RadarDwell:
    """Wrap synthesised samples (M, K, N) and the radar's metadata in a :class:`RadarDwell`."""
    wf = radar.waveform
    x = np.ascontiguousarray(samples, dtype="<c8")
    return RadarDwell(
        radar_id=radar.id, stamp_ns=int(stamp_ns), seq=int(seq),
        carrier_hz=wf.carrier_hz, bandwidth_hz=wf.bandwidth_hz, chirp_duration_s=wf.chirp_duration_s,
        chirp_interval_s=wf.chirp_interval_s, sample_rate_hz=wf.sample_rate_hz,
        range_offset_m=wf.range_offset_m, rx_positions_m=[list(map(float, p)) for p in wf.rx_positions_m],
        boresight_az_rad=float(radar.yaw_rad), boresight_el_rad=float(radar.pitch_rad),
        position_enu_m=[float(v) for v in geom.position_enu_m], noise_power_w=noise_power_w(radar),
        shape=list(x.shape), samples=x.tobytes())
