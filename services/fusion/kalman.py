"""Constant-velocity Kalman filter in the site ENU frame; stateless functions.

State ``x = (e, n, u, ve, vn, vu)`` in metres and metres per second; covariance ``P``
(6, 6). Process noise is continuous white acceleration with spectral density
``q_m2ps3`` (m^2 / s^3) on each axis. Measurement kinds:

* a 3D point (triangulated or radar), ``H = [I 0]``;
* a bearing-only ray (one camera, no range): the unit vector from the ray origin to the
  track, expressed in an orthonormal basis ``B`` (3, 2) perpendicular to the measured ray,
  observed as zero with angular noise (an extended-Kalman step, :func:`ray_measurement`).

Every function takes state and returns new state; nothing is kept here.
"""

from __future__ import annotations

import numpy as np

__all__ = ["H_POS", "innovation", "mahalanobis2_3d", "perpendicular_basis", "predict", "ray_measurement", "update",
           "update_position"]

H_POS = np.hstack([np.eye(3), np.zeros((3, 3))])


def predict(x: np.ndarray, P: np.ndarray, dt_s: float, q_m2ps3: float) -> tuple[np.ndarray, np.ndarray]:
    """Propagate (x (6,), P (6, 6)) by ``dt_s`` seconds (negative dt is treated as 0)."""
    dt = max(float(dt_s), 0.0)
    if dt == 0.0:
        return x.copy(), P.copy()
    F = np.eye(6)
    F[0:3, 3:6] = dt * np.eye(3)
    q = q_m2ps3
    Q = np.zeros((6, 6))
    Q[0:3, 0:3] = q * dt**3 / 3 * np.eye(3)
    Q[0:3, 3:6] = Q[3:6, 0:3] = q * dt**2 / 2 * np.eye(3)
    Q[3:6, 3:6] = q * dt * np.eye(3)
    return F @ x, F @ P @ F.T + Q


def innovation(x, P, z, H, R) -> tuple[np.ndarray, np.ndarray, float]:
    """Residual y, its covariance S and the squared Mahalanobis distance y^T S^-1 y."""
    y = z - H @ x
    S = H @ P @ H.T + R
    d2 = float(y @ np.linalg.solve(S, y))
    return y, S, d2


def update(x, P, z, H, R) -> tuple[np.ndarray, np.ndarray]:
    """Kalman update with measurement ``z = H x + noise(R)``; Joseph form for stability."""
    y, S, _ = innovation(x, P, z, H, R)
    K = np.linalg.solve(S, H @ P).T
    x_new = x + K @ y
    I_KH = np.eye(len(x)) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


def update_position(x, P, z, R) -> tuple[np.ndarray, np.ndarray]:
    """:func:`update` for a 3D position measurement (``H = H_POS``), without the products
    with ``H``: ``S = P_pp + R``, ``K = P[:, :3] S^-1``, Joseph form as there."""
    S = P[:3, :3] + R
    K = np.linalg.solve(S, P[:3, :]).T
    x_new = x + K @ (z - x[:3])
    I_KH = np.eye(6)
    I_KH[:, :3] -= K
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    return x_new, 0.5 * (P_new + P_new.T)


def mahalanobis2_3d(r, S) -> np.ndarray:
    """Squared Mahalanobis distances ``r^T S^-1 r`` for stacks of 3-vectors.

    Parameters
    ----------
    r : (..., 3) residuals; S : (..., 3, 3) symmetric positive-definite covariances (only
        the upper triangle is read), broadcast against ``r``.

    Returns
    -------
    (...,) distances, by the adjugate of S; NaN or inf where S is singular.
    """
    r, S = np.asarray(r, float), np.asarray(S, float)
    a, b, c = S[..., 0, 0], S[..., 0, 1], S[..., 0, 2]
    d, e, f = S[..., 1, 1], S[..., 1, 2], S[..., 2, 2]
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return (A * x * x + D * y * y + F * z * z + 2 * (B * x * y + C * x * z + E * y * z)) / (a * A + b * B + c * C)


def perpendicular_basis(dir_enu) -> np.ndarray:
    """(3, 2) orthonormal columns perpendicular to the unit vector ``dir_enu``."""
    d = np.asarray(dir_enu, float)
    d = d / np.linalg.norm(d)
    a = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(d, a)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    return np.column_stack([e1, e2])


def ray_measurement(x, origin_enu_m, dir_enu, sigma_rad: float,
                    min_range_m: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bearing-only measurement of a ray, linearised at ``x`` (an EKF step).

    The measurement is the direction from the ray origin to the track expressed in the
    basis ``B`` perpendicular to the measured ray: ``h(p) = B^T (p - o) / |p - o|``,
    observed as 0 with noise ``sigma_rad^2`` per axis (small angles). Its Jacobian
    ``B^T (I - u u^T) / r`` is blind to motion along the line of sight, so a track with no
    range keeps its range prior instead of being pulled towards the camera.

    Returns (z, H, R) shaped for :func:`update`: ``z`` (2,) is chosen so that
    ``z - H x = -h(x)``, the linearised residual.
    """
    o = np.asarray(origin_enu_m, float)
    B = perpendicular_basis(dir_enu)
    rel = x[:3] - o
    r = max(float(np.linalg.norm(rel)), min_range_m)
    u = rel / r
    Hp = B.T @ (np.eye(3) - np.outer(u, u)) / r
    H = np.zeros((2, 6))
    H[:, 0:3] = Hp
    h = B.T @ u
    R = sigma_rad**2 * np.eye(2)
    return H @ x - h, H, R
