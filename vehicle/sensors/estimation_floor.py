"""The smallest position-estimation error the vehicle's sensors allow.

No estimator beats the optimal linear filter fed the same sensors. For white accelerometer
noise and white GPS and barometer errors (this package's models) that is the Kalman filter
of a double integrator per axis (position, velocity, accelerometer bias) driven by the
accelerometer and corrected by GPS position and velocity and, vertically, the barometric
height. Its covariance settles into a periodic steady state over the sensors' common period;
:func:`position_error_floor` returns the time-averaged standard deviation of the position
error at the IMU's rate.

A controller tracks the estimate; with n = est - truth, over a flight of T seconds,
``IAE(est - ref) + IAE(truth - ref) >= T sqrt(2 / pi) sigma_n`` for any controller and any
causal estimator on these sensors. Pure math on the sensor parameters; no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from quadsil.vehicle.sensors.barometer import BaroParams, isa_pressure_pa
from quadsil.vehicle.sensors.gps import GpsParams
from quadsil.vehicle.sensors.imu import ImuParams


def baro_height_noise_m(baro: BaroParams, alt_amsl_m: float) -> float:
    """The barometer's white pressure noise as height (m) at ``alt_amsl_m``: noise / |dp/dh|
    of the ISA atmosphere the model uses (1 Pa is 8.7 cm at PX4's home, 488 m)."""
    dp_dh = isa_pressure_pa(alt_amsl_m + 0.5) - isa_pressure_pa(alt_amsl_m - 0.5)
    return baro.noise_pa / abs(dp_dh)


def position_error_floor(
    imu: ImuParams,
    gps: GpsParams,
    baro: BaroParams | None = None,
    alt_amsl_m: float = 488.0,
    vertical: bool = False,
    settle_s: float = 60.0,
) -> float:
    """Standard deviation (m) of the optimal filter's position error on one axis, averaged
    over the IMU steps of the sensors' common period once the covariance has settled.

    ``vertical`` selects GPS's vertical position/velocity noise and adds the barometer
    (when given); otherwise the horizontal GPS noise, no barometer."""
    dt = 1.0 / imu.rate_hz
    qa = imu.accel_noise_density**2  # (m/s^2)^2 / Hz
    qb = imu.accel_bias_random_walk**2  # (m/s^3)^2 / Hz
    F = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    Q = np.zeros((3, 3))
    Q[:2, :2] = qa * np.array([[dt**3 / 3.0, dt**2 / 2.0], [dt**2 / 2.0, dt]])
    Q[2, 2] = qb * dt
    if vertical:
        gps_pos, gps_vel = gps.vertical_noise_m, gps.vertical_velocity_noise_m_s
    else:
        gps_pos, gps_vel = gps.horizontal_noise_m, gps.velocity_noise_m_s
    # (every this many IMU steps, measurement row, noise variance)
    streams = [
        (round(imu.rate_hz / gps.rate_hz), np.array([1.0, 0.0, 0.0]), gps_pos**2),
        (round(imu.rate_hz / gps.rate_hz), np.array([0.0, 1.0, 0.0]), gps_vel**2),
    ]
    if vertical and baro is not None:
        streams.append((round(imu.rate_hz / baro.rate_hz), np.array([1.0, 0.0, 0.0]),
                        baro_height_noise_m(baro, alt_amsl_m) ** 2))
    period = math.lcm(*(every for every, _, _ in streams))
    n_settle = int(math.ceil(settle_s / (period * dt))) * period
    P = np.diag([1.0, 1.0, 0.1])
    acc, n_acc = 0.0, 0
    for k in range(n_settle + period):
        P = F @ P @ F.T + Q
        for every, h, r in streams:
            if k % every == 0:
                ph = P @ h
                P = P - np.outer(ph, ph) / (float(h @ ph) + r)
        if k >= n_settle:
            acc += P[0, 0]
            n_acc += 1
    return math.sqrt(acc / n_acc)


def iae_floor(sigma_m: float, duration_s: float) -> float:
    """``T * E|n|`` for a Gaussian error of standard deviation ``sigma_m``: the least
    ``IAE(est - ref) + IAE(truth - ref)`` over ``duration_s`` (see the module doc)."""
    return duration_s * math.sqrt(2.0 / math.pi) * sigma_m


def iae_floors(sigmas_m: dict[str, float], duration_s: float) -> dict[str, float]:
    """:func:`iae_floor` of each axis's standard deviation (m) over ``duration_s``."""
    return {axis: iae_floor(sigma, duration_s) for axis, sigma in sigmas_m.items()}


def position_floor_by_axis(
    imu: ImuParams, gps: GpsParams, baro: BaroParams | None, alt_amsl_m: float,
) -> dict[str, float]:
    """:func:`position_error_floor` of each position axis (m): x and y share the horizontal
    one, z has the vertical one (with the barometer). The costly part of the floor (a
    settling filter of many steps); :func:`iae_floor` scales it to a flight's duration."""
    h = position_error_floor(imu, gps, None, alt_amsl_m)
    v = position_error_floor(imu, gps, baro, alt_amsl_m, vertical=True)
    return {"x": h, "y": h, "z": v}


def iae_floor_by_axis(
    imu: ImuParams, gps: GpsParams, baro: BaroParams | None, alt_amsl_m: float,
    duration_s: float,
) -> dict[str, float]:
    """:func:`iae_floor` of each position axis over ``duration_s`` (x and y share the
    horizontal floor, z has the vertical one): the ``sensor floor`` column of ``quadsil
    fly``. ``quadsil fly`` and its five-mission test allow this much on top of 1.5x the
    offline IAE (tests/test_fly_missions.py): an axis whose offline error is near or below
    it has a SIL/offline ratio set by the sensors' noise and the seed, not by the loop."""
    return iae_floors(position_floor_by_axis(imu, gps, baro, alt_amsl_m), duration_s)


__all__ = ["baro_height_noise_m", "iae_floor", "iae_floor_by_axis", "iae_floors",
           "position_error_floor", "position_floor_by_axis"]
