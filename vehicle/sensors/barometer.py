"""Barometer: static pressure and temperature of the ISA standard atmosphere (troposphere).

T = 288.15 K - 0.0065 K/m * h, p = 101325 Pa * (T / 288.15 K)^5.25588 at altitude h above
mean sea level (the model of Gazebo's ``gazebo_barometer_plugin``), plus white pressure noise
(Gazebo: 1 Pa RMS) and an optional random-walk drift.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadsil.vehicle.sensors.noise import NormalBlock

ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = 5.25588  # g M / (R L)


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """ISA static pressure (Pa) at an altitude above mean sea level (troposphere)."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * alt_amsl_m / ISA_T0_K) ** ISA_EXPONENT


def isa_temperature_c(alt_amsl_m: float) -> float:
    """ISA temperature (degC) at an altitude above mean sea level."""
    return ISA_T0_K - ISA_LAPSE_K_M * alt_amsl_m - 273.15


def isa_altitude_m(pressure_pa: float) -> float:
    """Altitude (m AMSL) of an ISA pressure (inverse of :func:`isa_pressure_pa`)."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


@dataclass(frozen=True)
class BaroParams:
    """Barometer rate and noise (defaults: Gazebo-classic iris)."""

    rate_hz: float = 50.0  # Hz, Gazebo iris pubRate
    noise_pa: float = 1.0  # Pa RMS white noise per sample
    drift_pa_per_sqrt_s: float = 0.0  # Pa/sqrt(s) random-walk drift (Gazebo: 0)
    temperature_noise_c: float = 0.01  # degC RMS


@dataclass(slots=True)
class BaroSample:
    """One barometer reading."""

    pressure_pa: float
    temperature_c: float
    pressure_alt_m: float  # m AMSL from the measured pressure


class Barometer:
    """ISA barometer with noise and drift."""

    def __init__(self, params: BaroParams, rng: np.random.Generator) -> None:
        self.params = params
        dt = 1.0 / params.rate_hz
        self._drift_step = params.drift_pa_per_sqrt_s * math.sqrt(dt)
        self._noise = NormalBlock(rng, 3)
        self.drift_pa = 0.0

    def sample(self, alt_amsl_m: float) -> BaroSample:
        """A reading at a true altitude (m AMSL)."""
        n = self._noise.next()
        self.drift_pa += self._drift_step * n[2]
        p = isa_pressure_pa(alt_amsl_m) + self.drift_pa + self.params.noise_pa * n[0]
        return BaroSample(
            pressure_pa=p,
            temperature_c=isa_temperature_c(alt_amsl_m) + self.params.temperature_noise_c * n[1],
            pressure_alt_m=isa_altitude_m(p),
        )
