"""The embedded autopilot's SensorEstimator on a synthetic manoeuvre (no processes): a vehicle
that hovers, then flies a circle of 2 m radius at 1.2 rad/s (2.9 m/s^2 centripetal
acceleration, 16 deg of tilt turning with it), with sensor noise as the vehicle's models
(IMU, magnetometer, barometer, GPS white noise). While it accelerates, the attitude and
velocity estimates must stay as good as at hover: the roll/pitch error must not follow the
acceleration (the tilt reference of the estimator once lagged the acceleration by ~0.5 s,
which cost 0.3 deg on the paper's circle and several degrees on a square mission), and the
published position must not step at the GPS rate (output predictor)."""

from __future__ import annotations

import math

import numpy as np

from quadsil.bridge import frames
from quadsil.bridge.autopilot.estimator import (
    GRAVITY_M_S2,
    EstimatorConfig,
    GpsSample,
    SensorEstimator,
)
from quadsil.vehicle.sensors.barometer import isa_pressure_pa
from quadsil.vehicle.sensors.magnetometer import (
    PX4_HOME_ALT_M,
    PX4_HOME_LAT_DEG,
    PX4_HOME_LON_DEG,
    earth_field_ned_gauss,
)

DT = 0.004
T_HOVER, T_RAMP, T_END = 8.0, 3.0, 28.0
RADIUS, OMEGA, HEIGHT = 2.0, 1.2, 2.0


def _trajectory():
    """Time, NED position/velocity/acceleration, body->NED rotations, FRD rates."""
    n = int(round(T_END / DT)) + 1
    t = np.arange(n) * DT
    s = np.clip((t - T_HOVER) / T_RAMP, 0.0, 1.0)
    rate = OMEGA * s * s * (3.0 - 2.0 * s)  # smoothstep: starts and reaches OMEGA smoothly
    theta = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * DT)))
    pos = np.stack([RADIUS * np.sin(theta), RADIUS * (1.0 - np.cos(theta)),
                    np.full(n, -HEIGHT)], 1)  # fmt: skip
    vel = np.gradient(pos, DT, axis=0)
    acc = np.gradient(vel, DT, axis=0)
    # thrust along body -z: z_body = -(a - g) / |a - g|, heading north
    f = acc - np.array([0.0, 0.0, GRAVITY_M_S2])
    zb = -f / np.linalg.norm(f, axis=1)[:, None]
    yb = np.cross(zb, np.array([1.0, 0.0, 0.0]))
    yb /= np.linalg.norm(yb, axis=1)[:, None]
    xb = np.cross(yb, zb)
    rot = np.stack([xb, yb, zb], 2)  # columns: body axes in NED
    rdot = np.gradient(rot, DT, axis=0)
    w = np.einsum("nji,njk->nik", rot, rdot)  # R^T R' = [w]x
    rates = np.stack([w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]], 1)
    return t, pos, vel, acc, rot, rates


def _quat(r: np.ndarray) -> tuple[float, float, float, float]:
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    return (w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
            (r[1, 0] - r[0, 1]) / (4 * w))  # fmt: skip


def _fly(seed: int = 4):
    rng = np.random.default_rng(seed)
    t, pos, vel, acc, rot, rates = _trajectory()
    field = np.array(earth_field_ned_gauss(PX4_HOME_LAT_DEG, PX4_HOME_LON_DEG, PX4_HOME_ALT_M))
    decl = math.atan2(field[1], field[0])
    home = frames.LocalTangentPlane(PX4_HOME_LAT_DEG, PX4_HOME_LON_DEG, PX4_HOME_ALT_M)
    cfg = EstimatorConfig(req_gps_s=1.0)
    est = SensorEstimator(cfg, declination_fn=lambda _lat, _lon: decl)
    out = []
    for k, tk in enumerate(t):
        us = int(round(tk * 1e6)) + 4000
        rt = rot[k].T
        sf = rt @ (acc[k] - np.array([0.0, 0.0, GRAVITY_M_S2])) + 0.10 * rng.standard_normal(3)
        gyro = rates[k] + 0.014 * rng.standard_normal(3)
        mag = rt @ field + 0.004 * rng.standard_normal(3) if k % 10 == 0 else None
        baro = None
        if k % 5 == 0:
            p_pa = isa_pressure_pa(PX4_HOME_ALT_M - pos[k, 2]) + rng.standard_normal()
            baro = p_pa * 0.01
        est.on_sensor(us, tuple(sf), tuple(gyro), None if mag is None else tuple(mag), baro)
        if k % 25 == 0:
            noisy = pos[k] + rng.standard_normal(3) * (0.05, 0.05, 0.08)
            lat, lon, alt = home.geodetic_from_enu(frames.ned_to_enu(noisy))
            v = vel[k] + rng.standard_normal(3) * (0.03, 0.03, 0.05)
            est.on_gps(us, GpsSample(us, 3, lat, lon, alt, 0.3, 0.4, tuple(v), 10))
        e = est.est
        if e.local_valid:
            origin = home.ned_from_geodetic(e.origin.lat_deg, e.origin.lon_deg, e.origin.alt_m)
            tilt = math.degrees(math.acos(min(1.0, float(
                (rot[k] @ np.array([0.0, 0.0, 1.0])) @ _zaxis(e.q)))))  # fmt: skip
            out.append((tk, *(np.array(e.pos_ned) + origin - pos[k]),
                        *(np.array(e.vel_ned) - vel[k]), tilt, float(np.linalg.norm(acc[k]))))
    return np.array(out)


def _zaxis(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def test_tilt_and_velocity_do_not_follow_the_acceleration():
    d = _fly()
    hover = d[(d[:, 0] > 4.0) & (d[:, 0] < T_HOVER)]
    circle = d[(d[:, 0] > T_HOVER + T_RAMP + 2.0) & (d[:, 0] < T_END - 0.5)]
    assert len(hover) > 500 and len(circle) > 3000
    assert np.all(circle[:, 8] > 2.5)  # it does accelerate
    tilt_hover = math.sqrt(np.mean(hover[:, 7] ** 2))
    tilt_circle = math.sqrt(np.mean(circle[:, 7] ** 2))
    vel_circle = np.sqrt(np.mean(circle[:, 4:7] ** 2, axis=0))
    assert tilt_circle < 0.3, (tilt_hover, tilt_circle)  # deg (the lagged reference: ~2)
    assert np.all(vel_circle < 0.04), vel_circle  # m/s per axis
    # no acceleration-correlated tilt: the error is no larger on the circle than at hover
    assert tilt_circle < 2.0 * tilt_hover + 0.05, (tilt_hover, tilt_circle)


def test_published_position_does_not_step_at_the_gps_rate():
    d = _fly()
    late = d[(d[:, 0] > T_HOVER + T_RAMP + 2.0) & (d[:, 0] < T_END - 0.5)]
    # per-step change of the position error: the estimate moves with the accelerometer, the
    # GPS corrections reach it through the output predictor (tau 0.25 s), not as steps
    step = np.abs(np.diff(late[:, 1:4], axis=0))
    assert np.max(step) < 2e-3, np.max(step, axis=0)
    assert np.all(np.sqrt(np.mean(late[:, 1:4] ** 2, axis=0)) < (0.06, 0.06, 0.08))
