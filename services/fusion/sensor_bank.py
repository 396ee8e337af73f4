"""The site's sensors stacked into arrays, so that one numpy call serves many of them.

A fusion window asks the same questions of every sensor: where does each track project in
each camera (and how fast does that pixel move with the track's position), which sensors
should see each track. Asked sensor by sensor, that is dozens of small numpy calls per
window. :class:`SensorBank` stacks the poses and intrinsics of the shared models in
:class:`~services.fusion.observations.SensorSuite` (the same
:class:`~common.camera_model.PinholeCamera` and :class:`~common.radar_model.RadarGeometry`
the simulators render with) and evaluates the same pinhole and boresight formulas for F
(sensor, point set) pairs in one go. A camera with lens distortion is handed to its own
model (OpenCV's lens model), row by row, so every answer equals the per-sensor model's.
Pure numpy; no I/O.
"""

from __future__ import annotations

import numpy as np

from common.geodesy import enu2aer
from services.fusion.observations import SensorSuite

__all__ = ["SensorBank", "near_image"]


def near_image(uv_px, image_size_px) -> np.ndarray:
    """Whether projected points (..., 2) lie within one image size of the image centre (half an
    image beyond each edge); ``image_size_px`` (..., 2) width, height, broadcast. NaN: False.

    A pixel gate is only meaningful there: a point near 90 degrees off the optical axis
    projects hundreds of image widths out with a Jacobian as large, so its pixel Mahalanobis
    distance to any detection is small (a track north of a camera facing east took that
    camera's detection at the image edge, 127 degrees from the track's bearing)."""
    wh = np.asarray(image_size_px, float)
    with np.errstate(invalid="ignore"):
        return (np.abs(np.asarray(uv_px, float) - 0.5 * wh) <= wh).all(axis=-1)


class SensorBank:
    """Stacked camera and radar models of one site.

    Attributes
    ----------
    camera_ids, radar_ids : sensor ids in stacking order; ``camera_index`` /
        ``radar_index`` map an id to its row.
    R_enu_from_cam : (C, 3, 3) rotations of the OpenCV camera frames into ENU.
    cam_position_enu_m : (C, 3) optical centres, site ENU metres.
    K2_px : (C, 2, 2) upper-left blocks of the intrinsics; principal_px : (C, 2).
    image_size_px : (C, 2) width, height; distorted : (C,) bool, lens distortion present.
    R_enu_from_bore : (S, 3, 3), radar_position_enu_m : (S, 3) radar poses.
    max_range_m, half_beam_az_rad, half_beam_el_rad : (S,) radar coverage.
    """

    def __init__(self, suite: SensorSuite):
        cams = suite.cameras
        self.camera_ids = list(cams)
        self.camera_index = {c: i for i, c in enumerate(self.camera_ids)}
        self._cameras = [cams[c] for c in self.camera_ids]
        self.R_enu_from_cam = np.array([c.R_enu_from_cam for c in self._cameras], float).reshape(-1, 3, 3)
        self.cam_position_enu_m = np.array([c.position_enu_m for c in self._cameras], float).reshape(-1, 3)
        self.K2_px = np.array([c.K[:2, :2] for c in self._cameras], float).reshape(-1, 2, 2)
        self.principal_px = np.array([c.K[:2, 2] for c in self._cameras], float).reshape(-1, 2)
        self.image_size_px = np.array([c.image_size_px for c in self._cameras], float).reshape(-1, 2)
        self.distorted = np.array([c.distortion is not None for c in self._cameras], bool)
        self.radar_ids = list(suite.radars)
        self.radar_index = {r: i for i, r in enumerate(self.radar_ids)}
        self.R_enu_from_bore = np.array([suite.radars[r].R_enu_from_bore for r in self.radar_ids],
                                        float).reshape(-1, 3, 3)
        self.radar_position_enu_m = np.array([suite.radars[r].position_enu_m for r in self.radar_ids],
                                             float).reshape(-1, 3)
        self.max_range_m = np.array([suite.radar_max_range_m[r] for r in self.radar_ids], float)
        self.half_beam_az_rad = np.radians([suite.radar_cfg[r].coverage_az_deg for r in self.radar_ids]) / 2
        self.half_beam_el_rad = np.radians([suite.radar_cfg[r].coverage_el_deg for r in self.radar_ids]) / 2

    # -- cameras -----------------------------------------------------------------------
    def _to_cam(self, cam_rows: np.ndarray, p_enu_m: np.ndarray) -> np.ndarray:
        """(F, N, 3) ENU points -> the OpenCV frames of cameras ``cam_rows`` (F,), metres."""
        return (p_enu_m - self.cam_position_enu_m[cam_rows][:, None]) @ self.R_enu_from_cam[cam_rows]

    def project(self, cam_rows, p_enu_m) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`PinholeCamera.project` for F cameras at once.

        Parameters
        ----------
        cam_rows : (F,) int, camera rows (``camera_index``); repeats allowed.
        p_enu_m : (F, N, 3) points in the site ENU frame, metres; row f goes to camera
            ``cam_rows[f]``.

        Returns
        -------
        uv_px : (F, N, 2) pixels (NaN behind the camera); in_front : (F, N) bool.
        """
        rows = np.asarray(cam_rows, int)
        p = np.asarray(p_enu_m, float)
        p_cam = self._to_cam(rows, p)
        z = p_cam[..., 2]
        front = z > 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p_cam[..., :2] / z[..., None]
        uv = xy @ self.K2_px[rows].transpose(0, 2, 1) + self.principal_px[rows][:, None]
        uv = np.where(front[..., None], uv, np.nan)
        for f in np.flatnonzero(self.distorted[rows]):
            uv[f], front[f] = self._cameras[rows[f]].project(p[f])
        return uv, front

    def projection_jacobians(self, cam_rows, p_enu_m) -> np.ndarray:
        """d(u, v)/d(e, n, u) of :meth:`project`, (F, N, 2, 3) pixels per metre.

        The pinhole derivative ``K2 [[1/z, 0, -x/z^2], [0, 1/z, -y/z^2]] R_enu_from_cam^T``
        (what :meth:`PinholeCamera.projection_jacobian` computes for one point); a distorted
        camera's rows come from its own model. Behind a camera the values are meaningless:
        mask them with ``in_front``.
        """
        rows = np.asarray(cam_rows, int)
        p = np.asarray(p_enu_m, float)
        p_cam = self._to_cam(rows, p)
        x, y, z = p_cam[..., 0], p_cam[..., 1], p_cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / z
            D = np.zeros(p.shape[:2] + (2, 3))
            D[..., 0, 0] = D[..., 1, 1] = inv_z
            D[..., 0, 2] = -x * inv_z**2
            D[..., 1, 2] = -y * inv_z**2
            J = self.K2_px[rows][:, None] @ D @ self.R_enu_from_cam[rows].transpose(0, 2, 1)[:, None]
        for f in np.flatnonzero(self.distorted[rows]):
            cam = self._cameras[rows[f]]
            J[f] = [cam.projection_jacobian(pt) for pt in p[f]]
        return J

    def in_view(self, cam_rows, p_enu_m, margin_px: float = 0.0) -> np.ndarray:
        """:meth:`PinholeCamera.in_view` for F cameras at once, (F, N) bool."""
        rows = np.asarray(cam_rows, int)
        uv, front = self.project(rows, p_enu_m)
        wh = self.image_size_px[rows][:, None]
        with np.errstate(invalid="ignore"):
            inside = ((uv[..., 0] >= margin_px) & (uv[..., 0] < wh[..., 0] - margin_px)
                      & (uv[..., 1] >= margin_px) & (uv[..., 1] < wh[..., 1] - margin_px))
        return front & inside

    def near_image(self, cam_rows, uv_px) -> np.ndarray:
        """(F, N) bool: projections ``uv_px`` (F, N, 2) of cameras ``cam_rows`` within one image size of
        the image centre (:func:`near_image`)."""
        return near_image(uv_px, self.image_size_px[np.asarray(cam_rows, int)][:, None])

    # -- radars ------------------------------------------------------------------------
    def radar_covers(self, radar_rows, p_enu_m) -> np.ndarray:
        """(F, N) bool: points within range and beam of radars ``radar_rows`` (F,), as
        :meth:`SensorSuite.sees` decides for one radar; ``p_enu_m`` (F, N, 3) site ENU."""
        rows = np.asarray(radar_rows, int)
        p_b = (np.asarray(p_enu_m, float) - self.radar_position_enu_m[rows][:, None]) @ self.R_enu_from_bore[rows]
        aer = enu2aer(p_b)
        az = np.where(aer[..., 0] > np.pi, aer[..., 0] - 2 * np.pi, aer[..., 0])
        return ((aer[..., 2] <= self.max_range_m[rows][:, None])
                & (np.abs(az) <= self.half_beam_az_rad[rows][:, None])
                & (np.abs(aer[..., 1]) <= self.half_beam_el_rad[rows][:, None]))

    # -- both --------------------------------------------------------------------------
    def sees_matrix(self, sensor_ids, p_enu_m) -> np.ndarray:
        """:meth:`SensorSuite.sees_many` for many sensors: (len(sensor_ids), T) bool for
        (T, 3) ENU points; an id that is neither a camera nor a radar of the site sees nothing."""
        p = np.atleast_2d(np.asarray(p_enu_m, float))
        ids = list(sensor_ids)
        out = np.zeros((len(ids), len(p)), bool)
        if not len(p):
            return out
        cam = [(k, self.camera_index[s]) for k, s in enumerate(ids) if s in self.camera_index]
        rad = [(k, self.radar_index[s]) for k, s in enumerate(ids) if s in self.radar_index]
        for pairs, test in ((cam, self.in_view), (rad, self.radar_covers)):
            if pairs:
                k, rows = np.array(pairs).T
                out[k] = test(rows, np.broadcast_to(p, (len(rows),) + p.shape))
        return out
