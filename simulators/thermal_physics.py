"""Thermal-infrared physics shared by the thermal simulator: band radiance, atmosphere, scene temperatures.

Radiance is the 8-14 um (LWIR) band radiance of a black body, W m^-2 sr^-1, integrated from
Planck's law (:func:`band_radiance_w_m2sr`, a table built once, linear interpolation); its
inverse (:func:`brightness_temperature_k`) turns a radiance back into the temperature of
the black body that would give it. A surface of temperature ``T_K`` and emissivity ``eps``
seen through an atmosphere of transmission ``tau`` at air temperature ``T_air_K`` gives
``tau * (eps L(T) + (1 - eps) L_env) + (1 - tau) L(T_air)`` (path radiance).

:class:`ThermalConditions` is what the light and weather of a scene
(:class:`simulators.environment.Environment`) mean in the thermal band. Thermal imaging
does not depend on daylight; what does change between day and night is the scene's
temperatures: the air (``DAY_AIR_RISE_K`` warmer by day), sunlit surfaces (ground, roofs,
target shells heat by their solar absorptance by day and cool below the air by radiation to
the cold sky at night) and vegetation (transpiration keeps it near the air by day). The
sensor noise, the targets' motors, batteries, engines, exhaust and body heat do not change.
``daylight`` in [0, 1] comes from the illuminance on a log scale (1 lux: 0, 10 000 lux: 1).

Atmosphere (LWIR window): clear air attenuates little (water-vapour continuum,
``LWIR_EXTINCTION_PER_KM``); haze, whose small particles scatter visible light strongly,
scatters 10 um much less (the reason thermal sees through haze); rain attenuates both.
Clear-sky emissivity rises from its zenith value towards 1 at the horizon,
``eps(el) = 1 - (1 - eps_zenith) ** (m ** SKY_AIRMASS_POWER)`` with the air mass
``m = 1 / sin el`` (an air-mass law flattened to the measured LWIR sky profiles: about 45 K
colder than the air at the zenith, 40 K at 30 deg, 20 K at 10 deg), emitting at
``SKY_EMISSION_DROP_K`` below the ground air (the water vapour that emits is up where the air
is colder), so even the horizon sky is colder than the ground; haze and rain raise the zenith
emissivity; clouds are warmer than the clear sky around them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simulators.environment import Environment

__all__ = [
    "DAY_AIR_RISE_K",
    "LWIR_EXTINCTION_PER_KM",
    "NIGHT_AIR_K",
    "SKY_AIRMASS_POWER",
    "SKY_EMISSION_DROP_K",
    "SKY_ZENITH_EMISSIVITY",
    "ThermalConditions",
    "band_radiance_w_m2sr",
    "brightness_temperature_k",
    "d_radiance_d_t",
    "thermal_conditions",
]

BAND_UM = (8.0, 14.0)
NIGHT_AIR_K = 283.0  # air temperature at night, kelvin (10 C)
DAY_AIR_RISE_K = 6.0  # the air is this much warmer at full daylight
LWIR_EXTINCTION_PER_KM = {"clear": 0.08, "haze": 0.35, "rain": 0.9}  # 1/km, band-averaged
SKY_ZENITH_EMISSIVITY = {"clear": 0.4, "haze": 0.65, "rain": 0.92}  # 8-14 um window: clear zenith ~ -45 K
SKY_AIRMASS_POWER = 0.6
SKY_EMISSION_DROP_K = 8.0
CLOUD_HEIGHT_M = {"clear": 1500.0, "haze": 1200.0, "rain": 600.0}
CLOUD_COVER = {"clear": (0.0, 0.5), "haze": (0.3, 0.8), "rain": (0.85, 1.0)}  # drawn per background
LAPSE_K_PER_M = 6.5e-3  # standard atmosphere: colder with height

_T_TABLE_K = np.arange(100.0, 1500.0, 0.25)
_L_TABLE = None


def _table() -> np.ndarray:
    global _L_TABLE
    if _L_TABLE is None:
        lam_m = np.linspace(BAND_UM[0], BAND_UM[1], 241) * 1e-6
        c1, c2 = 1.191042e-16, 1.438777e-2  # 2 h c^2 (W m^2 sr^-1), h c / k (m K)
        spec = c1 / lam_m[None] ** 5 / np.expm1(c2 / (lam_m[None] * _T_TABLE_K[:, None]))
        _L_TABLE = np.trapezoid(spec, lam_m, axis=1)
    return _L_TABLE


def band_radiance_w_m2sr(t_k) -> np.ndarray:
    """8-14 um black-body radiance of temperature ``t_k`` (kelvin, any shape), W m^-2 sr^-1."""
    return np.interp(np.asarray(t_k, float), _T_TABLE_K, _table())


def brightness_temperature_k(l_w_m2sr) -> np.ndarray:
    """Inverse of :func:`band_radiance_w_m2sr`: the black-body temperature of a band radiance, kelvin."""
    return np.interp(np.asarray(l_w_m2sr, float), _table(), _T_TABLE_K)


def d_radiance_d_t(t_k: float) -> float:
    """dL/dT of the band radiance at ``t_k``, W m^-2 sr^-1 K^-1 (turns kelvin into radiance)."""
    return float(band_radiance_w_m2sr(t_k + 0.5) - band_radiance_w_m2sr(t_k - 0.5))


@dataclass(frozen=True)
class ThermalConditions:
    """What a scene's light and weather mean in the LWIR band.

    Attributes
    ----------
    weather : "clear", "haze" or "rain".
    daylight : 0 (night) .. 1 (full day): scales solar heating of surfaces.
    air_k : air temperature at the ground, kelvin.
    extinction_per_m : LWIR extinction coefficient, 1/m.
    sky_zenith_emissivity : effective emissivity of the clear sky overhead.
    """

    weather: str
    daylight: float
    air_k: float
    extinction_per_m: float
    sky_zenith_emissivity: float

    def transmission(self, range_m) -> np.ndarray:
        """LWIR transmission over ``range_m`` metres of air near the ground, in (0, 1]."""
        return np.exp(-self.extinction_per_m * np.asarray(range_m, float))

    def air_k_at(self, height_m) -> np.ndarray:
        """Air temperature at ``height_m`` metres above the site (lapse rate), kelvin."""
        return self.air_k - LAPSE_K_PER_M * np.maximum(np.asarray(height_m, float), 0.0)

    def sky_emissivity(self, el_rad) -> np.ndarray:
        """Effective clear-sky emissivity looking up at elevation ``el_rad`` (radians, > 0 above
        the horizon), relative to a black body at :attr:`sky_emission_k`."""
        s = np.maximum(np.sin(np.asarray(el_rad, float)), 0.02)
        return 1.0 - (1.0 - self.sky_zenith_emissivity) ** ((1.0 / s) ** SKY_AIRMASS_POWER)

    @property
    def sky_emission_k(self) -> float:
        """Temperature the clear sky emits at, kelvin (the air aloft, ``SKY_EMISSION_DROP_K`` colder)."""
        return self.air_k - SKY_EMISSION_DROP_K

    def sky_radiance_w_m2sr(self, el_rad) -> np.ndarray:
        """Clear-sky band radiance looking up at elevation ``el_rad``, W m^-2 sr^-1."""
        return self.sky_emissivity(el_rad) * band_radiance_w_m2sr(self.sky_emission_k)

    def surface_k(self, absorptance, vegetation=False, sky_view: float = 0.5) -> np.ndarray:
        """Temperature of an opaque ground-level surface, kelvin.

        ``absorptance`` (0..1, 1 - albedo) sets solar heating by day (up to ~13 K over the air
        for a dark road at full sun); ``sky_view`` (0..1, 1 for a flat roof, ~0.5 for a wall)
        sets radiative cooling at night (up to 4 K below the air); vegetation stays within
        about 3 K of the air by day (transpiration) and cools like the rest at night.
        """
        a = np.asarray(absorptance, float)
        veg = np.asarray(vegetation, bool)
        solar = np.where(veg, 3.0, 14.0 * a) * self.daylight
        cooling = 4.0 * sky_view * (1.0 - self.daylight)
        return self.air_k + solar - cooling


def thermal_conditions(env: Environment) -> ThermalConditions:
    """The LWIR meaning of an :class:`Environment` (see the module docstring)."""
    daylight = float(np.clip(np.log10(env.light_lux) / 4.0, 0.0, 1.0))
    return ThermalConditions(env.weather, daylight, NIGHT_AIR_K + DAY_AIR_RISE_K * daylight,
                             LWIR_EXTINCTION_PER_KM[env.weather] / 1000.0, SKY_ZENITH_EMISSIVITY[env.weather])
