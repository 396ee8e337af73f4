"""Pinhole camera in the site frame: ENU points <-> pixels, pixels -> rays.

The paper's eq. 5 corrected: with an l1 x l2 image and half fields of view alpha, beta,
fx = (l1 / 2) / tan(alpha) and fy = (l2 / 2) / tan(beta), so a pixel (m1, n1) deflects
from the optical axis by alpha1 = atan((m1 - l1/2) tan(alpha) / (l1/2)) horizontally and
beta1 = atan((l2/2 - n1) tan(beta) / (l2/2)) vertically. The ray direction in the OpenCV
camera frame is (tan alpha1, -tan beta1, 1), normalised, and the paper's eq. 6 becomes a
rotation of that vector into ENU.

:meth:`PinholeCamera.project` (the paper's radar -> image projection, section 3.1.3) and
:meth:`PinholeCamera.pixel_to_ray` are exact inverses without distortion; with
distortion, OpenCV's ``projectPoints`` / ``undistortPoints`` do the lens model on
normalised coordinates and ``K`` (skew included, which OpenCV would drop) is applied
here, so both paths agree.

Pixel conventions (the wire contract, ``common/README.md``, says the same):

* **Camera-model pixels** (``uv_px``, ``K``, :meth:`PinholeCamera.project`,
  :meth:`PinholeCamera.pixel_to_ray`, ``center_uv_px`` on the wire): OpenCV's convention,
  the centre of pixel column i is u = i, so the pixel covers [i - 0.5, i + 0.5). This is
  what ``cv2.calibrateCamera`` estimates K in and what ``projectPoints`` /
  ``undistortPoints`` and OpenCV's drawing (the renderer) use.
* **Box edges** (``bbox_px``: a detector's output, a rendered or real label, the wire's
  box): continuous edge coordinates, pixel column i covers [i, i + 1], so a box around
  columns i0..i1 is [i0, i1 + 1]. This is how YOLO and COCO labels, the real labelled
  videos and therefore the trained detector write boxes.

The two differ by half a pixel. :func:`bbox_center_uv_px` is the one place a box becomes
a camera-model pixel (the camera agent publishes its result as ``center_uv_px``, the point
fusion turns into a ray); :func:`resize_uv_px` maps camera-model pixels between image
sizes (edge coordinates scale linearly, camera-model pixels do not).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from common.rotations import R_enu_from_cv_camera

__all__ = [
    "DISTORTION_LENGTHS", "EDGE_TO_UV_PX", "K_from_fov", "PinholeCamera", "bbox_center_uv_px", "resize_uv_px",
]

DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # what OpenCV's lens model accepts
EDGE_TO_UV_PX = -0.5  # camera-model u = edge coordinate - 0.5 (see the module docstring)


def bbox_center_uv_px(bbox_px) -> np.ndarray:
    """Camera-model pixel of the centre of edge-style boxes.

    Parameters
    ----------
    bbox_px : (N, 4) or (4,) array_like, boxes (x1, y1, x2, y2) in edge coordinates
        (pixel column i covers [i, i + 1]), pixels.

    Returns
    -------
    uv_px : (N, 2) or (2,) ndarray, the box centres in camera-model pixels (pixel centres at
        integers), ready for :meth:`PinholeCamera.pixel_to_ray`.
    """
    b = np.asarray(bbox_px, float)
    return 0.5 * (b[..., :2] + b[..., 2:4]) + EDGE_TO_UV_PX


def resize_uv_px(uv_px, scale) -> np.ndarray:
    """Camera-model pixels of an image mapped into the same image resized by ``scale``.

    Parameters
    ----------
    uv_px : (N, 2) array_like, camera-model pixels in the source image.
    scale : scalar, (2,) or (N, 2) array_like, new size / source size along (u, v).

    Returns
    -------
    (N, 2) ndarray, ``(uv_px + 0.5) * scale - 0.5``: the image edges (-0.5 and w - 0.5)
    map onto the new edges, as edge coordinates ``x * scale`` do.
    """
    return (np.asarray(uv_px, float) - EDGE_TO_UV_PX) * np.asarray(scale, float) + EDGE_TO_UV_PX


def K_from_fov(width_px: int, height_px: int, hfov_rad: float, vfov_rad: float) -> np.ndarray:
    """Intrinsic matrix (3, 3) from full fields of view.

    The principal point is (w / 2, h / 2): the image centre in edge coordinates, half a pixel
    right of and below the centre of the pixel grid ((w - 1) / 2, (h - 1) / 2) in camera-model
    pixels. The simulated sites and rendered datasets are built with it, so it stays; a real
    camera's principal point comes from its calibration (give ``K``).
    """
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
    distortion : (k,) ndarray or None, OpenCV distortion coefficients (k = 4, 5, 8, 12 or 14),
        applied to normalised coordinates before ``K``.

    Pixels are camera-model pixels (centre of pixel column i at u = i; see the module
    docstring); boxes are converted with :func:`bbox_center_uv_px`.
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
            if len(d) not in DISTORTION_LENGTHS:
                raise ValueError(f"distortion needs {DISTORTION_LENGTHS} coefficients (OpenCV), got {len(d)}")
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
        uv_px : (N, 2) ndarray, camera-model pixel coordinates (u right, v down, pixel centres at
            integers; NaN behind the camera).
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
        else:  # OpenCV distorts normalised coordinates (identity camera matrix); K, skew included, here
            pts, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.eye(3), self.distortion)
            xy = pts.reshape(-1, 2)
        uv[in_front] = xy @ self.K[:2, :2].T + self.K[:2, 2]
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
        uv_px : (N, 2) array_like, camera-model pixel coordinates (a box centre goes through
            :func:`bbox_center_uv_px` first).

        Returns
        -------
        origin_enu_m : (3,) ndarray, the optical centre (shared by every ray).
        dir_enu : (N, 3) ndarray, unit ray directions in ENU.
        """
        uv = np.atleast_2d(np.asarray(uv_px, float))
        xy = (uv - self.K[:2, 2]) @ np.linalg.inv(self.K[:2, :2]).T  # distorted normalised coordinates
        if self.distortion is not None:  # undistort with an identity camera matrix: K (and its skew) is done
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
            xy = cv2.undistortPoints(xy.reshape(-1, 1, 2), np.eye(3), self.distortion, criteria=crit).reshape(-1, 2)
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
