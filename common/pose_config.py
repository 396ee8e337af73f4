"""The site file's shared field types and a sensor's mounting pose (degrees at the edge only).

:class:`Pose` is the base of every sensor entry (cameras, FMCW radars, plot radars); the
``*_rad`` properties are what consumers read. Re-exported by :mod:`common.config`.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field

from common.config_checks import StrictBase

__all__ = ["Ident", "Pose", "Vec2", "Vec3"]

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
Ident = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")]


class Pose(StrictBase):
    offset_m: Vec3 = Field([0.0, 0.0, 0.0], description="offset from the rooftop point, ENU metres")
    yaw_deg: float = Field(0.0, ge=-360, le=360, description="boresight heading, clockwise from north, degrees")
    pitch_deg: float = Field(0.0, ge=-90, le=90, description="boresight elevation above horizontal, degrees")
    roll_deg: float = Field(0.0, ge=-180, le=180, description="roll about the boresight, degrees (right side down +)")

    @property
    def yaw_rad(self) -> float:
        return math.radians(self.yaw_deg)

    @property
    def pitch_rad(self) -> float:
        return math.radians(self.pitch_deg)

    @property
    def roll_rad(self) -> float:
        return math.radians(self.roll_deg)
