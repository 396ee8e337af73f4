"""Radar measurement model: ENU point <-> (range, azimuth, elevation), with covariance.

One model serves the simulator (truth -> what the radar measures) and the estimators
(radar detection -> ENU point with covariance). Angles come in two frames:

* *site angles*: azimuth clockwise from north and elevation above the horizontal at the
  radar's position (what a radar detection message carries);
* *boresight angles*: the same convention in the radar's boresight frame
  (:mod:`common.rotations`), which is what the receive array measures.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.geodesy import aer2enu, aer2enu_jacobian, enu2aer
from common.rotations import R_enu_from_boresight

__all__ = ["RadarGeometry", "direction_cosines"]


def direction_cosines(az_rad, el_rad) -> np.ndarray:
    """Unit vector(s) (..., 3) for azimuth clockwise from the y axis and elevation above x-y."""
    az, el = np.asarray(az_rad, float), np.asarray(el_rad, float)
    return np.stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)], axis=-1)


@dataclass(frozen=True)
class RadarGeometry:
    """Where a radar sits and where it points.

    Attributes
    ----------
    position_enu_m : (3,) antenna phase centre, site ENU metres.
    R_enu_from_bore : (3, 3) rotation of the boresight frame (right, forward, up) into ENU.
    """

    position_enu_m: np.ndarray
    R_enu_from_bore: np.ndarray

    @classmethod
    def from_pose(cls, position_enu_m, yaw_rad: float, pitch_rad: float, roll_rad: float = 0.0) -> "RadarGeometry":
        return cls(np.asarray(position_enu_m, float).reshape(3), R_enu_from_boresight(yaw_rad, pitch_rad, roll_rad))

    # -- site angles -------------------------------------------------------------
    def enu_to_rae(self, p_enu_m) -> np.ndarray:
        """(N, 3) ENU points -> (N, 3) columns (range_m, az_rad, el_rad), site angles."""
        aer = enu2aer(np.atleast_2d(np.asarray(p_enu_m, float)) - self.position_enu_m)
        return np.column_stack([aer[:, 2], aer[:, 0], aer[:, 1]])

    def rae_to_enu(self, range_m, az_rad, el_rad) -> np.ndarray:
        """Site (range, az, el) -> ENU point(s), (..., 3) metres."""
        return aer2enu(az_rad, el_rad, range_m) + self.position_enu_m

    def covariance_enu(self, range_m, az_rad, el_rad, range_std_m, az_std_rad, el_std_rad) -> np.ndarray:
        """ENU covariance (3, 3) of a (range, az, el) measurement with independent errors."""
        J = aer2enu_jacobian(az_rad, el_rad, range_m)  # columns: az, el, range
        S = np.diag([az_std_rad**2, el_std_rad**2, range_std_m**2])
        return J @ S @ J.T

    # -- boresight angles ----------------------------------------------------------
    def enu_to_boresight(self, p_enu_m) -> np.ndarray:
        """(N, 3) ENU points -> (N, 3) (range_m, az_bore_rad, el_bore_rad)."""
        p_b = (np.atleast_2d(np.asarray(p_enu_m, float)) - self.position_enu_m) @ self.R_enu_from_bore
        aer = enu2aer(p_b)
        az = np.where(aer[:, 0] > np.pi, aer[:, 0] - 2 * np.pi, aer[:, 0])  # (-pi, pi], 0 on boresight
        return np.column_stack([aer[:, 2], az, aer[:, 1]])

    def boresight_to_site(self, az_bore_rad, el_bore_rad) -> tuple[np.ndarray, np.ndarray]:
        """Boresight-frame angles -> site (az_rad, el_rad)."""
        u_enu = direction_cosines(az_bore_rad, el_bore_rad) @ self.R_enu_from_bore.T
        # unit vectors: pymap3d's enu2aer zeroes components under 1 mm, so use the angles directly
        az = np.mod(np.arctan2(u_enu[..., 0], u_enu[..., 1]), 2 * np.pi)
        el = np.arcsin(np.clip(u_enu[..., 2], -1.0, 1.0))
        return az, el

    def radial_velocity_mps(self, p_enu_m, v_enu_mps) -> np.ndarray:
        """Range rate (positive receding), (N,) metres per second."""
        p = np.atleast_2d(np.asarray(p_enu_m, float)) - self.position_enu_m
        v = np.atleast_2d(np.asarray(v_enu_mps, float))
        return np.einsum("ni,ni->n", p, v) / np.linalg.norm(p, axis=1)
