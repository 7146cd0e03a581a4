"""IMU: accelerometer (specific force) and gyroscope in body FLU.

Specific force f = R^T (a - g_world) with g_world = (0, 0, -g): at rest on level ground the
accelerometer reads (0, 0, +g) in FLU, i.e. (0, 0, -g) in FRD as PX4 expects. White noise of
density N gives a per-sample standard deviation N / sqrt(dt) (as Gazebo's
``gazebo_imu_plugin``); the bias follows a random walk of density B: b += B sqrt(dt) n.
Default densities are Gazebo-classic's iris values, well above one LSB of PX4's instance-0
quantisation (accel g/2048, gyro 2000 deg/s / 32768), which PX4 needs to avoid STALE sensor
failures (docs/px4-behaviour.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadsil.vehicle.sensors.noise import NormalBlock


@dataclass(frozen=True)
class ImuParams:
    """IMU rates and noise (defaults: Gazebo-classic iris)."""

    rate_hz: float = 250.0  # Hz, PX4 SITL IMU_INTEG_RATE 250
    accel_noise_density: float = 6.37e-3  # m/s^2/sqrt(Hz) -> ~0.10 m/s^2 at 250 Hz
    gyro_noise_density: float = 8.7266e-4  # rad/s/sqrt(Hz) -> ~0.014 rad/s at 250 Hz
    accel_bias_random_walk: float = 1.0e-4  # m/s^3/sqrt(Hz) (assumed, small)
    gyro_bias_random_walk: float = 1.0e-5  # rad/s^2/sqrt(Hz) (assumed, small)
    accel_turn_on_bias_sigma: float = 0.0  # m/s^2, initial bias standard deviation
    gyro_turn_on_bias_sigma: float = 0.0  # rad/s


@dataclass(slots=True)
class ImuSample:
    """One IMU reading in body FLU."""

    accel_flu_m_s2: tuple[float, float, float]
    gyro_flu_rad_s: tuple[float, float, float]


class Imu:
    """Accelerometer + gyroscope with white noise and random-walk bias."""

    def __init__(self, params: ImuParams, rng: np.random.Generator) -> None:
        self.params = params
        dt = 1.0 / params.rate_hz
        self._sa = params.accel_noise_density / math.sqrt(dt)
        self._sg = params.gyro_noise_density / math.sqrt(dt)
        self._ba_step = params.accel_bias_random_walk * math.sqrt(dt)
        self._bg_step = params.gyro_bias_random_walk * math.sqrt(dt)
        self._noise = NormalBlock(rng, 12)
        init = rng.standard_normal(6)
        self.accel_bias = [float(v) * params.accel_turn_on_bias_sigma for v in init[:3]]
        self.gyro_bias = [float(v) * params.gyro_turn_on_bias_sigma for v in init[3:]]

    def sample(self, specific_force_flu, rate_flu) -> ImuSample:
        """A reading from the true specific force (m/s^2) and body rates (rad/s), both FLU."""
        n = self._noise.next()
        ba, bg = self.accel_bias, self.gyro_bias
        sa, sg, wa, wg = self._sa, self._sg, self._ba_step, self._bg_step
        ba[0] += wa * n[6]
        ba[1] += wa * n[7]
        ba[2] += wa * n[8]
        bg[0] += wg * n[9]
        bg[1] += wg * n[10]
        bg[2] += wg * n[11]
        return ImuSample(
            (
                specific_force_flu[0] + ba[0] + sa * n[0],
                specific_force_flu[1] + ba[1] + sa * n[1],
                specific_force_flu[2] + ba[2] + sa * n[2],
            ),
            (
                rate_flu[0] + bg[0] + sg * n[3],
                rate_flu[1] + bg[1] + sg * n[4],
                rate_flu[2] + bg[2] + sg * n[5],
            ),
        )
