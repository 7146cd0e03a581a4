"""LQR position control with feed-forward: a complete quadsil controller in one file.

Each axis of the position (x, y, z, world ENU) is a double integrator e'' = a - a_ref; the
linear-quadratic regulator for weights Q = diag(q_pos, q_vel), R = r gives the feedback
a = a_ref - k_p e - k_d e' (k_p, k_d from the continuous algebraic Riccati equation, solved
once in ``reset``). The desired thrust vector is F = m (a + g e_z) + xi v (the airframe's
translational damping cancelled); F projected on the current body z axis is the thrust, its
direction at the reference's yaw the desired roll and pitch (tilt and thrust clipped to the
vehicle's limits). No observer, no torques: on the paper's model quadsil closes the attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_continuous_are

from quadsil.control.plugin import Command, Controller, Reference, State, VehicleModel


@dataclass(frozen=True)
class LqrParams:
    """LQR weights per axis group (horizontal x, y and vertical z) and feed-forward."""

    q_pos_xy: float = 4.0  # weight of the position error (1/m^2)
    q_vel_xy: float = 1.0  # weight of the velocity error (s^2/m^2)
    q_pos_z: float = 9.0
    q_vel_z: float = 1.0
    r: float = 1.0  # weight of the acceleration command (s^4/m^2)
    feedforward: bool = True  # feed the reference's acceleration forward


def lqr_gains(q_pos: float, q_vel: float, r: float) -> tuple[float, float]:
    """(k_p, k_d) of the LQR of a double integrator with weights diag(q_pos, q_vel), r."""
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    p = solve_continuous_are(a, b, np.diag([q_pos, q_vel]), np.array([[r]]))
    k = (b.T @ p) / r
    return float(k[0, 0]), float(k[0, 1])


def body_z(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The body z axis in world ENU for ZYX Euler angles."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp])


class Lqr(Controller):
    """LQR position control with feed-forward; weights in LqrParams (module doc)."""

    name = "lqr"
    Params = LqrParams

    def reset(self, vehicle: VehicleModel) -> None:
        super().reset(vehicle)
        p = self.params
        kp_xy, kd_xy = lqr_gains(p.q_pos_xy, p.q_vel_xy, p.r)
        kp_z, kd_z = lqr_gains(p.q_pos_z, p.q_vel_z, p.r)
        self.kp = np.array([kp_xy, kp_xy, kp_z])
        self.kd = np.array([kd_xy, kd_xy, kd_z])
        af = vehicle.airframe
        self.drag_n_s_m = np.array([af.xi_x_n_s_m, af.xi_y_n_s_m, af.xi_z_n_s_m])

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        v, af = self.vehicle, self.vehicle.airframe
        acc = -self.kp * (state.pos_enu_m - ref.pos_enu_m)
        acc -= self.kd * (state.vel_enu_m_s - ref.vel_enu_m_s)
        if self.params.feedforward:
            acc += ref.acc_enu_m_s2
        force = af.mass_kg * (acc + np.array([0.0, 0.0, af.gravity_m_s2]))
        force += self.drag_n_s_m * state.vel_enu_m_s
        force[2] = max(force[2], 1e-3 * af.mass_kg * af.gravity_m_s2)  # never thrust down
        horizontal = math.hypot(force[0], force[1])
        if horizontal > force[2] * math.tan(v.tilt_max_rad):  # keep the vertical share
            force[:2] *= force[2] * math.tan(v.tilt_max_rad) / horizontal
        yaw = ref.yaw_rad
        c, s = math.cos(yaw), math.sin(yaw)
        f_fwd = c * force[0] + s * force[1]  # in the frame turned by the yaw
        f_left = -s * force[0] + c * force[1]
        pitch = math.atan2(f_fwd, force[2])
        roll = math.atan2(-f_left, math.hypot(f_fwd, force[2]))
        thrust = max(float(force @ body_z(*state.euler_rad)), 0.1 * force[2])
        thrust = min(max(thrust, v.thrust_min_n), v.thrust_max_n)
        return Command(thrust, (roll, pitch, yaw))
