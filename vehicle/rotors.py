"""Rotor speed dynamics, thrust and torques of a multirotor (Gazebo ``gazebo_motor_model`` physics).

Per rotor i (PX4 output order: controls[0..3] = Motor1..4 = front-right CCW, rear-left CCW,
front-left CW, rear-right CW for a quad-X):

* reference speed: ``MotorModel.reference_speed(u_i)`` while armed (u clamped to [0, 1]),
  ``disarmed_speed_rad_s`` while disarmed; limited to ``max_speed_rad_s``;
* first-order lag towards the reference with the spin-up constant when the reference is
  above the speed, the spin-down constant otherwise, integrated exactly over the step:
  omega(t + dt) = ref + (omega - ref) exp(-dt / tau);
* thrust T_i = k omega_i^2 along body +z, where omega_i is the exact mean speed over the step,
  times the axial-speed factor clamp(1 - v_z,body / v_lim, 0, 1) when climbing;
* torques in body FLU: (y_i T_i, -x_i T_i, -spin_i k_m T_i); the last is the aerodynamic
  reaction (a CCW rotor yaws the body clockwise seen from above: +z in FRD, as PX4 assumes);
* rotor drag -|omega_i| c_d v_perp and rolling moment -spin_i |omega_i| c_r v_perp, where
  v_perp is the horizontal part of the body-frame velocity;
* rotor angular momentum h = I_r sum(spin_i omega_i) along body +z (gyroscopic term).
"""

from __future__ import annotations

import math

from quadsil.vehicle.airframes.flight_airframe import CommandMapping, FlightAirframe


class Rotors:
    """The rotor set of one airframe; per-rotor speeds, thrusts and the summed wrench."""

    def __init__(self, airframe: FlightAirframe) -> None:
        self.airframe = airframe
        m = airframe.motor
        self.n = len(airframe.rotors)
        self._x = tuple(r.position_flu_m[0] for r in airframe.rotors)
        self._y = tuple(r.position_flu_m[1] for r in airframe.rotors)
        self._spin = tuple(float(int(r.spin)) for r in airframe.rotors)
        self._k = m.motor_constant_n_s2_rad2
        self._km = m.moment_constant_m
        self._wmax = m.max_speed_rad_s
        self._squared = m.command_mapping is CommandMapping.LINEAR_SPEED_SQUARED
        self._off = m.command_offset
        self._scale = m.command_scale
        self._w_disarmed = min(max(m.disarmed_speed_rad_s, 0.0), m.max_speed_rad_s)
        self._tau_up = m.time_constant_up_s
        self._tau_down = m.time_constant_down_s
        self._cd = m.rotor_drag_coefficient_n_s_rad_m
        self._cr = m.rolling_moment_coefficient_n_s_rad
        self._ir = m.rotor_inertia_kg_m2
        self._vlim_inv = 1.0 / m.axial_speed_limit_m_s if m.axial_speed_limit_m_s > 0 else 0.0
        self._dt_cached = -1.0
        self._factors = (0.0, 0.0, 0.0, 0.0)
        self.reset()

    def reset(self) -> None:
        """All rotors stopped."""
        self.speed_rad_s: list[float] = [0.0] * self.n
        self.reference_rad_s: list[float] = [0.0] * self.n
        self.thrust_n: list[float] = [0.0] * self.n
        self.yaw_torque_flu_nm: list[float] = [0.0] * self.n
        self.force_body_flu_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.torque_body_flu_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.momentum_z_n_m_s: float = 0.0

    def reference_speed(self, u: float, armed: bool) -> float:
        """Rotor speed reference (rad/s) for one command (clamped to [0, 1])."""
        if not armed:
            return self._w_disarmed
        u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
        if self._squared:
            w2 = self._off + self._scale * u
            w = math.sqrt(w2) if w2 > 0.0 else 0.0
        else:
            w = self._off + self._scale * u
        return 0.0 if w < 0.0 else (self._wmax if w > self._wmax else w)

    def _step_factors(self, dt_s: float) -> tuple[float, float, float, float]:
        if dt_s != self._dt_cached:
            eu = math.exp(-dt_s / self._tau_up)
            ed = math.exp(-dt_s / self._tau_down)
            # mean of (omega - ref) over the step, relative to its start value
            mu = self._tau_up / dt_s * (1.0 - eu)
            md = self._tau_down / dt_s * (1.0 - ed)
            self._factors = (eu, ed, mu, md)
            self._dt_cached = dt_s
        return self._factors

    def step(self, dt_s: float, commands, armed: bool, vel_body_flu_m_s=(0.0, 0.0, 0.0)) -> None:
        """Advance the rotor speeds by dt_s and compute thrusts and the body wrench."""
        eu, ed, mu, md = self._step_factors(dt_s)
        k, km = self._k, self._km
        vbx, vby, vbz = vel_body_flu_m_s
        axial = 1.0 - vbz * self._vlim_inv if vbz > 0.0 else 1.0
        if axial < 0.0:
            axial = 0.0
        speeds = self.speed_rad_s
        refs = self.reference_rad_s
        thrust = self.thrust_n
        yaw = self.yaw_torque_flu_nm
        xs, ys, spins = self._x, self._y, self._spin
        ftot = tx = ty = tz = 0.0
        sum_abs = sum_spin_abs = h = 0.0
        for i in range(self.n):
            ref = self.reference_speed(commands[i], armed)
            w0 = speeds[i]
            d0 = w0 - ref
            if d0 < 0.0:
                w1 = ref + d0 * eu
                wm = ref + d0 * mu
            else:
                w1 = ref + d0 * ed
                wm = ref + d0 * md
            speeds[i] = w1
            refs[i] = ref
            t = k * wm * wm * axial
            thrust[i] = t
            s = spins[i]
            q = -s * km * t
            yaw[i] = q
            ftot += t
            tx += ys[i] * t
            ty -= xs[i] * t
            tz += q
            aw = abs(wm)
            sum_abs += aw
            sum_spin_abs += s * aw
            h += s * w1
        cd = self._cd
        cr = self._cr
        self.force_body_flu_n = (-cd * sum_abs * vbx, -cd * sum_abs * vby, ftot)
        self.torque_body_flu_nm = (
            tx - cr * sum_spin_abs * vbx,
            ty - cr * sum_spin_abs * vby,
            tz,
        )
        self.momentum_z_n_m_s = self._ir * h
