"""Scene conditions shared by the simulators: light level and weather.

An :class:`Environment` is what the camera renderer needs to set exposure, sensor noise
and atmospheric contrast, and what a scenario names as its conditions. Light is the
illuminance on the scene in lux; weather sets the meteorological visibility (the range at
which contrast falls to 2 %, Koschmieder) and, for rain, streaks across the image.

Named presets (:data:`PRESETS`): ``day`` (10 000 lux, overcast daylight), ``dusk``
(50 lux, civil twilight) and ``night`` (1 lux, deep twilight / urban night sky).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PRESETS", "VISIBILITY_M", "WEATHERS", "Environment", "environment"]

WEATHERS = ("clear", "haze", "rain")

#: Meteorological visibility per weather, metres (contrast transmission exp(-3.912 R / V)).
VISIBILITY_M = {"clear": 20_000.0, "haze": 1_500.0, "rain": 3_000.0}

#: Named light levels, lux.
PRESETS = {"day": 10_000.0, "dusk": 50.0, "night": 1.0}


@dataclass(frozen=True)
class Environment:
    """Light and weather for one scene.

    Attributes
    ----------
    light_lux : illuminance on the scene, lux (> 0).
    weather : "clear", "haze" or "rain".
    """

    light_lux: float
    weather: str = "clear"

    def __post_init__(self) -> None:
        if not np.isfinite(self.light_lux) or self.light_lux <= 0:
            raise ValueError(f"light_lux must be > 0, got {self.light_lux!r}")
        if self.weather not in WEATHERS:
            raise ValueError(f"weather must be one of {WEATHERS}, got {self.weather!r}")

    @classmethod
    def preset(cls, name: str, weather: str = "clear") -> Environment:
        """Environment from a named light level (day, dusk, night)."""
        if name not in PRESETS:
            raise ValueError(f"unknown light preset {name!r}; choose from {tuple(PRESETS)}")
        return cls(PRESETS[name], weather)

    @property
    def visibility_m(self) -> float:
        """Meteorological visibility, metres."""
        return VISIBILITY_M[self.weather]

    def transmission(self, range_m) -> np.ndarray:
        """Atmospheric contrast transmission over ``range_m`` metres (Koschmieder), in [0, 1]."""
        return np.exp(-3.912 * np.asarray(range_m, float) / self.visibility_m)

    @property
    def light_name(self) -> str:
        """Nearest named light level on a log scale (for reporting by light)."""
        return min(PRESETS, key=lambda k: abs(np.log10(PRESETS[k]) - np.log10(self.light_lux)))


def environment(light: float | str, weather: str = "clear") -> Environment:
    """Environment from lux or a preset name."""
    if isinstance(light, str):
        return Environment.preset(light, weather)
    return Environment(float(light), weather)
