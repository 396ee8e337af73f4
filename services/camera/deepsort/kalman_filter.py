"""Stateless constant-velocity Kalman filter on an image box (cx, cy, aspect, h).

State (8,): ``cx_px, cy_px, aspect, h_px`` and their rates ``vcx_pxps, vcy_pxps,
vaspect_ps, vh_pxps`` (per second). The filter keeps no state: every method takes a mean
and covariance and returns new ones (the track owns its state).

Noise follows nwojke/deep_sort in scaling with the box height (a box ``h`` pixels tall is
measured to about ``h / 20``), with floors in pixels because small UAVs are boxes a few
pixels tall whose centre error does not shrink below a pixel. Unlike the reference, time
is in seconds and the process noise is a white-acceleration model,
``Q = q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` per coordinate, so a frame that arrives late
(or after dropped frames) gets proportionally more uncertainty. The acceleration std is
a multiple of the box height because both scale as 1 / range: a UAV of vertical extent
``s`` metres manoeuvring at ``a`` m/s^2 accelerates in the image at ``h * a / s`` px/s^2
(5 m/s^2 on a 0.5 m drone: 10 h per s^2, the default); likewise the unknown initial
velocity, 15 h per second (7.5 m/s for that drone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CHI2INV95", "KalmanFilter", "KalmanParams"]

# 0.95 quantile of the chi-square distribution with N degrees of freedom (scipy.stats.chi2.ppf)
CHI2INV95 = {1: 3.8415, 2: 5.9915, 3: 7.8147, 4: 9.4877, 5: 11.070, 6: 12.592, 7: 14.067, 8: 15.507, 9: 16.919}


@dataclass(frozen=True)
class KalmanParams:
    """Noise model of the box filter (pixels, seconds).

    Attributes
    ----------
    meas_pos_frac : measurement std of cx, cy, h as a fraction of h.
    meas_floor_px : lower bound of that std, pixels.
    meas_aspect_std : measurement std of the aspect ratio.
    acc_frac_ps2 : process acceleration std of cx, cy, h as a fraction of h per s^2.
    acc_floor_pxps2 : lower bound of that std, pixels per s^2.
    acc_aspect_ps2 : process acceleration std of the aspect, per s^2.
    init_vel_frac_ps : initial velocity std as a fraction of h per second.
    init_vel_floor_pxps : lower bound of that std, pixels per second.
    """

    meas_pos_frac: float = 0.1  # the reference's 1/20 gates out real detections, whose height jitters ~20 %
    meas_floor_px: float = 1.0
    meas_aspect_std: float = 0.1
    acc_frac_ps2: float = 10.0
    acc_floor_pxps2: float = 30.0
    acc_aspect_ps2: float = 0.2
    init_vel_frac_ps: float = 15.0
    init_vel_floor_pxps: float = 60.0


class KalmanFilter:
    """Constant-velocity box filter; ``dt_s`` is given on every prediction."""

    ndim = 4

    def __init__(self, params: KalmanParams | None = None):
        self.p = params or KalmanParams()
        self._H = np.hstack([np.eye(4), np.zeros((4, 4))])

    def _meas_std(self, h_px: float) -> np.ndarray:
        s = max(self.p.meas_pos_frac * h_px, self.p.meas_floor_px)
        return np.array([s, s, self.p.meas_aspect_std, s])

    def initiate(self, xyah) -> tuple[np.ndarray, np.ndarray]:
        """Track from an unassociated measurement.

        Parameters
        ----------
        xyah : (4,) cx, cy, aspect, h in pixels.

        Returns
        -------
        mean : (8,) ndarray; covariance : (8, 8) ndarray (velocities unknown).
        """
        z = np.asarray(xyah, float)
        mean = np.r_[z, np.zeros(4)]
        h = z[3]
        pos = 2.0 * self._meas_std(h)
        v = max(self.p.init_vel_frac_ps * h, self.p.init_vel_floor_pxps)
        vel = np.array([v, v, 10.0 * self.p.acc_aspect_ps2, v])
        return mean, np.diag(np.r_[pos, vel] ** 2)

    def predict(self, mean: np.ndarray, covariance: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Propagate the state ``dt_s`` seconds ahead (``dt_s >= 0``)."""
        dt = max(float(dt_s), 0.0)
        F = np.eye(8)
        F[:4, 4:] = dt * np.eye(4)
        h = max(mean[3], 1e-3)
        a = max(self.p.acc_frac_ps2 * h, self.p.acc_floor_pxps2)
        q = np.array([a, a, self.p.acc_aspect_ps2, a]) ** 2
        Q = np.zeros((8, 8))
        idx = np.arange(4)
        Q[idx, idx] = q * dt**3 / 3.0
        Q[idx, idx + 4] = Q[idx + 4, idx] = q * dt**2 / 2.0
        Q[idx + 4, idx + 4] = q * dt
        return F @ mean, F @ covariance @ F.T + Q

    def project(self, mean: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State -> measurement space: (4,) mean and (4, 4) innovation covariance."""
        R = np.diag(self._meas_std(mean[3]) ** 2)
        return self._H @ mean, self._H @ covariance @ self._H.T + R

    def update(self, mean: np.ndarray, covariance: np.ndarray, xyah) -> tuple[np.ndarray, np.ndarray]:
        """Correct the state with one (4,) measurement (cx, cy, aspect, h)."""
        z_mean, S = self.project(mean, covariance)
        gain = np.linalg.solve(S, (covariance @ self._H.T).T).T  # S is 4x4 SPD; numpy is fastest here
        innovation = np.asarray(xyah, float) - z_mean
        new_mean = mean + gain @ innovation
        new_cov = covariance - gain @ S @ gain.T
        return new_mean, 0.5 * (new_cov + new_cov.T)

    def gating_distance(self, mean: np.ndarray, covariance: np.ndarray, measurements,
                        only_position: bool = False) -> np.ndarray:
        """Squared Mahalanobis distance of each measurement to the predicted box.

        Parameters
        ----------
        measurements : (N, 4) cx, cy, aspect, h rows.
        only_position : compare (cx, cy) only (gate at ``CHI2INV95[2]`` then).

        Returns
        -------
        (N,) ndarray; compare with ``CHI2INV95[4]`` (or ``[2]``).
        """
        z_mean, S = self.project(mean, covariance)
        m = np.atleast_2d(np.asarray(measurements, float))
        if only_position:
            z_mean, S, m = z_mean[:2], S[:2, :2], m[:, :2]
        d = m - z_mean
        y = np.linalg.solve(S, d.T)
        return np.einsum("ij,ji->i", d, y)
