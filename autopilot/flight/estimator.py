"""State estimation of the autopilot in NED/FRD, like PX4's EKF2 output (:class:`Estimate`).

* :class:`SensorEstimator` (``--estimator ekf``) sees only HIL_SENSOR and HIL_GPS. Attitude: a
  quaternion complementary filter with gyro bias (Mahony, Hamel, Pflimlin, IEEE TAC 53(5) 2008,
  eqs. 13/32); the magnetometer corrects heading only; roll/pitch (and heading, once the
  specific force leans) by velocity aiding, i.e. the specific force integrated over each GPS
  interval against the GPS velocity change minus gravity; without GPS the accelerometer,
  gated near 1 g. Position/velocity: a linear Kalman filter per axis (position, velocity,
  accelerometer bias; barometer offset on z). Output predictor as EKF2
  ``output_predictor.cpp`` (gains dt/EKF2_TAU_VEL, dt/EKF2_TAU_POS). ``QS_EKF_KIN_OUT=1`` (off
  by default) publishes a kinematically consistent output on all three axes (v = dp/dt), as
  EKF2 does for z only. Readiness: GPS checks passed for ``EKF2_REQ_GPS_H`` s, then the EKF
  origin is the first good GPS position.
* :class:`TruthEstimator` (``--estimator truth``) copies HIL_STATE_QUATERNION.

All times are autopilot time (HIL_SENSOR.time_usec), never wall time.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from quadsil.autopilot.flight.estimator_step import (
    GRAVITY_M_S2,
    attitude_and_predict,
    kf_update,
    output_predictor,
)
from quadsil.bridge.frames import FlatLocalTangentPlane, ned_to_enu_xyz
from quadsil.model.quaternion import (
    Q_IDENTITY,
    Quat,
    Vec3,
    qcanonical,
    qeuler,
    qfrom_euler,
    qmul,
    qnormalize,
    qrotate,
    wrap_pi,
)

log = logging.getLogger(__name__)


class EstimatorKind(enum.Enum):
    EKF = "ekf"
    TRUTH = "truth"


@dataclass
class EstimatorConfig:
    """Tuning of :class:`SensorEstimator` (EKF2 parameter names where one exists; noise
    values checked against the vehicle's sensor models, see the comments)."""

    kp_acc: float = 0.4  # rad/s per unit tilt error (complementary-filter bandwidth)
    ki_gyro_bias: float = 0.02
    kp_mag: float = 0.3  # rad/s per rad of heading error
    acc_gate_m_s2: float = 2.0  # accelerometer corrects tilt only if | |f| - g | below this
    # Horizontal: EKF2_ACC_NOISE (0.35, ~3x the IMU model's 0.10 m/s^2 per 250 Hz sample: it
    # also covers the residual tilt error g*dtheta, which leaks into north/east only).
    # Vertical: the IMU model's own 0.10 (a tilt error changes f_down by 1-cos, nothing);
    # 0.35 there let the GPS/baro noise into the height loop's band (spiral z 4.8x -> 3.9x).
    acc_noise_m_s2: float = 0.35
    acc_noise_vert_m_s2: float = 0.10
    acc_bias_noise_m_s3: float = 3e-3  # EKF2_ACC_B_NOISE
    # The barometer model's 1 Pa is 0.087 m at 488 m (EKF2_BARO_NOISE defaults to 3.5 m for
    # real sensors); 0.2 m: more weight than GPS height (0.4 m epv) at 5x its rate, without
    # the 2-6 rad/s noise a 0.1 m setting lets through.
    baro_noise_m: float = 0.2
    baro_drift_m_s: float = 0.01
    gps_pos_noise_min_m: float = 0.3  # lower bound on the reported eph/epv
    gps_vel_noise_m_s: float = 0.1  # (PX4 assumes 0.25 m/s for HIL; ours is far better)
    kp_vel_aid: float = 0.4  # rad/s per rad of tilt error seen by GPS velocity aiding
    ki_vel_aid: float = 0.02
    vel_aid_timeout_s: float = 0.5  # no GPS velocity for this long: accelerometer tilt
    tau_vel_s: float = 0.25  # EKF2_TAU_VEL (output predictor)
    tau_pos_s: float = 0.25  # EKF2_TAU_POS
    # Kinematically consistent output (QS_EKF_KIN_OUT, quadsil's own; SensorEstimator doc):
    # off by default, as PX4 publishes the output above. Its PD time constants were chosen
    # on the spiral: PX4's 0.25/0.25 smooth the estimate so much that the true x error grew
    # (IAE 1.96 -> 2.02) and the position error by 18-45 %; with 0.05/0.10 the true error
    # shrinks on all three axes (bench/README.md, ``quadsil bench estimator``).
    kinematic_output: bool = False
    kin_tau_pos_s: float = 0.05  # QS_EKF_KIN_TAUP
    kin_tau_vel_s: float = 0.10  # QS_EKF_KIN_TAUV
    req_nsats: int = 6  # EKF2_REQ_NSATS
    req_eph_m: float = 3.0  # EKF2_REQ_EPH
    req_epv_m: float = 5.0  # EKF2_REQ_EPV
    req_gps_s: float = 10.0  # EKF2_REQ_GPS_H
    attitude_settle_s: float = 2.0


@dataclass
class Estimate:
    """The estimator output the rest of the autopilot reads (NED/FRD, SI)."""

    time_usec: int = 0
    q: Quat = Q_IDENTITY
    rate_frd: Vec3 = (0.0, 0.0, 0.0)
    acc_ned: Vec3 = (0.0, 0.0, 0.0)  # linear acceleration (gravity removed)
    pos_ned: Vec3 = (0.0, 0.0, 0.0)  # from the EKF origin
    vel_ned: Vec3 = (0.0, 0.0, 0.0)
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    attitude_valid: bool = False
    local_valid: bool = False
    global_valid: bool = False
    origin: FlatLocalTangentPlane | None = None
    origin_time_usec: int = 0  # when the origin was set (PX4's ref_timestamp)
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_amsl_m: float = 0.0
    gyro_bias: Vec3 = (0.0, 0.0, 0.0)
    extra: dict = field(default_factory=dict)

    def update_euler(self) -> None:
        self.roll, self.pitch, self.yaw = qeuler(self.q)

    def update_global(self) -> None:
        """Latitude/longitude/altitude of the local position (origin's tangent plane, the
        first-order map of ``frames.FlatLocalTangentPlane``: cheap enough for 250 Hz)."""
        o = self.origin
        if o is None:
            return
        self.lat_deg, self.lon_deg, self.alt_amsl_m = o.geodetic_from_enu_xyz(
            *ned_to_enu_xyz(*self.pos_ned)
        )


def pressure_altitude_m(pressure_hpa: float) -> float:
    """ISA altitude of a static pressure (the inverse of the vehicle's baro model)."""
    return 44330.77 * (1.0 - (pressure_hpa / 1013.25) ** 0.190263)


@dataclass
class GpsSample:
    time_usec: int
    fix_type: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    eph_m: float
    epv_m: float
    vel_ned: Vec3
    satellites: int


#: Covariance propagation period of the position filter (s).
COV_PERIOD_S = 0.02


class _AxisKf:
    """Linear Kalman filter over one or more axes sharing one covariance.

    State per axis: [position, velocity, accelerometer bias(, baro offset)]; the acceleration
    input is the NED specific force plus gravity. ``x[state, axis]`` is a preallocated array
    whose state the compiled step predicts (:mod:`.estimator_step`); the covariance and the
    updates use NumPy.
    """

    def __init__(self, n_states: int, n_axes: int, cfg: EstimatorConfig) -> None:
        self.n = n_states
        self.n_axes = n_axes
        self.x = np.zeros((n_states, n_axes))
        self.P = np.diag([100.0, 10.0, 0.1, 100.0][:n_states])
        self.cfg = cfg
        self._dt = -1.0
        self._F = np.eye(n_states)
        self._Q = np.zeros((n_states, n_states))
        self._pending_dt = 0.0

    def _set_dt(self, dt: float) -> None:
        n = self.n
        F = np.eye(n)
        F[0, 1] = dt
        F[0, 2] = -0.5 * dt * dt
        F[1, 2] = -dt
        g = np.zeros(n)
        g[0], g[1] = 0.5 * dt * dt, dt
        acc_noise = self.cfg.acc_noise_vert_m_s2 if n > 3 else self.cfg.acc_noise_m_s2
        Q = np.outer(g, g) * acc_noise**2
        Q[2, 2] += (self.cfg.acc_bias_noise_m_s3**2) * dt
        if n > 3:
            Q[3, 3] += (self.cfg.baro_drift_m_s**2) * dt
        self._F, self._Q, self._dt = F, Q, dt

    def advance(self, dt: float) -> None:
        """Time passes by ``dt`` (the state was predicted by the compiled step): the
        covariance is propagated over ``COV_PERIOD_S`` blocks (and before every update),
        which at 250 Hz changes nothing measurable but saves most of the cost."""
        self._pending_dt += dt
        if self._pending_dt >= COV_PERIOD_S:
            self.propagate_covariance()

    def propagate_covariance(self) -> None:
        dt = self._pending_dt
        if dt <= 0.0:
            return
        self._pending_dt = 0.0
        if abs(dt - self._dt) > 1e-6:
            self._set_dt(dt)
        F = self._F
        self.P = F @ self.P @ F.T + self._Q

    def update(self, h: np.ndarray, z: tuple[float, ...], r: float) -> None:
        """Scalar measurement ``h . x_axis = z_axis`` (same h and noise for every axis)."""
        self.propagate_covariance()
        kf_update(self.P, self.x, h, z[0], z[-1], r)


class SensorEstimator:
    """Attitude complementary filter + per-axis position Kalman filter (see module doc)."""

    kind = EstimatorKind.EKF

    def __init__(
        self,
        cfg: EstimatorConfig | None = None,
        declination_fn=None,
    ) -> None:
        """``declination_fn(lat_deg, lon_deg) -> rad`` gives the magnetic declination
        (PX4 reads it from its World Magnetic Model tables); None means 0."""
        self.cfg = cfg or EstimatorConfig()
        self.est = Estimate()
        self._declination_fn = declination_fn
        self.declination_rad = 0.0
        self._last_usec: int | None = None
        self._att_init = False
        self._att_init_usec = 0
        # gyro bias, velocity-aiding attitude error (NED rotation vector), NED specific force
        # integrated since the last GPS velocity: the compiled step's state (estimator_step)
        self._att = np.zeros(9)
        self._last_mag: Vec3 | None = None
        self._h = _AxisKf(3, 2, self.cfg)
        self._v = _AxisKf(4, 1, self.cfg)
        self._pos_init = False
        self._gps_ok_since: int | None = None
        self._last_gps_usec = 0
        self._baro_h: float | None = None
        # velocity aiding: the previous GPS velocity and when its attitude error was set
        self._gps_prev: tuple[int, Vec3] | None = None
        self._aid_usec: int | None = None
        # output predictor: position, velocity and their tracking-error sums (NED, 4 x 3)
        self._out = np.zeros((4, 3))
        self._out_first = True

    # ------------------------------------------------------------------ attitude
    def _set_declination(self, decl: float) -> None:
        """New declination: turn the heading by the change at once (EKF2's yaw reset)."""
        d = decl - self.declination_rad
        self.declination_rad = decl
        if self._att_init and d:
            self.est.q = qcanonical(
                qnormalize(qmul((math.cos(d / 2), 0.0, 0.0, math.sin(d / 2)), self.est.q))
            )
            self.est.update_euler()

    def _init_attitude(self, acc: Vec3, mag: Vec3 | None) -> None:
        ax, ay, az = acc
        # Specific force at rest points up (-z body when level): roll/pitch from its direction.
        roll = math.atan2(-ay, -az)
        pitch = math.atan2(ax, math.sqrt(ay * ay + az * az))
        yaw = 0.0
        if mag is not None:
            q_rp = qfrom_euler(roll, pitch, 0.0)
            m = qrotate(q_rp, mag)
            yaw = wrap_pi(self.declination_rad - math.atan2(m[1], m[0]))
        self.est.q = qfrom_euler(roll, pitch, yaw)
        self._att_init = True

    def on_sensor(
        self,
        time_usec: int,
        acc: Vec3,
        gyro: Vec3,
        mag: Vec3 | None,
        baro_hpa: float | None,
    ) -> None:
        """One IMU step (every id-0 HIL_SENSOR); mag/baro only when the message carries them."""
        est = self.est
        cfg = self.cfg
        if mag is not None:
            self._last_mag = mag
        if not self._att_init:
            if self._last_mag is None:
                self._last_usec = time_usec
                return
            self._init_attitude(acc, self._last_mag)
            self._att_init_usec = time_usec
            self._last_usec = time_usec
            return
        dt = (time_usec - self._last_usec) * 1e-6 if self._last_usec is not None else 0.0
        self._last_usec = time_usec
        if not 0.0 < dt < 0.1:
            dt = 0.004 if dt >= 0.1 else 0.0
        if dt <= 0.0:
            return
        q = est.q
        mag_xyz = mag if mag is not None else (0.0, 0.0, 0.0)
        aided = (
            self._aid_usec is not None
            and time_usec - self._aid_usec < cfg.vel_aid_timeout_s * 1e6
        )
        h, v = self._h, self._v
        (q0, q1, q2, q3, r0, r1, r2, b0, b1, b2, roll, pitch, yaw,
         a_n, a_e, a_d) = attitude_and_predict(
            self._att, h.x, v.x, self._pos_init, dt, q[0], q[1], q[2], q[3],
            acc[0], acc[1], acc[2], gyro[0], gyro[1], gyro[2],
            mag is not None, mag_xyz[0], mag_xyz[1], mag_xyz[2],
            aided, est.attitude_valid, self.declination_rad,
            cfg.kp_acc, cfg.ki_gyro_bias, cfg.kp_mag, cfg.acc_gate_m_s2,
            cfg.kp_vel_aid, cfg.ki_vel_aid,
        )  # fmt: skip
        est.q = (q0, q1, q2, q3)
        est.rate_frd = (r0, r1, r2)
        est.gyro_bias = (b0, b1, b2)
        est.time_usec = time_usec
        est.roll, est.pitch, est.yaw = roll, pitch, yaw
        if not est.attitude_valid and time_usec - self._att_init_usec > cfg.attitude_settle_s * 1e6:
            est.attitude_valid = True
            log.info("attitude estimate valid")

        # --- position: the state was predicted with the accelerometer in NED
        if baro_hpa is not None and baro_hpa > 0.0 and math.isfinite(baro_hpa):
            self._baro_h = pressure_altitude_m(baro_hpa)
        if self._pos_init:
            h.advance(dt)
            v.advance(dt)
            if baro_hpa is not None and self._baro_h is not None:
                v.update(_H_BARO, (self._baro_h,), cfg.baro_noise_m**2)
            kinematic = cfg.kinematic_output
            (l0, l1, l2, p0, p1, p2, v0, v1, v2) = output_predictor(
                self._out, self._out_first, h.x, v.x, dt, a_n, a_e, a_d, kinematic,
                cfg.kin_tau_vel_s if kinematic else cfg.tau_vel_s,
                cfg.kin_tau_pos_s if kinematic else cfg.tau_pos_s,
            )  # fmt: skip
            self._out_first = False
            est.acc_ned = (l0, l1, l2)
            est.pos_ned, est.vel_ned = (p0, p1, p2), (v0, v1, v2)
            est.update_global()
            # GPS lost for too long: position no longer valid (EKF2 dead-reckoning limit).
            if est.local_valid and time_usec - self._last_gps_usec > 5e6:
                est.local_valid = est.global_valid = False
                self._gps_ok_since = None
                log.warning("GPS lost: position estimate invalid")

    # ------------------------------------------------------------------ GPS
    def _gps_quality_ok(self, g: GpsSample) -> bool:
        c = self.cfg
        return (
            g.fix_type >= 3
            and g.satellites >= c.req_nsats
            and g.eph_m <= c.req_eph_m
            and g.epv_m <= c.req_epv_m
        )

    def _velocity_aiding(self, now_usec: int, vel: Vec3) -> None:
        """Attitude error from one GPS interval: ``S_est``, the NED specific force
        integrated with the estimated attitude, against ``S_gps = dv_gps - g dt``. Their
        cross product over the product of their norms is the NED rotation that turns the
        estimate onto the truth (small-angle; its part along S is unobservable and is zero).

        All three components are kept. A heading error ``dpsi`` turns ``S_est`` about the
        vertical, so the cross product is ``-dpsi`` times the vertical's part perpendicular
        to S: a horizontal part ``dpsi sin(l) cos(l)`` (``l``: lean of S from the vertical)
        and a vertical part ``-dpsi sin(l)^2``. Keeping only the horizontal part (as this
        filter once did, heading left to the magnetometer) read a heading error as a tilt
        error about the acceleration's direction. The body, thrusting along S, leans by
        ``l`` too, so that correction has a component about body z, ``+dpsi sin(l)^2
        cos(l)``, which turns the heading *further* away (the full vector is perpendicular
        to S and has none). On the soak's circle at --speed max (9 m/s^2, ``l`` 43 deg:
        0.34; the replayed flights gave a slope of 0.34 per rad of heading error) its
        proportional part, 0.4 x 0.34 = 0.14 rad/s per rad, was as large as the
        magnetometer's ~0.12 (0.3 on the 100 Hz samples of the 250 Hz steps), and its
        integral part built a gyro z-bias error the magnetometer (proportional only) cannot
        remove between flights: the heading error doubled from one flight to the next."""
        prev = self._gps_prev
        self._gps_prev = (now_usec, vel)
        sf = self._att
        ax, ay, az = float(sf[6]), float(sf[7]), float(sf[8])
        sf[6:9] = 0.0
        if prev is None or not self.est.attitude_valid:
            return
        dt = (now_usec - prev[0]) * 1e-6
        if not 0.0 < dt <= self.cfg.vel_aid_timeout_s:
            return
        bx = vel[0] - prev[1][0]
        by = vel[1] - prev[1][1]
        bz = vel[2] - prev[1][2] - GRAVITY_M_S2 * dt
        n = math.sqrt((ax * ax + ay * ay + az * az) * (bx * bx + by * by + bz * bz))
        if n < 1e-9:
            return
        # the whole rotation vector, heading included (see above)
        sf[3] = (ay * bz - az * by) / n
        sf[4] = (az * bx - ax * bz) / n
        sf[5] = (ax * by - ay * bx) / n
        self._aid_usec = now_usec

    def on_gps(self, now_usec: int, g: GpsSample) -> None:
        est = self.est
        cfg = self.cfg
        if not self._gps_quality_ok(g):
            self._gps_ok_since = None
            self._gps_prev = None
            return
        self._velocity_aiding(now_usec, g.vel_ned)
        if self._gps_ok_since is None:
            self._gps_ok_since = now_usec
        self._last_gps_usec = now_usec
        if not self._pos_init:
            if not est.attitude_valid:
                return
            est.origin = FlatLocalTangentPlane(g.lat_deg, g.lon_deg, g.alt_m)
            est.origin_time_usec = now_usec
            if self._declination_fn is not None:
                self._set_declination(float(self._declination_fn(g.lat_deg, g.lon_deg)))
            # The barometer reads -pD + offset; at the origin pD = 0.
            baro0 = self._baro_h if self._baro_h is not None else 0.0
            self._h.x[...] = ((0.0, 0.0), (g.vel_ned[0], g.vel_ned[1]), (0.0, 0.0))
            self._v.x[...] = ((0.0,), (g.vel_ned[2],), (0.0,), (baro0,))
            self._h.P = np.diag([max(g.eph_m, 0.5) ** 2, 0.5, 0.05])
            self._v.P = np.diag([max(g.epv_m, 0.5) ** 2, 0.5, 0.05, 1.0])
            self._pos_init = True
            log.info("EKF origin set at %.7f %.7f %.1f m", g.lat_deg, g.lon_deg, g.alt_m)
            return
        ned = _ned_from_geodetic(est.origin, g.lat_deg, g.lon_deg, g.alt_m)
        rp_h = max(g.eph_m, cfg.gps_pos_noise_min_m) ** 2
        rp_v = max(g.epv_m, cfg.gps_pos_noise_min_m) ** 2
        rv = cfg.gps_vel_noise_m_s**2
        self._h.update(_H_POS3, (ned[0], ned[1]), rp_h)
        self._h.update(_H_VEL3, (g.vel_ned[0], g.vel_ned[1]), rv)
        self._v.update(_H_POS4, (ned[2],), rp_v)
        self._v.update(_H_VEL4, (g.vel_ned[2],), rv)
        if (
            not est.local_valid
            and self._gps_ok_since is not None
            and now_usec - self._gps_ok_since >= cfg.req_gps_s * 1e6
        ):
            est.local_valid = est.global_valid = True
            log.info("local and global position valid")


_H_POS3 = np.array([1.0, 0.0, 0.0])
_H_VEL3 = np.array([0.0, 1.0, 0.0])
_H_POS4 = np.array([1.0, 0.0, 0.0, 0.0])
_H_VEL4 = np.array([0.0, 1.0, 0.0, 0.0])
_H_BARO = np.array([-1.0, 0.0, 0.0, 1.0])


def _ned_from_geodetic(origin: FlatLocalTangentPlane, lat: float, lon: float, alt: float) -> Vec3:
    """NED metres from the origin; the exact ECEF map of ``frames`` (10 Hz, so cost is fine)."""
    ned = origin.ned_from_geodetic(lat, lon, alt)
    return float(ned[0]), float(ned[1]), float(ned[2])


class TruthEstimator:
    """``--estimator truth``: the estimate is HIL_STATE_QUATERNION (ground truth)."""

    kind = EstimatorKind.TRUTH

    def __init__(self, req_gps_s: float = 0.5) -> None:
        self.est = Estimate()
        self._first_usec: int | None = None
        self._req_s = req_gps_s
        self._last_vel: Vec3 | None = None
        self._last_usec = 0

    def on_sensor(self, time_usec, acc, gyro, mag, baro_hpa) -> None:
        self.est.time_usec = time_usec

    def on_gps(self, now_usec: int, g: GpsSample) -> None:
        return

    def on_truth(
        self,
        now_usec: int,
        q: Quat,
        rate_frd: Vec3,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        vel_ned: Vec3,
    ) -> None:
        est = self.est
        est.q = qcanonical(qnormalize(q))
        est.rate_frd = rate_frd
        est.update_euler()
        if est.origin is None:
            est.origin = FlatLocalTangentPlane(lat_deg, lon_deg, alt_m)
            est.origin_time_usec = now_usec
            self._first_usec = now_usec
        est.pos_ned = _ned_from_geodetic(est.origin, lat_deg, lon_deg, alt_m)
        if self._last_vel is not None and now_usec > self._last_usec:
            dt = (now_usec - self._last_usec) * 1e-6
            est.acc_ned = tuple((v - w) / dt for v, w in zip(vel_ned, self._last_vel, strict=True))
        self._last_vel, self._last_usec = vel_ned, now_usec
        est.vel_ned = vel_ned
        est.lat_deg, est.lon_deg, est.alt_amsl_m = lat_deg, lon_deg, alt_m
        est.attitude_valid = True
        if now_usec - self._first_usec >= self._req_s * 1e6:
            est.local_valid = est.global_valid = True
