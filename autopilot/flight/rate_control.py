"""Body-rate PID controller, as PX4's ``RateControl`` (src/lib/rate_control/rate_control.cpp).

torque = K * (P * e + I_int - D * angular_acceleration) + FF * rate_sp, per FRD axis, with
normalised torque outputs (the control allocator's units, -1..1). The integrator is
attenuated for large errors (factor 1 - (e / 400 deg/s)^2, as PX4 does to avoid wind-up
during aggressive manoeuvres), frozen on the ground and in the direction the allocator
reports as saturated, and clamped to MC_*R_INT_LIM.
Defaults are PX4's multicopter defaults (MC_ROLLRATE_P 0.15, ..._I 0.2, ..._D 0.003;
MC_YAWRATE_P 0.2, _I 0.1; MC_RR_INT_LIM / MC_PR_INT_LIM / MC_YR_INT_LIM 0.3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadsil.model.quaternion import Vec3


@dataclass
class RateGains:
    p: Vec3 = (0.15, 0.15, 0.2)
    i: Vec3 = (0.2, 0.2, 0.1)
    d: Vec3 = (0.003, 0.003, 0.0)
    k: Vec3 = (1.0, 1.0, 1.0)
    ff: Vec3 = (0.0, 0.0, 0.0)
    int_lim: Vec3 = (0.3, 0.3, 0.3)
    dgyro_cutoff_hz: float = 30.0  # IMU_DGYRO_CUTOFF


_I_ATTENUATION_RATE = math.radians(400.0)


class RateControl:
    def __init__(self, gains: RateGains | None = None) -> None:
        self.gains = gains or RateGains()
        self.reset()

    def reset(self) -> None:
        self.integral = [0.0, 0.0, 0.0]
        self._last_rate: Vec3 | None = None
        self._ang_acc = [0.0, 0.0, 0.0]

    def reset_integral(self) -> None:
        self.integral = [0.0, 0.0, 0.0]

    def update(
        self,
        rate: Vec3,
        rate_sp: Vec3,
        dt: float,
        landed: bool,
        sat_pos: tuple[bool, bool, bool] = (False, False, False),
        sat_neg: tuple[bool, bool, bool] = (False, False, False),
    ) -> Vec3:
        g = self.gains
        # angular acceleration: differentiated gyro, first-order low-pass
        if self._last_rate is not None and dt > 0.0:
            alpha = dt / (dt + 1.0 / (2.0 * math.pi * g.dgyro_cutoff_hz))
            aa = self._ang_acc
            lr = self._last_rate
            for i in range(3):
                aa[i] += alpha * ((rate[i] - lr[i]) / dt - aa[i])
        self._last_rate = rate
        out = [0.0, 0.0, 0.0]
        integ = self.integral
        for i in range(3):
            e = rate_sp[i] - rate[i]
            out[i] = (
                g.k[i] * (g.p[i] * e + integ[i] - g.d[i] * self._ang_acc[i]) + g.ff[i] * rate_sp[i]
            )
            if not landed and dt > 0.0:
                if (sat_pos[i] and e > 0.0) or (sat_neg[i] and e < 0.0):
                    continue
                f = 1.0 - (e / _I_ATTENUATION_RATE) ** 2
                if f > 0.0:
                    v = integ[i] + f * g.k[i] * g.i[i] * e * dt
                    lim = g.int_lim[i]
                    integ[i] = lim if v > lim else -lim if v < -lim else v
        return (out[0], out[1], out[2])
