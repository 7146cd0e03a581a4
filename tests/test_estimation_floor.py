"""The optimal filter's position-error floor (vehicle/sensors/estimation_floor.py) against
closed forms, and its dependence on the sensors."""

from __future__ import annotations

import math

import pytest

from quadsil.vehicle.sensors.barometer import BaroParams
from quadsil.vehicle.sensors.estimation_floor import (
    baro_height_noise_m,
    iae_floor,
    iae_floor_by_axis,
    position_error_floor,
)
from quadsil.vehicle.sensors.gps import GpsParams
from quadsil.vehicle.sensors.imu import ImuParams


def test_baro_noise_in_metres_is_pressure_over_rho_g():
    # ISA at 488 m: T = 284.978 K, p = 95598 Pa -> rho = p / (R T); dp/dh = rho g
    t = 288.15 - 0.0065 * 488.0
    p = 101325.0 * (t / 288.15) ** 5.25588
    rho = p / (287.053 * t)
    assert baro_height_noise_m(BaroParams(noise_pa=1.0), 488.0) == pytest.approx(
        1.0 / (rho * 9.80665), rel=2e-3)


def test_floor_matches_the_continuous_double_integrator():
    """Position measured at every IMU step, no velocity aid, no bias: the continuous-time
    Kalman filter of a double integrator has P_pp = sqrt(2) q^(1/4) r^(3/4) (q: acceleration
    noise density^2, r: measurement noise density^2 = sigma^2 dt)."""
    imu = ImuParams(accel_bias_random_walk=0.0)
    sigma = 0.05
    gps = GpsParams(rate_hz=imu.rate_hz, horizontal_noise_m=sigma, velocity_noise_m_s=1e6)
    q = imu.accel_noise_density**2
    r = sigma**2 / imu.rate_hz
    expected = math.sqrt(math.sqrt(2.0) * q**0.25 * r**0.75)
    assert position_error_floor(imu, gps, settle_s=30.0) == pytest.approx(expected, rel=0.03)


def test_floor_grows_with_noise_and_the_barometer_helps():
    imu, gps, baro = ImuParams(), GpsParams(), BaroParams()
    z = position_error_floor(imu, gps, baro, vertical=True)
    z_no_baro = position_error_floor(imu, gps, None, vertical=True)
    z_noisy = position_error_floor(imu, gps, BaroParams(noise_pa=4.0), vertical=True)
    assert z < z_noisy < z_no_baro
    assert 0.005 < z < 0.02  # the vehicle's sensors: about a centimetre
    assert iae_floor(z, 60.0) == pytest.approx(60.0 * math.sqrt(2.0 / math.pi) * z)


def test_floor_by_axis_is_the_horizontal_and_vertical_floor():
    """What ``quadsil fly`` prints as its floor column: x and y the horizontal floor, z the
    vertical one with the barometer, over the flight's duration."""
    imu, gps, baro = ImuParams(), GpsParams(), BaroParams()
    f = iae_floor_by_axis(imu, gps, baro, 488.0, 20.0)
    h = iae_floor(position_error_floor(imu, gps, None, 488.0), 20.0)
    v = iae_floor(position_error_floor(imu, gps, baro, 488.0, vertical=True), 20.0)
    assert f == {"x": pytest.approx(h), "y": pytest.approx(h), "z": pytest.approx(v)}
    assert v < h  # the barometer at 50 Hz helps the height


def test_fly_scales_the_floor_it_was_handed_to_the_same_numbers():
    """``quadsil fly`` takes the axes' standard deviations from its offline comparison's
    process (analysis/fly_report.py ``sensor_floor_sigmas``) and scales them to the flight's
    duration: the floor it would have computed itself, bit for bit."""
    from quadsil.analysis.fly_report import sensor_floor, sensor_floor_sigmas

    sigmas = sensor_floor_sigmas("iris")
    assert sensor_floor("iris", 12.5, sigmas) == sensor_floor("iris", 12.5)
    assert sensor_floor("iris", 40.0, sigmas)["z"] == iae_floor(sigmas["z"], 40.0)
