"""Sensor attitude: yaw (clockwise from north), pitch (up), roll -> rotation matrices.

Two body frames share one attitude:

* the *boresight frame* (x right, y forward along the boresight, z up), in which radar
  angles are measured with the same azimuth/elevation convention as ENU;
* the *OpenCV camera frame* (x right, y down, z forward).

``R_enu_from_body @ p_body = p_enu``. Pure numpy.
"""

from __future__ import annotations

import numpy as np

__all__ = ["R_enu_from_boresight", "R_enu_from_cv_camera"]


def R_enu_from_boresight(yaw_rad: float, pitch_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """Columns are the boresight frame's right, forward, up axes written in ENU, shape (3, 3)."""
    sy, cy = np.sin(yaw_rad), np.cos(yaw_rad)
    sp, cp = np.sin(pitch_rad), np.cos(pitch_rad)
    forward = np.array([sy * cp, cy * cp, sp])
    right0 = np.array([cy, -sy, 0.0])
    up0 = np.cross(right0, forward)
    sr, cr = np.sin(roll_rad), np.cos(roll_rad)
    # positive roll lowers the right side: rotate (right, up) about forward
    right = cr * right0 - sr * up0
    up = sr * right0 + cr * up0
    return np.column_stack([right, forward, up])


def R_enu_from_cv_camera(yaw_rad: float, pitch_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """Columns are the OpenCV camera x (right), y (down), z (forward) axes in ENU, shape (3, 3)."""
    b = R_enu_from_boresight(yaw_rad, pitch_rad, roll_rad)
    right, forward, up = b[:, 0], b[:, 1], b[:, 2]
    return np.column_stack([right, -up, forward])
