"""Pinhole camera in the site frame: ENU points <-> pixels, pixels -> rays.

The paper's eq. 5 corrected: with an l1 x l2 image and half fields of view alpha, beta,
fx = (l1 / 2) / tan(alpha) and fy = (l2 / 2) / tan(beta), so a pixel (m1, n1) deflects
from the optical axis by alpha1 = atan((m1 - l1/2) tan(alpha) / (l1/2)) horizontally and
beta1 = atan((l2/2 - n1) tan(beta) / (l2/2)) vertically. The ray direction in the OpenCV
camera frame is (tan alpha1, -tan beta1, 1), normalised, and the paper's eq. 6 becomes a
rotation of that vector into ENU.

:meth:`PinholeCamera.project` (the paper's radar -> image projection, section 3.1.3) and
:meth:`PinholeCamera.pixel_to_ray` are exact inverses without distortion; with
distortion, OpenCV's ``projectPoints`` / ``undistortPoints`` do the lens model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from common.rotations import R_enu_from_cv_camera

__all__ = ["PinholeCamera", "K_from_fov"]


def K_from_fov(width_px: int, height_px: int, hfov_rad: float, vfov_rad: float) -> np.ndarray:
    """Intrinsic matrix (3, 3) from full fields of view; principal point at the image centre."""
    fx = (width_px / 2.0) / np.tan(hfov_rad / 2.0)
    fy = (height_px / 2.0) / np.tan(vfov_rad / 2.0)
    return np.array([[fx, 0.0, width_px / 2.0], [0.0, fy, height_px / 2.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated camera.

    Attributes
    ----------
    K : (3, 3) ndarray, intrinsics in pixels.
    R_enu_from_cam : (3, 3) ndarray, rotation of the OpenCV camera frame into ENU.
    position_enu_m : (3,) ndarray, optical centre in the site ENU frame, metres.
    image_size_px : (width, height).
    distortion : (k,) ndarray or None, OpenCV distortion coefficients.
    """

    K: np.ndarray
    R_enu_from_cam: np.ndarray
    position_enu_m: np.ndarray
    image_size_px: tuple[int, int]
    distortion: np.ndarray | None = None
    _K_inv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, float))
        object.__setattr__(self, "R_enu_from_cam", np.asarray(self.R_enu_from_cam, float))
        object.__setattr__(self, "position_enu_m", np.asarray(self.position_enu_m, float).reshape(3))
        if self.distortion is not None:
            d = np.asarray(self.distortion, float).ravel()
            object.__setattr__(self, "distortion", d if np.any(d) else None)
        object.__setattr__(self, "_K_inv", np.linalg.inv(self.K))

    @classmethod
    def from_pose(cls, K, position_enu_m, yaw_rad, pitch_rad, roll_rad, image_size_px, distortion=None):
        return cls(K, R_enu_from_cv_camera(yaw_rad, pitch_rad, roll_rad), position_enu_m,
                   (int(image_size_px[0]), int(image_size_px[1])), distortion)

    # -- frames ------------------------------------------------------------------
    @property
    def focal_px(self) -> float:
        """Mean focal length, pixels (converts pixel noise to angle: sigma_rad = sigma_px / f)."""
        return float(0.5 * (self.K[0, 0] + self.K[1, 1]))

    @property
    def optical_axis_enu(self) -> np.ndarray:
        """Unit boresight in ENU (the paper's (sin t cos p, sin t sin p, cos t))."""
        return self.R_enu_from_cam[:, 2].copy()

    def enu_to_cam(self, p_enu_m) -> np.ndarray:
        """(N, 3) ENU metres -> (N, 3) OpenCV camera frame metres."""
        p = np.atleast_2d(np.asarray(p_enu_m, float))
        return (p - self.position_enu_m) @ self.R_enu_from_cam

    # -- forward model -----------------------------------------------------------
    def project(self, p_enu_m) -> tuple[np.ndarray, np.ndarray]:
        """Project ENU points into the image.

        Parameters
        ----------
        p_enu_m : (N, 3) array_like, points in the site ENU frame, metres.

        Returns
        -------
        uv_px : (N, 2) ndarray, pixel coordinates (u right, v down; NaN behind the camera).
        in_front : (N,) bool ndarray, True where the point lies in front of the camera.
        """
        p_cam = self.enu_to_cam(p_enu_m)
        z = p_cam[:, 2]
        in_front = z > 1e-9
        uv = np.full((len(p_cam), 2), np.nan)
        if not np.any(in_front):
            return uv, in_front
        pc = p_cam[in_front]
        if self.distortion is None:
            xy = pc[:, :2] / pc[:, 2:3]
            uv[in_front] = xy @ self.K[:2, :2].T + self.K[:2, 2]
        else:
            pts, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.distortion)
            uv[in_front] = pts.reshape(-1, 2)
        return uv, in_front

    def in_view(self, p_enu_m, margin_px: float = 0.0) -> np.ndarray:
        """(N,) bool: the point projects inside the image (shrunk by ``margin_px``)."""
        uv, front = self.project(p_enu_m)
        w, h = self.image_size_px
        with np.errstate(invalid="ignore"):
            inside = (uv[:, 0] >= margin_px) & (uv[:, 0] < w - margin_px) & (uv[:, 1] >= margin_px) & (
                uv[:, 1] < h - margin_px)
        return front & inside

    def projection_jacobian(self, p_enu_m) -> np.ndarray:
        """d(u, v) / d(e, n, u) at one ENU point, shape (2, 3), pixels per metre."""
        p = np.asarray(p_enu_m, float).reshape(3)
        if self.distortion is not None:
            eps = 1e-4 * max(1.0, float(np.linalg.norm(p - self.position_enu_m)))
            J = np.empty((2, 3))
            for k in range(3):
                d = np.zeros(3)
                d[k] = eps
                up, _ = self.project(p + d)
                um, _ = self.project(p - d)
                J[:, k] = (up[0] - um[0]) / (2 * eps)
            return J
        x, y, z = self.enu_to_cam(p)[0]
        fx, fy, s = self.K[0, 0], self.K[1, 1], self.K[0, 1]
        J_cam = np.array([[fx / z, s / z, -(fx * x + s * y) / z**2], [0.0, fy / z, -fy * y / z**2]])
        return J_cam @ self.R_enu_from_cam.T

    # -- inverse model -----------------------------------------------------------
    def pixel_to_ray(self, uv_px) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels to rays in ENU.

        Parameters
        ----------
        uv_px : (N, 2) array_like, pixel coordinates.

        Returns
        -------
        origin_enu_m : (3,) ndarray, the optical centre (shared by every ray).
        dir_enu : (N, 3) ndarray, unit ray directions in ENU.
        """
        uv = np.atleast_2d(np.asarray(uv_px, float))
        if self.distortion is None:
            xy = (uv - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T
        else:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
            xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.distortion, criteria=crit).reshape(-1, 2)
        d_cam = np.column_stack([xy, np.ones(len(xy))])
        d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
        return self.position_enu_m.copy(), d_cam @ self.R_enu_from_cam.T

    def deflection_angles(self, uv_px) -> np.ndarray:
        """The paper's (alpha1, beta1) for pixels: atan of the normalised image coordinates.

        Returns (N, 2) radians: alpha1 positive to the right, beta1 positive up.
        """
        uv = np.atleast_2d(np.asarray(uv_px, float))
        x = (uv[:, 0] - self.K[0, 2]) / self.K[0, 0]
        y = (self.K[1, 2] - uv[:, 1]) / self.K[1, 1]
        return np.column_stack([np.arctan(x), np.arctan(y)])
