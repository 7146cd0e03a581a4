"""Quaternion attitude controller, as PX4's ``AttitudeControl``
(src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp; Brescianini, Hehn and
D'Andrea, "Nonlinear quadrocopter attitude control", ETH report 2013).

The desired attitude is split into a reduced part that only tilts the thrust axis (the
shortest rotation taking the current body z onto the desired one) and the remaining yaw
rotation about the new z; the yaw part is weighted by MC_YAW_WEIGHT (roll/pitch are
corrected first). The rate setpoint is 2 * imag(q^-1 q_d) times the P gains, plus the yaw
rate feed-forward about the world z, limited to MC_*RATE_MAX. All in NED/FRD.
Defaults: MC_ROLL_P 6.5, MC_PITCH_P 6.5, MC_YAW_P 2.8, MC_YAW_WEIGHT 0.4,
MC_ROLLRATE_MAX 220 deg/s, MC_PITCHRATE_MAX 220 deg/s, MC_YAWRATE_MAX 200 deg/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba

from quadsil.autopilot.flight.jit import JIT
from quadsil.model.quaternion import (
    Quat,
    Vec3,
    qcanonical,
    qconj,
    qdcm_z,
    qfrom_two_vectors,
    qmul,
    qrotate_inv,
)


@dataclass
class AttitudeGains:
    p: Vec3 = (6.5, 6.5, 2.8)
    yaw_weight: float = 0.4
    rate_max: Vec3 = (math.radians(220.0), math.radians(220.0), math.radians(200.0))


def _rate_setpoint(
    q0: float, q1: float, q2: float, q3: float, s0: float, s1: float, s2: float, s3: float,
    yawspeed_ff: float, p_roll: float, p_pitch: float, p_yaw: float, yaw_weight: float,
    max_roll: float, max_pitch: float, max_yaw: float,
) -> Vec3:
    """Body-rate setpoint (FRD, rad/s) driving attitude q towards the setpoint s (module doc);
    compiled as :func:`rate_setpoint` (fastmath off, :mod:`.jit`)."""
    q = (q0, q1, q2, q3)
    q_sp = (s0, s1, s2, s3)
    e_z = qdcm_z(q)
    e_z_d = qdcm_z(q_sp)
    qd_red = qmul(qfrom_two_vectors(e_z, e_z_d), q)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        # Upside down: the reduced rotation is ill-defined, use the full attitude.
        qd_red = q_sp
    # Mix the full and the reduced attitude by the yaw weight.
    q_mix = qcanonical(qmul(qconj(qd_red), q_sp))
    w = max(-1.0, min(1.0, q_mix[0]))
    z = max(-1.0, min(1.0, q_mix[3]))
    yw = yaw_weight
    qd = qmul(qd_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
    qe = qcanonical(qmul(qconj(q), qd))
    r0, r1, r2 = 2.0 * qe[1] * p_roll, 2.0 * qe[2] * p_pitch, 2.0 * qe[3] * p_yaw
    if yawspeed_ff != 0.0 and math.isfinite(yawspeed_ff):
        zb = qrotate_inv(q, (0.0, 0.0, 1.0))
        r0 += zb[0] * yawspeed_ff
        r1 += zb[1] * yawspeed_ff
        r2 += zb[2] * yawspeed_ff
    return (
        max(-max_roll, min(max_roll, r0)),
        max(-max_pitch, min(max_pitch, r1)),
        max(-max_yaw, min(max_yaw, r2)),
    )


rate_setpoint = numba.njit(**JIT)(_rate_setpoint)


class AttitudeControl:
    def __init__(self, gains: AttitudeGains | None = None) -> None:
        self.gains = gains or AttitudeGains()

    def update(self, q: Quat, q_sp: Quat, yawspeed_ff: float = 0.0) -> Vec3:
        """Body-rate setpoint (FRD, rad/s) driving attitude q towards q_sp."""
        g = self.gains
        p, m = g.p, g.rate_max
        return rate_setpoint(q[0], q[1], q[2], q[3], q_sp[0], q_sp[1], q_sp[2], q_sp[3],
                             float(yawspeed_ff), p[0], p[1], p[2], g.yaw_weight,
                             m[0], m[1], m[2])  # fmt: skip
