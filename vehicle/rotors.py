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

import numba
import numpy as np

from quadsil.vehicle.airframes.flight_airframe import CommandMapping, FlightAirframe

#: Slots of :attr:`Rotors.consts`, the constants :func:`rotor_step` reads.
(C_K, C_KM, C_WMAX, C_SQUARED, C_OFF, C_SCALE, C_W_DISARMED, C_CD, C_CR, C_IR, C_VLIM_INV,
 C_EU, C_ED, C_MU, C_MD) = range(15)  # fmt: skip
#: Rows of :attr:`Rotors.state`: speed, reference, thrust, yaw torque per rotor.
S_SPEED, S_REF, S_THRUST, S_YAW = range(4)
#: Slots of :attr:`Rotors.wrench`: body force FLU (N), body torque FLU (N m), momentum h.
W_FX, W_FY, W_FZ, W_TX, W_TY, W_TZ, W_H = range(7)


@numba.njit(cache=True)
def reference_speed(u: float, armed: bool, consts: np.ndarray) -> float:
    """Rotor speed reference (rad/s) for one command (clamped to [0, 1])."""
    if not armed:
        return consts[C_W_DISARMED]
    u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
    if consts[C_SQUARED] != 0.0:
        w2 = consts[C_OFF] + consts[C_SCALE] * u
        w = math.sqrt(w2) if w2 > 0.0 else 0.0
    else:
        w = consts[C_OFF] + consts[C_SCALE] * u
    wmax = consts[C_WMAX]
    return 0.0 if w < 0.0 else (wmax if w > wmax else w)


@numba.njit(cache=True)
def rotor_step(commands: np.ndarray, armed: bool, vbx: float, vby: float, vbz: float,
               consts: np.ndarray, geometry: np.ndarray, state: np.ndarray,
               wrench: np.ndarray) -> None:
    """Advance the rotor speeds (``state``) by the step whose lag factors are in ``consts``
    and write the body wrench into ``wrench`` (the module docstring's equations);
    ``geometry`` rows: x, y, spin per rotor; v_b: body FLU velocity (m/s)."""
    eu, ed, mu, md = consts[C_EU], consts[C_ED], consts[C_MU], consts[C_MD]
    k, km = consts[C_K], consts[C_KM]
    axial = 1.0 - vbz * consts[C_VLIM_INV] if vbz > 0.0 else 1.0
    if axial < 0.0:
        axial = 0.0
    ftot = tx = ty = tz = 0.0
    sum_abs = sum_spin_abs = h = 0.0
    for i in range(state.shape[1]):
        ref = reference_speed(commands[i], armed, consts)
        w0 = state[S_SPEED, i]
        d0 = w0 - ref
        if d0 < 0.0:
            w1 = ref + d0 * eu
            wm = ref + d0 * mu
        else:
            w1 = ref + d0 * ed
            wm = ref + d0 * md
        state[S_SPEED, i] = w1
        state[S_REF, i] = ref
        t = k * wm * wm * axial
        state[S_THRUST, i] = t
        s = geometry[2, i]
        q = -s * km * t
        state[S_YAW, i] = q
        ftot += t
        tx += geometry[1, i] * t
        ty -= geometry[0, i] * t
        tz += q
        aw = abs(wm)
        sum_abs += aw
        sum_spin_abs += s * aw
        h += s * w1
    cd = consts[C_CD]
    cr = consts[C_CR]
    wrench[W_FX] = -cd * sum_abs * vbx
    wrench[W_FY] = -cd * sum_abs * vby
    wrench[W_FZ] = ftot
    wrench[W_TX] = tx - cr * sum_spin_abs * vbx
    wrench[W_TY] = ty - cr * sum_spin_abs * vby
    wrench[W_TZ] = tz
    wrench[W_H] = consts[C_IR] * h


class Rotors:
    """The rotor set of one airframe; per-rotor speeds, thrusts and the summed wrench.

    The state lives in NumPy arrays that the compiled :func:`rotor_step` updates in place
    (the flight vehicle's compiled step, vehicle/air_step.py, calls it on the same arrays):
    :attr:`speed_rad_s`, :attr:`reference_rad_s`, :attr:`thrust_n` and
    :attr:`yaw_torque_flu_nm` are rows of :attr:`state`."""

    def __init__(self, airframe: FlightAirframe) -> None:
        self.airframe = airframe
        m = airframe.motor
        self.n = len(airframe.rotors)
        self.consts = np.zeros(15)
        c = self.consts
        c[C_K] = m.motor_constant_n_s2_rad2
        c[C_KM] = m.moment_constant_m
        c[C_WMAX] = m.max_speed_rad_s
        c[C_SQUARED] = float(m.command_mapping is CommandMapping.LINEAR_SPEED_SQUARED)
        c[C_OFF] = m.command_offset
        c[C_SCALE] = m.command_scale
        c[C_W_DISARMED] = min(max(m.disarmed_speed_rad_s, 0.0), m.max_speed_rad_s)
        c[C_CD] = m.rotor_drag_coefficient_n_s_rad_m
        c[C_CR] = m.rolling_moment_coefficient_n_s_rad
        c[C_IR] = m.rotor_inertia_kg_m2
        c[C_VLIM_INV] = 1.0 / m.axial_speed_limit_m_s if m.axial_speed_limit_m_s > 0 else 0.0
        self._tau_up = m.time_constant_up_s
        self._tau_down = m.time_constant_down_s
        self.geometry = np.array([[r.position_flu_m[0] for r in airframe.rotors],
                                  [r.position_flu_m[1] for r in airframe.rotors],
                                  [float(int(r.spin)) for r in airframe.rotors]])
        self.state = np.zeros((4, self.n))
        self.wrench = np.zeros(7)
        self.speed_rad_s = self.state[S_SPEED]
        self.reference_rad_s = self.state[S_REF]
        self.thrust_n = self.state[S_THRUST]
        self.yaw_torque_flu_nm = self.state[S_YAW]
        self._commands = np.zeros(self.n)
        self._dt_cached = -1.0
        # load the compiled step now (from numba's cache), not in the first lockstep step
        rotor_step(self._commands, False, 0.0, 0.0, 0.0, c, self.geometry, self.state.copy(),
                   self.wrench.copy())
        self.reset()

    def reset(self) -> None:
        """All rotors stopped (the arrays are kept: views of them stay valid)."""
        self.state[:] = 0.0
        self.wrench[:] = 0.0

    @property
    def force_body_flu_n(self) -> tuple[float, float, float]:
        w = self.wrench
        return (float(w[W_FX]), float(w[W_FY]), float(w[W_FZ]))

    @property
    def torque_body_flu_nm(self) -> tuple[float, float, float]:
        w = self.wrench
        return (float(w[W_TX]), float(w[W_TY]), float(w[W_TZ]))

    @property
    def momentum_z_n_m_s(self) -> float:
        return float(self.wrench[W_H])

    def reference_speed(self, u: float, armed: bool) -> float:
        """Rotor speed reference (rad/s) for one command (clamped to [0, 1])."""
        return reference_speed(float(u), bool(armed), self.consts)

    def consts_for(self, dt_s: float) -> np.ndarray:
        """:attr:`consts` with the lag factors of a step of dt_s (kept while dt_s is)."""
        if dt_s != self._dt_cached:
            c = self.consts
            eu = math.exp(-dt_s / self._tau_up)
            ed = math.exp(-dt_s / self._tau_down)
            # mean of (omega - ref) over the step, relative to its start value
            c[C_EU] = eu
            c[C_ED] = ed
            c[C_MU] = self._tau_up / dt_s * (1.0 - eu)
            c[C_MD] = self._tau_down / dt_s * (1.0 - ed)
            self._dt_cached = dt_s
        return self.consts

    def step(self, dt_s: float, commands, armed: bool, vel_body_flu_m_s=(0.0, 0.0, 0.0)) -> None:
        """Advance the rotor speeds by dt_s and compute thrusts and the body wrench."""
        consts = self.consts_for(dt_s)
        cmds = self._commands
        for i in range(self.n):
            cmds[i] = commands[i]
        vbx, vby, vbz = vel_body_flu_m_s
        rotor_step(cmds, bool(armed), float(vbx), float(vby), float(vbz), consts, self.geometry,
                   self.state, self.wrench)
