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


class AttitudeControl:
    def __init__(self, gains: AttitudeGains | None = None) -> None:
        self.gains = gains or AttitudeGains()

    def update(self, q: Quat, q_sp: Quat, yawspeed_ff: float = 0.0) -> Vec3:
        """Body-rate setpoint (FRD, rad/s) driving attitude q towards q_sp."""
        g = self.gains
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
        yw = g.yaw_weight
        qd = qmul(qd_red, (math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))))
        qe = qcanonical(qmul(qconj(q), qd))
        rate = [2.0 * qe[1] * g.p[0], 2.0 * qe[2] * g.p[1], 2.0 * qe[3] * g.p[2]]
        if yawspeed_ff and math.isfinite(yawspeed_ff):
            zb = qrotate_inv(q, (0.0, 0.0, 1.0))
            for i in range(3):
                rate[i] += zb[i] * yawspeed_ff
        for i in range(3):
            lim = g.rate_max[i]
            rate[i] = max(-lim, min(lim, rate[i]))
        return (rate[0], rate[1], rate[2])
