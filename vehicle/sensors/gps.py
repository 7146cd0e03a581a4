"""GPS receiver: position and velocity in the local tangent plane (ENU, metres from home).

The HIL bridge turns the ENU position into latitude, longitude and altitude through
``quadsil.bridge.frames.LocalTangentPlane`` around the same home.

Errors: white position noise (horizontal / vertical sigma) plus an optional first-order
Gauss-Markov position drift, white velocity noise, and an optional delay of whole samples.
Reported accuracy eph/epv, fix type and satellite count are configuration: PX4's EKF2 starts
GPS fusion only with eph <= 3 m, epv <= 5 m and >= 6 satellites (docs/px4-behaviour.md).
Default rate 10 Hz.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from quadsil.vehicle.sensors.noise import NormalBlock


@dataclass(frozen=True)
class GpsParams:
    """GPS rate, noise, reported quality and delay."""

    rate_hz: float = 10.0  # Hz
    horizontal_noise_m: float = 0.05  # m, white, per axis
    vertical_noise_m: float = 0.08  # m, white
    drift_sigma_m: float = 0.0  # m, steady-state sigma of the Gauss-Markov drift (0: off)
    drift_correlation_time_s: float = 60.0  # s
    velocity_noise_m_s: float = 0.03  # m/s, white, per axis (horizontal)
    vertical_velocity_noise_m_s: float = 0.05  # m/s, white
    eph_m: float = 0.3  # m, reported horizontal accuracy (HIL_GPS.eph = 30 cm)
    epv_m: float = 0.4  # m, reported vertical accuracy (HIL_GPS.epv = 40 cm)
    fix_type: int = 3  # 3 = 3D fix
    satellites: int = 10
    delay_s: float = 0.0  # s, rounded to whole samples


@dataclass(slots=True)
class GpsSample:
    """One GPS fix in the local tangent plane around home."""

    pos_enu_m: tuple[float, float, float]
    vel_enu_m_s: tuple[float, float, float]
    eph_m: float
    epv_m: float
    fix_type: int
    satellites: int


class Gps:
    """GPS with white noise, Gauss-Markov drift and a sample delay."""

    def __init__(self, params: GpsParams, rng: np.random.Generator) -> None:
        if params.eph_m <= 0 or params.epv_m <= 0:
            raise ValueError("eph and epv must be positive (PX4 reads them as accuracy)")
        self.params = params
        dt = 1.0 / params.rate_hz
        tau = params.drift_correlation_time_s
        self._decay = math.exp(-dt / tau) if tau > 0 else 1.0
        self._drift_step = params.drift_sigma_m * math.sqrt(max(0.0, 1.0 - self._decay**2))
        self._noise = NormalBlock(rng, 9)
        self.drift_m = [0.0, 0.0, 0.0]
        self._delay_samples = int(round(params.delay_s * params.rate_hz))
        self._queue: collections.deque = collections.deque()

    def sample(self, pos_enu_m, vel_enu_m_s) -> GpsSample:
        """A fix from the true position/velocity (ENU); delayed by ``delay_s`` if set."""
        p = self.params
        n = self._noise.next()
        d = self.drift_m
        a, s = self._decay, self._drift_step
        d[0] = d[0] * a + s * n[6]
        d[1] = d[1] * a + s * n[7]
        d[2] = d[2] * a + s * n[8]
        h, v = p.horizontal_noise_m, p.vertical_noise_m
        hv, vv = p.velocity_noise_m_s, p.vertical_velocity_noise_m_s
        fix = GpsSample(
            (pos_enu_m[0] + d[0] + h * n[0], pos_enu_m[1] + d[1] + h * n[1],
             pos_enu_m[2] + d[2] + v * n[2]),
            (vel_enu_m_s[0] + hv * n[3], vel_enu_m_s[1] + hv * n[4], vel_enu_m_s[2] + vv * n[5]),
            p.eph_m,
            p.epv_m,
            p.fix_type,
            p.satellites,
        )
        if self._delay_samples == 0:
            return fix
        self._queue.append(fix)
        if len(self._queue) > self._delay_samples:
            return self._queue.popleft()
        return self._queue[0]
