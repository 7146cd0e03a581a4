"""The embedded autopilot's SensorEstimator on a synthetic manoeuvre (no processes): a vehicle
that hovers, then flies a circle of 2 m radius at 1.2 rad/s (2.9 m/s^2 centripetal
acceleration, 16 deg of tilt turning with it), with sensor noise as the vehicle's models
(IMU, magnetometer, barometer, GPS white noise). While it accelerates, the attitude and
velocity estimates must stay as good as at hover: the roll/pitch error must not follow the
acceleration (the tilt reference of the estimator once lagged the acceleration by ~0.5 s,
which cost 0.3 deg on the paper's circle and several degrees on a square mission), and the
published position must not step at the GPS rate (output predictor).

The soak's case (``quadsil bench soak``: the circle flown again and again at --speed max,
landing in between) is a sequence of flights on a faster circle (8 m/s^2, 40 deg of lean):
a heading error must die away, not grow from one flight to the next (it once doubled per
flight: the velocity aiding read it as a tilt error whose yaw part turned the heading further
and built a gyro z-bias, until the vehicle spiralled out and crashed at flight 8-9)."""

from __future__ import annotations

import math

import numpy as np

from quadsil.autopilot.flight.estimator import (
    GRAVITY_M_S2,
    EstimatorConfig,
    GpsSample,
    SensorEstimator,
)
from quadsil.bridge import frames
from quadsil.model.quaternion import qmul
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
    return (t, *_kinematics(pos))


def _kinematics(pos: np.ndarray):
    """NED position/velocity/acceleration, body->NED rotations, FRD rates of a vehicle that
    follows ``pos`` (sampled at DT) thrusting along body -z, nose held north."""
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
    return pos, vel, acc, rot, rates


def _quat(r: np.ndarray) -> tuple[float, float, float, float]:
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    return (w, (r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
            (r[1, 0] - r[0, 1]) / (4 * w))  # fmt: skip


def _sense(t, pos, vel, acc, rot, rates, seed: int, kinematic: bool = False):
    """Feeds a SensorEstimator the sensors of a trajectory (noise as the vehicle's models,
    IMU 250 Hz, magnetometer 25 Hz, barometer 50 Hz, GPS 10 Hz); yields (k, t, estimator)
    after each step. ``kinematic``: the consistent output (QS_EKF_KIN_OUT)."""
    rng = np.random.default_rng(seed)
    field = np.array(earth_field_ned_gauss(PX4_HOME_LAT_DEG, PX4_HOME_LON_DEG, PX4_HOME_ALT_M))
    decl = math.atan2(field[1], field[0])
    home = frames.LocalTangentPlane(PX4_HOME_LAT_DEG, PX4_HOME_LON_DEG, PX4_HOME_ALT_M)
    cfg = EstimatorConfig(req_gps_s=1.0, kinematic_output=kinematic)
    est = SensorEstimator(cfg, declination_fn=lambda _lat, _lon: decl)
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
        yield k, tk, est


def _fly(seed: int = 4, kinematic: bool = False):
    t, pos, vel, acc, rot, rates = _trajectory()
    home = frames.LocalTangentPlane(PX4_HOME_LAT_DEG, PX4_HOME_LON_DEG, PX4_HOME_ALT_M)
    out = []
    for k, tk, est in _sense(t, pos, vel, acc, rot, rates, seed, kinematic):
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


def _published(kinematic: bool) -> np.ndarray:
    """Per step of the circle: published NED position, velocity and linear acceleration."""
    t, pos, vel, acc, rot, rates = _trajectory()
    rows = [(*e.pos_ned, *e.vel_ned, *e.acc_ned)
            for k, tk, est in _sense(t, pos, vel, acc, rot, rates, 4, kinematic)
            if tk > T_HOVER and (e := est.est).local_valid]  # fmt: skip
    return np.array(rows)


def test_consistent_output_position_is_the_integral_of_its_velocity():
    """QS_EKF_KIN_OUT=1: every step moves the published position by the published velocity
    and the acceleration (p' = p + (v + a dt / 2) dt) and by nothing else, while the
    default output's position also moves by its own correction. Both stay accurate."""
    for kinematic in (True, False):
        d = _published(kinematic)
        p, v, a = d[:, 0:3], d[:, 3:6], d[:, 6:9]
        residual = (p[1:] - p[:-1]) / DT - (v[:-1] + 0.5 * a[1:] * DT)  # m/s
        if kinematic:
            assert np.max(np.abs(residual)) < 1e-9, np.max(np.abs(residual))
        else:
            assert np.sqrt(np.mean(residual**2)) > 2e-3, np.sqrt(np.mean(residual**2))
    late = _fly(kinematic=True)
    late = late[(late[:, 0] > T_HOVER + T_RAMP + 2.0) & (late[:, 0] < T_END - 0.5)]
    assert np.all(np.sqrt(np.mean(late[:, 1:4] ** 2, axis=0)) < (0.06, 0.06, 0.08))
    assert np.all(np.sqrt(np.mean(late[:, 4:7] ** 2, axis=0)) < 0.03)


# The soak's flights: on the ground, climb 1 m, spiral out onto a 1.65 m circle at 2.2 rad/s
# (8 m/s^2, like the circle at --speed max: 9 m/s^2, 43 deg), spiral in, land.
F_GROUND, F_CLIMB, F_RAMP, F_CIRCLE = 4.0, 2.0, 2.0, 10.0
F_PERIOD = F_GROUND + 2.0 * (F_CLIMB + F_RAMP) + F_CIRCLE
F_RADIUS, F_OMEGA, F_N = 1.65, 2.2, 5


def _flights():
    def smooth(x):
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)

    t = np.arange(int(round(F_N * F_PERIOD / DT)) + 1) * DT
    tl = t % F_PERIOD
    up = smooth((tl - F_GROUND) / F_CLIMB) - smooth((tl - F_PERIOD + F_CLIMB) / F_CLIMB)
    c0, c1 = F_GROUND + F_CLIMB, F_PERIOD - F_CLIMB - F_RAMP
    s = smooth((tl - c0) / F_RAMP) - smooth((tl - c1) / F_RAMP)
    rate = F_OMEGA * s
    theta = np.concatenate(([0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * DT)))
    r = F_RADIUS * s  # starts and ends at rest over the pad
    pos = np.stack([r * np.sin(theta), r * (1.0 - np.cos(theta)), -1.0 * up], 1)
    return (t, *_kinematics(pos))


def test_heading_error_dies_away_over_repeated_circle_flights():
    t, pos, vel, acc, rot, rates = _flights()
    assert np.max(np.linalg.norm(acc[:, :2], axis=1)) > 7.5  # the soak's acceleration
    kick = 0.05  # rad: the heading knocked off on the ground (the soak's error at flight 5)
    yaw_err, bias_z = [], []
    for k, _tk, est in _sense(t, pos, vel, acc, rot, rates, seed=1):
        if k == int(round(3.0 / DT)):
            est.est.q = qmul((math.cos(kick / 2), 0.0, 0.0, math.sin(kick / 2)), est.est.q)
        if k % 25 == 0:
            true_yaw = math.atan2(rot[k][1, 0], rot[k][0, 0])
            yaw_err.append(math.remainder(est.est.yaw - true_yaw, 2.0 * math.pi))
            bias_z.append(est.est.gyro_bias[2])
    yaw_err = np.array(yaw_err)
    tt = t[::25]
    # on the ground just before each take-off (the soak's "estimate off by")
    starts = [yaw_err[np.argmin(np.abs(tt - (i * F_PERIOD + F_GROUND - 0.1)))] for i in range(F_N)]
    assert abs(starts[0]) > 0.02, starts  # the kick is there (0.031: the magnetometer is slow)
    # later flights: learnt away (now 0.004-0.008; before the fix 0.036, 0.091, 0.24, 0.59)
    assert np.all(np.abs(starts[1:]) < 0.02), starts
    circles = np.zeros(len(tt), bool)
    for i in range(1, F_N):
        c = i * F_PERIOD + F_GROUND + F_CLIMB + F_RAMP
        circles |= (tt > c + 1.0) & (tt < c + F_CIRCLE)
    assert math.sqrt(np.mean(yaw_err[circles] ** 2)) < 0.02
    assert abs(bias_z[-1]) < 2e-3, bias_z[-1]  # rad/s (now 2e-5; before the fix -0.089)
