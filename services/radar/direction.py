"""Direction of arrival from the phase differences across the receive channels.

For a plane wave from boresight-frame direction u (x right, y forward, z up), channel m
at antenna-plane position (h_m, v_m) sees phase ``2 pi (h_m u_x + v_m u_z) / lambda``
relative to the origin (the sign of ``common/README.md``, "Radar dwell format"). The phase of the
cross-correlation of channel m with channel 0 over the target's samples gives the
differences; a least-squares fit over all baselines gives (u_x, u_z). With a layout
that spans only one direction, the other component is taken from the beam pointing
(0) with the beamwidth as its uncertainty; with one channel, both. Baselines longer than
half a wavelength are ambiguous; the layouts shipped use half-wavelength spacing.

Angles are returned in the site frame (azimuth clockwise from north, elevation) via the
radar geometry. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.radar_model import RadarGeometry

__all__ = ["ANGLE_FLOOR_RAD", "Direction", "estimate_direction", "mixing_phase_std_rad"]

ANGLE_FLOOR_RAD = np.radians(0.2)  # array calibration floor


@dataclass(frozen=True)
class Direction:
    az_rad: float  # site azimuth, clockwise from north
    el_rad: float  # site elevation
    az_std_rad: float
    el_std_rad: float
    az_bore_rad: float
    el_bore_rad: float
    channel_phase_rad: np.ndarray  # (M,) measured phase of each channel relative to channel 0


def mixing_phase_std_rad(signals: np.ndarray, corr: np.ndarray, rho: float) -> float:
    """Phase uncertainty from a second source in the same range bins, rad (0 for one plane wave).

    Two targets less than a range bin apart share the bins, and the phase of the channel
    cross-correlation is then a power-weighted blend of their two phases: the angle lands
    between them, off both, with a thermal-noise standard deviation that says nothing of
    it. The blend shows as lost coherence. With one plane wave in noise, channel m's
    coherence with channel 0, ``|corr_m| / sqrt(E_0 E_m)``, is ``rho / (1 + rho)``; for a
    blend of powers P1 >= P2 whose phases differ by d, the phase error is at most about
    ``sqrt(2 (1 - g))`` for the blend's coherence ``g`` (small ``P2 / P1``: error
    ``(P2/P1) d``, ``1 - g ~ (P2/P1) d^2 / 2``). The coherence lost beyond what the SNR
    explains, less its own estimation noise (``1 / sqrt(n)``), sets that bound.

    Parameters
    ----------
    signals : (M, K, B) slow-time samples of the target's bins.
    corr : (M,) ``sum x_m conj(x_0)`` over the samples.
    rho : per-sample SNR (linear) of the detection.
    """
    M, K, B = signals.shape
    if M < 2:
        return 0.0
    energy = np.einsum("mkb,mkb->m", signals, signals.conj()).real
    g = np.abs(corr[1:]) / np.sqrt(np.maximum(energy[0] * energy[1:], 1e-30))
    expected = rho / (1.0 + rho)
    lost = expected - float(np.min(g)) - 1.0 / np.sqrt(K * B)
    return float(np.sqrt(2.0 * lost / expected)) if lost > 0 else 0.0


def estimate_direction(signals: np.ndarray, rx_positions_m: np.ndarray, wavelength_m: float,
                       geometry: RadarGeometry, snr_db: float, beamwidth_az_rad: float,
                       beamwidth_el_rad: float) -> Direction:
    """Angles of one target.

    Parameters
    ----------
    signals : (M, K, B) slow-time samples of the target's bins (clutter suppressed).
    rx_positions_m : (M, 2) channel positions (horizontal, vertical) in the antenna plane.
    snr_db : per-chirp SNR of the target (the detection's), for the standard deviations.
    beamwidth_az_rad, beamwidth_el_rad : full -3 dB beamwidths (used when the layout
        cannot measure an angle).
    """
    M, K, B = signals.shape
    ref = signals[0].reshape(-1)
    corr = np.array([np.vdot(ref, signals[m].reshape(-1)) for m in range(M)])  # sum x_m conj(x_0)
    phase = np.angle(corr)
    phase[0] = 0.0
    base = rx_positions_m - rx_positions_m[0]  # (M, 2)
    A = base[1:]
    rho = 10 ** (snr_db / 10)
    n_samp = K * B
    sigma_phi = np.sqrt((1 + 2 * rho) / (2 * n_samp * rho**2))
    sigma_phi = float(np.hypot(sigma_phi, mixing_phase_std_rad(signals, corr, rho)))
    k = 2 * np.pi / wavelength_m
    u2 = np.zeros(2)
    std_u = np.array([beamwidth_az_rad, beamwidth_el_rad]) / np.sqrt(12)  # uniform over the beam
    if M > 1 and np.linalg.matrix_rank(A, tol=1e-6) >= 1:
        sol, *_ = np.linalg.lstsq(A, phase[1:] / k, rcond=None)
        rank = np.linalg.matrix_rank(A, tol=1e-6)
        cov = np.linalg.pinv(A.T @ A) * (sigma_phi / k) ** 2
        if rank == 2:
            u2 = sol
            std_u = np.sqrt(np.diag(cov))
        else:  # one baseline direction: measure along it only
            d = A[np.argmax(np.linalg.norm(A, axis=1))]
            d = d / np.linalg.norm(d)
            u2 = d * (sol @ d)
            measured = np.sqrt(d @ cov @ d)
            std_u = np.abs(d) * measured + (1 - np.abs(d)) * std_u
    ux, uz = np.clip(u2, -0.999, 0.999)
    el_b = float(np.arcsin(uz))
    az_b = float(np.arcsin(np.clip(ux / max(np.cos(el_b), 1e-6), -1, 1)))
    az_s, el_s = geometry.boresight_to_site(az_b, el_b)
    sd_el = max(float(std_u[1] / max(np.cos(el_b), 1e-3)), ANGLE_FLOOR_RAD)
    sd_h = max(float(std_u[0] / max(np.cos(az_b) * np.cos(el_b), 1e-3)), ANGLE_FLOOR_RAD)
    sd_az = sd_h / max(np.cos(float(el_s)), 1e-3)
    return Direction(float(az_s), float(el_s), float(min(sd_az, np.pi)), float(min(sd_el, np.pi / 2)), az_b,
                     el_b, phase)
