"""Magnetometer: the earth's field at home from the World Magnetic Model, in body FLU, with noise.

PX4's EKF2 checks the measured field strength and inclination against its World Magnetic Model
table at the GNSS position (``EKF2_MAG_CHK_STR``, ``EKF2_MAG_CHK_INC``) and applies the
model's declination to the heading, so the simulated field is the WMM's at home
(docs/px4-behaviour.md): the WMM2025 main field computed by NOAA's own Python implementation
(PyPI ``wmm-calculator``, module ``wmm``) at the home latitude, longitude and altitude (taken
as height above the ellipsoid) and at ``MagParams.decimal_year`` (default the model epoch
2025.0: the vehicle reads no clock).

Noise: white, density N (gauss/sqrt(Hz)); bias: first-order Gauss-Markov with random-walk
density B and correlation time tau (Gazebo ``gazebo_magnetometer_plugin`` model; iris values).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from quadsil.vehicle.sensors.noise import NormalBlock
from quadsil.vehicle.sensors.wmm_import import import_wmm

#: PX4's default SITL home (PX4-SITL_gazebo-classic ``include/common.h``).
PX4_HOME_LAT_DEG, PX4_HOME_LON_DEG, PX4_HOME_ALT_M = 47.397742, 8.545594, 488.0
#: Epoch of the World Magnetic Model shipped with ``wmm-calculator`` (WMM2025).
WMM_EPOCH_YEAR = 2025.0
NT_PER_GAUSS = 1.0e5


@dataclass(frozen=True)
class MagParams:
    """Magnetometer rate, noise and (optionally) the world field."""

    rate_hz: float = 100.0  # Hz, Gazebo iris pubRate
    noise_density: float = 4.0e-4  # gauss/sqrt(Hz) -> 0.004 G at 100 Hz
    bias_random_walk: float = 6.4e-6  # gauss/s/sqrt(Hz)
    bias_correlation_time_s: float = 600.0  # s
    field_ned_gauss: tuple[float, float, float] | None = None  # None: the WMM at home
    decimal_year: float = WMM_EPOCH_YEAR  # date of the WMM field (2025.0 <= year < 2030.0)


def load_field_model() -> None:
    """Import the World Magnetic Model's package (without its geoid grid, :mod:`.wmm_import`),
    so that the first :func:`earth_field_ned_gauss` costs only its arithmetic."""
    import_wmm()


@functools.lru_cache(maxsize=64)
def earth_field_ned_gauss(
    lat_deg: float, lon_deg: float, alt_m: float = 0.0, decimal_year: float = WMM_EPOCH_YEAR
) -> tuple[float, float, float]:
    """World Magnetic Model main field (gauss, north/east/down) at a geodetic position.

    ``alt_m`` is the height above the WGS84 ellipsoid (m). Raises ValueError outside the
    model's dates or for an impossible latitude/longitude.
    """
    wmm_calc = import_wmm().wmm_calc  # NOAA's WMM2025 (PyPI wmm-calculator)

    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 360.0 and math.isfinite(alt_m)):
        raise ValueError(f"no magnetic field for latitude {lat_deg}, longitude {lon_deg}, "
                         f"altitude {alt_m} m")
    model = wmm_calc()
    model.setup_time(dyear=float(decimal_year))  # ValueError outside the model's validity
    model.setup_env(float(lat_deg), float(lon_deg), float(alt_m), unit="m", msl=False)
    return (
        float(model.get_Bx()[0]) / NT_PER_GAUSS,
        float(model.get_By()[0]) / NT_PER_GAUSS,
        float(model.get_Bz()[0]) / NT_PER_GAUSS,
    )


@dataclass(slots=True)
class MagSample:
    """One magnetometer reading, gauss, body FLU."""

    field_flu_gauss: tuple[float, float, float]


class Magnetometer:
    """Three-axis magnetometer with white noise and Gauss-Markov bias."""

    def __init__(
        self,
        params: MagParams,
        field_enu_gauss: tuple[float, float, float],
        rng: np.random.Generator,
    ) -> None:
        self.params = params
        self.field_enu_gauss = tuple(float(c) for c in field_enu_gauss)
        dt = 1.0 / params.rate_hz
        self._sigma = params.noise_density / math.sqrt(dt)
        tau = params.bias_correlation_time_s
        self._decay = math.exp(-dt / tau) if tau > 0 else 1.0
        self._bias_step = params.bias_random_walk * math.sqrt(dt)
        self._noise = NormalBlock(rng, 6)
        self.bias = [0.0, 0.0, 0.0]

    def sample(self, q_enu_flu) -> MagSample:
        """A reading for the attitude q (w, x, y, z), body FLU -> world ENU."""
        w, x, y, z = q_enu_flu
        bx, by, bz = self.field_enu_gauss
        n = self._noise.next()
        b = self.bias
        d, ws, s = self._decay, self._bias_step, self._sigma
        b[0] = b[0] * d + ws * n[3]
        b[1] = b[1] * d + ws * n[4]
        b[2] = b[2] * d + ws * n[5]
        return MagSample(
            (
                (1 - 2 * (y * y + z * z)) * bx + 2 * (x * y + w * z) * by + 2 * (x * z - w * y) * bz
                + b[0] + s * n[0],
                2 * (x * y - w * z) * bx + (1 - 2 * (x * x + z * z)) * by + 2 * (y * z + w * x) * bz
                + b[1] + s * n[1],
                2 * (x * z + w * y) * bx + 2 * (y * z - w * x) * by + (1 - 2 * (x * x + y * y)) * bz
                + b[2] + s * n[2],
            )
        )
