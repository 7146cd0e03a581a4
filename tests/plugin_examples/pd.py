"""A PD position controller through the controller interface, and a faulty variant of it.

:class:`PdPosition` asks for the acceleration ``a_ref + kp (p_ref - p) + kd (v_ref - v)``
(ENU), adds gravity, and answers the collective thrust and the roll and pitch that point the
body z axis along that force at the reference yaw (ZYX, ENU/FLU), tilt and thrust clipped to
the vehicle's limits. :class:`Faulty` flies the same until ``after_s`` and then misbehaves as
``mode`` says: ``raise`` (an exception), ``nan`` (a NaN thrust), ``shape`` (two attitude
angles), ``slow`` (``slow_ms`` of sleep in every update).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from quadsil.control.plugin import Command, Controller, Reference, State


@dataclass(frozen=True)
class PdParams:
    kp_xy: float = 1.5
    kd_xy: float = 2.0
    kp_z: float = 4.0
    kd_z: float = 3.0


class PdPosition(Controller):
    """PD on position with thrust and attitude out (module doc)."""

    name = "pd_position"
    Params = PdParams

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        p, v = self.params, self.vehicle
        kp = np.array([p.kp_xy, p.kp_xy, p.kp_z])
        kd = np.array([p.kd_xy, p.kd_xy, p.kd_z])
        acc = ref.acc_enu_m_s2 + kp * (ref.pos_enu_m - state.pos_enu_m) \
            + kd * (ref.vel_enu_m_s - state.vel_enu_m_s)
        g = v.airframe.gravity_m_s2
        force = v.airframe.mass_kg * (acc + np.array([0.0, 0.0, g]))
        force[2] = max(force[2], 0.1 * v.hover_thrust_n)
        horiz = math.hypot(force[0], force[1])
        limit = force[2] * math.tan(v.tilt_max_rad)
        if horiz > limit:  # keep the climb, give up some of the horizontal force
            force[:2] *= limit / horiz
        yaw = ref.yaw_rad
        fx = math.cos(yaw) * force[0] + math.sin(yaw) * force[1]  # in the yaw frame
        fy = -math.sin(yaw) * force[0] + math.cos(yaw) * force[1]
        thrust = float(np.linalg.norm(force))
        roll = math.atan2(-fy, math.hypot(fx, force[2]))
        pitch = math.atan2(fx, force[2])
        thrust = min(max(thrust, v.thrust_min_n), v.thrust_max_n)
        return Command(thrust, (roll, pitch, yaw))


@dataclass(frozen=True)
class FaultyParams(PdParams):
    mode: str = "raise"
    after_s: float = 1.0
    slow_ms: float = 20.0


class Faulty(PdPosition):
    """:class:`PdPosition` that misbehaves from ``after_s`` on (module doc)."""

    name = "faulty"
    Params = FaultyParams

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        command = super().update(t_s, state, ref)
        mode = self.params.mode
        if t_s < self.params.after_s:
            return command
        if mode == "raise":
            raise RuntimeError("injected fault")
        if mode == "nan":
            return Command(math.nan, command.attitude_rad)
        if mode == "shape":
            return Command(command.thrust_n, command.attitude_rad[:2])
        if mode == "slow":
            time.sleep(self.params.slow_ms * 1e-3)
        return command
