"""Body-rate PID controller, as PX4's ``RateControl`` (src/lib/rate_control/rate_control.cpp).

torque = K * (P * e + I_int - D * angular_acceleration) + FF * rate_sp, per FRD axis, with
normalised torque outputs (the control allocator's units, -1..1). The integrator is
attenuated for large errors (factor 1 - (e / 400 deg/s)^2, as PX4 does to avoid wind-up
during aggressive manoeuvres), frozen on the ground and in the direction the allocator
reports as saturated, and clamped to MC_*R_INT_LIM.
Defaults are PX4's multicopter defaults (MC_ROLLRATE_P 0.15, ..._I 0.2, ..._D 0.003;
MC_YAWRATE_P 0.2, _I 0.1; MC_RR_INT_LIM / MC_PR_INT_LIM / MC_YR_INT_LIM 0.3).
One step is compiled (:func:`rate_torque`, fastmath off, :mod:`.jit`: the interpreter's
doubles) over the controller's state in one array; ``rate_torque.py_func`` is its source run
by the interpreter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.autopilot.flight.jit import JIT
from quadsil.model.quaternion import Vec3, py_pow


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
#: ``RateControl.state``: integral (0:3), filtered angular acceleration (3:6), the last body
#: rate (6:9), 1.0 once there is one (9).
_INTEGRAL, _ANG_ACC, _LAST_RATE, _HAVE_LAST = 0, 3, 6, 9
#: Rows of the gains array :func:`rate_torque` reads: P, I, D, K, FF, integrator limit.
_P, _I, _D, _K, _FF, _INT_LIM = range(6)


def _rate_torque(
    state: np.ndarray, gains: np.ndarray, dgyro_cutoff_hz: float,
    r0: float, r1: float, r2: float, s0: float, s1: float, s2: float, dt: float, landed: bool,
    sat_pos0: bool, sat_pos1: bool, sat_pos2: bool,
    sat_neg0: bool, sat_neg1: bool, sat_neg2: bool,
) -> tuple:
    """One step of the rate controller (module doc) from body rate r and setpoint s (FRD,
    rad/s): the normalised torque (3), the state updated in place."""
    rate, rate_sp = (r0, r1, r2), (s0, s1, s2)
    sat_pos, sat_neg = (sat_pos0, sat_pos1, sat_pos2), (sat_neg0, sat_neg1, sat_neg2)
    # angular acceleration: differentiated gyro, first-order low-pass
    if state[_HAVE_LAST] != 0.0 and dt > 0.0:
        alpha = dt / (dt + 1.0 / (2.0 * math.pi * dgyro_cutoff_hz))
        for i in range(3):
            aa = state[_ANG_ACC + i]
            state[_ANG_ACC + i] = aa + alpha * ((rate[i] - state[_LAST_RATE + i]) / dt - aa)
    for i in range(3):
        state[_LAST_RATE + i] = rate[i]
    state[_HAVE_LAST] = 1.0
    out = [0.0, 0.0, 0.0]
    for i in range(3):
        e = rate_sp[i] - rate[i]
        integ = state[_INTEGRAL + i]
        out[i] = (gains[_K, i] * (gains[_P, i] * e + integ - gains[_D, i] * state[_ANG_ACC + i])
                  + gains[_FF, i] * rate_sp[i])  # fmt: skip
        if not landed and dt > 0.0:
            if (sat_pos[i] and e > 0.0) or (sat_neg[i] and e < 0.0):
                continue
            f = 1.0 - py_pow(e / _I_ATTENUATION_RATE, 2)
            if f > 0.0:
                v = integ + f * gains[_K, i] * gains[_I, i] * e * dt
                lim = gains[_INT_LIM, i]
                state[_INTEGRAL + i] = lim if v > lim else -lim if v < -lim else v
    return (out[0], out[1], out[2])


rate_torque = numba.njit(**JIT)(_rate_torque)


class RateControl:
    def __init__(self, gains: RateGains | None = None) -> None:
        self.gains = gains or RateGains()
        self.state = np.zeros(10)
        self._gains_of: tuple | None = None  # the gains the array below holds
        self._gains = np.zeros((6, 3))
        self.reset()

    def reset(self) -> None:
        self.state[:] = 0.0

    def reset_integral(self) -> None:
        self.state[_INTEGRAL:_INTEGRAL + 3] = 0.0

    @property
    def integral(self) -> list[float]:
        return self.state[_INTEGRAL:_INTEGRAL + 3].tolist()

    def _gains_array(self) -> np.ndarray:
        """:attr:`gains` as the compiled step reads them, rebuilt when they were changed (the
        values are kept as tuples: a gain list changed in place is seen as a change)."""
        g = self.gains
        now = (g.p, g.i, g.d, g.k, g.ff, g.int_lim)
        if now != self._gains_of:
            self._gains[:] = now
            self._gains_of = tuple(tuple(v) for v in now)
        return self._gains

    def update(
        self,
        rate: Vec3,
        rate_sp: Vec3,
        dt: float,
        landed: bool,
        sat_pos: tuple[bool, bool, bool] = (False, False, False),
        sat_neg: tuple[bool, bool, bool] = (False, False, False),
    ) -> Vec3:
        """Normalised torque (FRD) for body rate ``rate`` and setpoint ``rate_sp`` (rad/s);
        ``sat_pos``/``sat_neg``: the allocator's saturation per axis, which freezes the
        integrator in that direction."""
        return rate_torque(self.state, self._gains_array(), float(self.gains.dgyro_cutoff_hz),
                           rate[0], rate[1], rate[2], rate_sp[0], rate_sp[1], rate_sp[2],
                           float(dt), bool(landed), sat_pos[0], sat_pos[1], sat_pos[2],
                           sat_neg[0], sat_neg[1], sat_neg[2])  # fmt: skip
