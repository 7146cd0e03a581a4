"""The per-IMU-sample arithmetic of :class:`~quadsil.autopilot.flight.estimator.SensorEstimator`,
compiled with numba: the attitude filter with the state prediction of the position filters
(:func:`attitude_and_predict`) and the output predictor (:func:`output_predictor`).

They are the only copy of these equations; the estimator keeps the control flow and the
covariance's propagation (NumPy, every ``COV_PERIOD_S`` and before each update); the
measurement update is compiled too (:func:`kf_update`).
State lives in preallocated float64 arrays the estimator owns: ``att`` = gyro bias (0:3),
velocity-aiding attitude error in NED (3:6), NED specific force integrated since the last GPS
velocity (6:9); ``xh`` (3 x 2: position, velocity, accelerometer bias x north/east), ``xv``
(4 x 1: the same for down plus the barometer offset), ``out`` (4 x 3: output position,
velocity and their tracking-error sums, NED). The quaternion helpers are
:mod:`quadsil.model.quaternion`'s own functions, made callable from compiled code by
:mod:`.jit` (fastmath off: a flight is the same to the bit as interpreted).
``attitude_and_predict.py_func`` is the interpreted source (``quadsil bench step`` times both).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import register_jitable

from quadsil.autopilot.flight.jit import JIT
from quadsil.model.quaternion import (
    py_pow,
    qcanonical,
    qeuler,
    qfrom_axis_angle_vec,
    qmul,
    qnormalize,
    qrotate,
    qrotate_inv,
    wrap_pi,
)

GRAVITY_M_S2 = 9.80665
#: Gyro bias limit (rad/s).
BIAS_LIMIT_RAD_S = 0.1


def _attitude_and_predict(
    att: np.ndarray, xh: np.ndarray, xv: np.ndarray, predict: bool, dt: float,
    q0: float, q1: float, q2: float, q3: float,
    ax: float, ay: float, az: float, gx: float, gy: float, gz: float,
    has_mag: bool, mx: float, my: float, mz: float,
    aided: bool, attitude_valid: bool, declination_rad: float,
    kp_acc: float, ki_gyro_bias: float, kp_mag: float, acc_gate_m_s2: float,
    kp_vel_aid: float, ki_vel_aid: float,
) -> tuple:
    """One attitude-filter step (Mahony's complementary filter with gyro bias; tilt from the
    velocity aiding when ``aided``, else from the accelerometer gated near 1 g; heading from
    the magnetometer), the NED specific force integrated for the velocity aiding, and (when
    ``predict``) the position filters' state prediction ``x = F x + B a``.

    Returns (q (4), body rate (3), gyro bias (3), roll, pitch, yaw, NED acceleration with
    gravity removed from the specific force (3))."""
    q = (q0, q1, q2, q3)
    b = att
    wx, wy, wz = gx - b[0], gy - b[1], gz - b[2]
    # --- tilt correction (body-frame rotation vector ex, ey, ez)
    ex = ey = ez = 0.0
    kp, ki = kp_acc, ki_gyro_bias
    if aided:
        # GPS velocity aiding: the last interval's attitude error (SensorEstimator._velocity_aiding)
        ex, ey, ez = qrotate_inv(q, (att[3], att[4], att[5]))
        kp, ki = kp_vel_aid, ki_vel_aid
    else:
        # accelerometer alone: the specific force should point along -g (body R^T (-g))
        an = math.sqrt(py_pow(ax, 2) + py_pow(ay, 2) + py_pow(az, 2))
        if abs(an - GRAVITY_M_S2) < acc_gate_m_s2:
            fp = qrotate_inv(q, (0.0, 0.0, -1.0))
            nx, ny, nz = ax / an, ay / an, az / an
            ex = ny * fp[2] - nz * fp[1]
            ey = nz * fp[0] - nx * fp[2]
            ez = nx * fp[1] - ny * fp[0]
    # --- magnetometer: heading only
    if has_mag:
        m = qrotate(q, (mx, my, mz))
        if m[0] * m[0] + m[1] * m[1] > 1e-6:
            dpsi = wrap_pi(declination_rad - math.atan2(m[1], m[0]))
            k_mag = kp_mag if attitude_valid else 10.0 * kp_mag
            cb = qrotate_inv(q, (0.0, 0.0, k_mag * dpsi))
            wx += cb[0]
            wy += cb[1]
            wz += cb[2]
    if not attitude_valid:
        # fast alignment while settling (the first samples are noisy single readings)
        kp *= 10.0
    if ex != 0.0 or ey != 0.0 or ez != 0.0:
        b[0] -= ki * ex * dt
        b[1] -= ki * ey * dt
        b[2] -= ki * ez * dt
    lim = BIAS_LIMIT_RAD_S
    for i in range(3):
        b[i] = max(-lim, min(lim, b[i]))
    wx += kp * ex
    wy += kp * ey
    wz += kp * ez
    q = qcanonical(qnormalize(qmul(q, qfrom_axis_angle_vec((wx * dt, wy * dt, wz * dt)))))
    roll, pitch, yaw = qeuler(q)
    # --- position: the accelerometer in NED
    f_ned = qrotate(q, (ax, ay, az))
    att[6] += f_ned[0] * dt
    att[7] += f_ned[1] * dt
    att[8] += f_ned[2] * dt
    a_n, a_e, a_d = f_ned[0], f_ned[1], f_ned[2] + GRAVITY_M_S2
    if predict:
        _predict_state(xh, dt, a_n, a_e)
        _predict_state(xv, dt, a_d, 0.0)
    return (q[0], q[1], q[2], q[3], gx - b[0], gy - b[1], gz - b[2], b[0], b[1], b[2],
            roll, pitch, yaw, a_n, a_e, a_d)  # fmt: skip


@register_jitable
def _predict_state(x: np.ndarray, dt: float, a0: float, a1: float) -> None:
    """x = F x + B a per axis (B = [dt^2/2, dt, 0...]); ``x[state, axis]``, the input of
    axis i is a0 or a1 minus that axis's accelerometer bias."""
    h2 = 0.5 * dt * dt
    for i in range(x.shape[1]):
        a = (a0 if i == 0 else a1) - x[2, i]
        x[0, i] += x[1, i] * dt + h2 * a
        x[1, i] += a * dt


def _output_predictor(
    out: np.ndarray, first: bool, xh: np.ndarray, xv: np.ndarray, dt: float,
    a_n: float, a_e: float, a_d: float, kinematic: bool,
    tau_vel_s: float, tau_pos_s: float,
) -> tuple:
    """EKF2's output predictor (``output_predictor.cpp`` ``calculateOutputStates`` /
    ``correctOutputStates``): integrate the linear acceleration (trapezoidal position), then
    pull towards the filter's position and velocity with the gains dt/tau plus a 0.1 gain^2
    term on the summed tracking error. The filter runs at the current time here (no fusion
    delay), so the correction needs no state history. ``first``: start the output at the
    filter's state. ``tau_*``: the time constants of the mode in use (``kinematic``: QS_EKF_KIN_*).

    Returns (linear acceleration (3), output position (3), output velocity (3)), NED."""
    acc_lin = (a_n - xh[2, 0], a_e - xh[2, 1], a_d - xv[2, 0])
    kf_pos = (xh[0, 0], xh[0, 1], xv[0, 0])
    kf_vel = (xh[1, 0], xh[1, 1], xv[1, 0])
    po, vo, pe_sum, ve_sum = out[0], out[1], out[2], out[3]
    if first:
        for i in range(3):
            po[i], vo[i], pe_sum[i], ve_sum[i] = kf_pos[i], kf_vel[i], 0.0, 0.0
        return (acc_lin[0], acc_lin[1], acc_lin[2], kf_pos[0], kf_pos[1], kf_pos[2],
                kf_vel[0], kf_vel[1], kf_vel[2])  # fmt: skip
    gv = min(1.0, dt / tau_vel_s)
    gp = min(1.0, dt / tau_pos_s)
    for i in range(3):
        v0 = vo[i]
        vo[i] += acc_lin[i] * dt
        po[i] += 0.5 * (vo[i] + v0) * dt
        ev = kf_vel[i] - vo[i]
        ep = kf_pos[i] - po[i]
        if kinematic:
            # QS_EKF_KIN_OUT (estimator doc): EKF2's alternative vertical output
            # (correctOutputStates) on every axis, its PD tuned to 5 % overshoot, on the
            # velocity only; the position is the integral of that velocity and nothing
            # else (no fusion delay here, so no history to re-integrate)
            vo[i] += ep * gp + ev * gv * 1.1
            continue
        ve_sum[i] += ev
        pe_sum[i] += ep
        vo[i] += ev * gv + ve_sum[i] * gv * gv * 0.1
        po[i] += ep * gp + pe_sum[i] * gp * gp * 0.1
    return (acc_lin[0], acc_lin[1], acc_lin[2], po[0], po[1], po[2], vo[0], vo[1], vo[2])


def _kf_update(P: np.ndarray, x: np.ndarray, h: np.ndarray, z0: float, z1: float,
               r: float) -> None:
    """Scalar measurement ``h . x_axis = z_axis`` on every axis (z0, z1: axes 0 and 1) with
    noise ``r``, in place: Kalman gain from P, state and covariance updated. Every ``h`` of
    the estimator has at most two non-zero entries, each +-1, so each of its dot products is
    a sum of at most two exact terms and rounds the same in any order (as NumPy's BLAS)."""
    n = x.shape[0]
    ph = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += P[i, j] * h[j]
        ph[i] = acc
    s = 0.0
    for j in range(n):
        s += h[j] * ph[j]
    s += r
    k = ph / s
    for a in range(x.shape[1]):
        hx = 0.0
        for j in range(n):
            hx += h[j] * x[j, a]
        innov = (z0 if a == 0 else z1) - hx
        for i in range(n):
            x[i, a] = x[i, a] + k[i] * innov
    for i in range(n):
        for j in range(n):
            P[i, j] = P[i, j] - k[i] * ph[j]


attitude_and_predict = numba.njit(**JIT)(_attitude_and_predict)
kf_update = numba.njit(**JIT)(_kf_update)
output_predictor = numba.njit(**JIT)(_output_predictor)


def load() -> None:
    """Compile the kernels, or load them from numba's cache, now (with the argument types the
    estimator passes) rather than on the first IMU sample of a flight."""
    att, xh, xv, out = np.zeros(9), np.zeros((3, 2)), np.zeros((4, 1)), np.zeros((4, 3))
    attitude_and_predict(att, xh, xv, False, 0.004, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -GRAVITY_M_S2,
                         0.0, 0.0, 0.0, True, 0.2, 0.0, 0.4, False, False, 0.0, 0.4, 0.02, 0.3,
                         2.0, 0.4, 0.02)  # fmt: skip
    output_predictor(out, True, xh, xv, 0.004, 0.0, 0.0, 0.0, False, 0.25, 0.25)
    kf_update(np.eye(4), xv, np.zeros(4), 0.0, 0.0, 1.0)
