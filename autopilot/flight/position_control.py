"""Multicopter position control, as PX4's ``PositionControl``
(src/modules/mc_pos_control/PositionControl/PositionControl.cpp), plus the hover-thrust
estimator (src/modules/mc_hover_thrust_estimator, zero-order EKF) and a setpoint smoother
standing in for PX4's jerk-limited trajectory generator in the auto modes. NED, SI.

Cascade: position P -> velocity setpoint (+ feed-forward, limited) -> velocity PID ->
acceleration setpoint (+ feed-forward) -> thrust vector: the tilt follows the horizontal
acceleration against gravity (limited to MPC_TILTMAX_AIR), the vertical thrust is
acc_z * hover/g - hover, vertical thrust has priority over horizontal (MPC_THR_XY_MARG),
and the integrators have PX4's anti-reset-windup. The thrust vector and a yaw give the
attitude setpoint (PX4's ``bodyzToAttitude``). Defaults: PX4 MPC_* defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadsil.model.quaternion import (
    Quat,
    Vec3,
)

G = 9.80665


def _nan(v: float) -> bool:
    return v != v


@dataclass
class PositionGains:
    xy_p: float = 0.95  # MPC_XY_P
    z_p: float = 1.0  # MPC_Z_P
    xy_vel_p: float = 1.8  # MPC_XY_VEL_P_ACC
    xy_vel_i: float = 0.4  # MPC_XY_VEL_I_ACC
    xy_vel_d: float = 0.2  # MPC_XY_VEL_D_ACC
    z_vel_p: float = 4.0  # MPC_Z_VEL_P_ACC
    z_vel_i: float = 2.0  # MPC_Z_VEL_I_ACC
    z_vel_d: float = 0.0  # MPC_Z_VEL_D_ACC
    xy_vel_max: float = 12.0  # MPC_XY_VEL_MAX
    z_vel_max_up: float = 3.0  # MPC_Z_VEL_MAX_UP
    z_vel_max_dn: float = 1.5  # MPC_Z_VEL_MAX_DN
    tilt_max_rad: float = math.radians(45.0)  # MPC_TILTMAX_AIR
    thr_min: float = 0.12  # MPC_THR_MIN
    thr_max: float = 1.0  # MPC_THR_MAX
    thr_xy_margin: float = 0.3  # MPC_THR_XY_MARG


@dataclass
class PositionSetpoint:
    """NaN components are unset (as PX4's trajectory_setpoint)."""

    pos: list
    vel: list
    acc: list
    yaw: float = float("nan")
    yawspeed: float = float("nan")


def empty_setpoint() -> PositionSetpoint:
    n = float("nan")
    return PositionSetpoint([n, n, n], [n, n, n], [n, n, n])


def body_z_to_attitude(body_z: Vec3, yaw: float) -> Quat:
    """Attitude with body z ``body_z`` (unit, NED) and heading ``yaw`` (PX4 bodyzToAttitude)."""
    bz = body_z
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    bx = (
        yc[1] * bz[2] - yc[2] * bz[1],
        yc[2] * bz[0] - yc[0] * bz[2],
        yc[0] * bz[1] - yc[1] * bz[0],
    )
    if bz[2] < 0.0:
        bx = (-bx[0], -bx[1], -bx[2])
    n = math.sqrt(bx[0] ** 2 + bx[1] ** 2 + bx[2] ** 2)
    bx = (1.0, 0.0, 0.0) if n < 1e-6 else (bx[0] / n, bx[1] / n, bx[2] / n)
    by = (
        bz[1] * bx[2] - bz[2] * bx[1],
        bz[2] * bx[0] - bz[0] * bx[2],
        bz[0] * bx[1] - bz[1] * bx[0],
    )
    # rotation matrix columns bx, by, bz -> quaternion (Shepperd)
    r00, r01, r02 = bx[0], by[0], bz[0]
    r10, r11, r12 = bx[1], by[1], bz[1]
    r20, r21, r22 = bx[2], by[2], bz[2]
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


class PositionControl:
    def __init__(self, gains: PositionGains | None = None, hover_thrust: float = 0.5) -> None:
        self.gains = gains or PositionGains()
        self.hover_thrust = hover_thrust
        self.vel_int = [0.0, 0.0, 0.0]
        self.vel_sp: Vec3 = (0.0, 0.0, 0.0)
        self.acc_sp: Vec3 = (0.0, 0.0, 0.0)
        self.thr_sp: Vec3 = (0.0, 0.0, -hover_thrust)
        self._last_vel: Vec3 | None = None
        self._vel_dot = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self.vel_int = [0.0, 0.0, 0.0]
        self._last_vel = None
        self._vel_dot = [0.0, 0.0, 0.0]

    def set_hover_thrust(self, h: float) -> None:
        """Change the hover thrust keeping the thrust output continuous (PX4 updateHoverThrust)."""
        h = min(0.9, max(0.05, h))
        prev = self.hover_thrust
        self.vel_int[2] += (self.acc_sp[2] - G) * prev / h + G - self.acc_sp[2]
        self.hover_thrust = h

    def update(self, sp: PositionSetpoint, pos: Vec3, vel: Vec3, dt: float) -> tuple[Vec3, float]:
        """One control step: the desired body z axis (unit, NED) and collective thrust 0..1."""
        g = self.gains
        # velocity derivative (for the D term), low-passed at ~5 Hz
        if self._last_vel is not None and dt > 0:
            a = dt / (dt + 1.0 / (2 * math.pi * 5.0))
            for i in range(3):
                self._vel_dot[i] += a * ((vel[i] - self._last_vel[i]) / dt - self._vel_dot[i])
        self._last_vel = vel

        # --- position P -> velocity setpoint
        vsp = [0.0, 0.0, 0.0]
        kp = (g.xy_p, g.xy_p, g.z_p)
        for i in range(3):
            ff = sp.vel[i]
            ff = 0.0 if _nan(ff) else ff
            p = sp.pos[i]
            vsp[i] = ff + (kp[i] * (p - pos[i]) if not _nan(p) else 0.0)
            if _nan(p) and _nan(sp.vel[i]):
                vsp[i] = float("nan")  # acceleration-only axis
        # limit horizontal speed (direction kept) and vertical speed
        if not (_nan(vsp[0]) or _nan(vsp[1])):
            vh = math.hypot(vsp[0], vsp[1])
            if vh > g.xy_vel_max:
                s = g.xy_vel_max / vh
                vsp[0] *= s
                vsp[1] *= s
        if not _nan(vsp[2]):
            vsp[2] = max(-g.z_vel_max_up, min(g.z_vel_max_dn, vsp[2]))
        self.vel_sp = (vsp[0], vsp[1], vsp[2])

        # --- velocity PID -> acceleration setpoint
        kv = (g.xy_vel_p, g.xy_vel_p, g.z_vel_p)
        kd = (g.xy_vel_d, g.xy_vel_d, g.z_vel_d)
        ki = (g.xy_vel_i, g.xy_vel_i, g.z_vel_i)
        verr = [0.0, 0.0, 0.0]
        acc = [0.0, 0.0, 0.0]
        for i in range(3):
            aff = sp.acc[i]
            aff = 0.0 if _nan(aff) else aff
            if _nan(vsp[i]):
                acc[i] = aff
                verr[i] = 0.0
            else:
                verr[i] = vsp[i] - vel[i]
                acc[i] = aff + kv[i] * verr[i] + self.vel_int[i] - kd[i] * self._vel_dot[i]
        self.acc_sp = (acc[0], acc[1], acc[2])

        # --- acceleration -> thrust vector
        h = self.hover_thrust
        bz = (-acc[0], -acc[1], G)
        n = math.sqrt(bz[0] ** 2 + bz[1] ** 2 + bz[2] ** 2)
        bz = (bz[0] / n, bz[1] / n, bz[2] / n)
        # limit tilt from vertical
        cos_t = bz[2]
        if cos_t < math.cos(g.tilt_max_rad):
            hor = math.hypot(bz[0], bz[1])
            s = math.sin(g.tilt_max_rad) / hor
            bz = (bz[0] * s, bz[1] * s, math.cos(g.tilt_max_rad))
        thr_ned_z = acc[2] * (h / G) - h
        collective = min(thr_ned_z, -g.thr_min) / bz[2]
        thr = [bz[0] * collective, bz[1] * collective, bz[2] * collective]

        # vertical anti-windup: stop integrating into the limits
        if (thr[2] >= -g.thr_min and verr[2] >= 0.0) or (thr[2] <= -g.thr_max and verr[2] <= 0.0):
            verr[2] = 0.0
        # vertical thrust saturation, then horizontal with margin priority to vertical
        thr[2] = max(-g.thr_max, min(-g.thr_min, thr[2]))
        thr_max_sq = g.thr_max * g.thr_max
        thr_z_sq = thr[2] * thr[2]
        thr_xy_sq_max = max(0.0, thr_max_sq - thr_z_sq)
        margin = min(g.thr_xy_margin, g.thr_max)  # guarantee some horizontal authority
        if thr_xy_sq_max < margin * margin and thr_z_sq > 0:
            thr_xy_sq_max = margin * margin
            thr[2] = -math.sqrt(max(0.0, thr_max_sq - thr_xy_sq_max))
        thr_xy = math.hypot(thr[0], thr[1])
        lim_xy = math.sqrt(thr_xy_sq_max)
        if thr_xy > lim_xy and thr_xy > 0:
            s = lim_xy / thr_xy
            thr[0] *= s
            thr[1] *= s
        # horizontal anti-reset-windup (tracking of the produced acceleration)
        acc_prod = (thr[0] * G / h, thr[1] * G / h)
        if acc[0] ** 2 + acc[1] ** 2 > acc_prod[0] ** 2 + acc_prod[1] ** 2 and g.xy_vel_p > 0:
            arw = 2.0 / g.xy_vel_p
            verr[0] -= arw * (acc[0] - acc_prod[0])
            verr[1] -= arw * (acc[1] - acc_prod[1])
        for i in range(3):
            if not _nan(vsp[i]):
                self.vel_int[i] += verr[i] * ki[i] * dt
        self.vel_int[2] = max(-G, min(G, self.vel_int[2]))
        self.thr_sp = (thr[0], thr[1], thr[2])

        # --- attitude setpoint
        tn = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
        body_z = (-thr[0] / tn, -thr[1] / tn, -thr[2] / tn) if tn > 1e-6 else (0.0, 0.0, 1.0)
        return body_z, tn


class HoverThrustEstimator:
    """Zero-order hover-thrust Kalman filter (PX4 mc_hover_thrust_estimator,
    ZeroOrderHoverThrustEkf): vertical acceleration a_z(NED) = g - g * T / T_hover."""

    def __init__(self, hover: float = 0.5, noise: float = 0.0036, acc_var: float = 5.0) -> None:
        self.hover = hover
        self.var = 0.01
        self.noise = noise  # MPC_HTE_HT_NOISE (per s)
        self.acc_var = acc_var

    def update(self, thrust: float, acc_z_ned: float, dt: float) -> float:
        if thrust < 0.05 or not math.isfinite(acc_z_ned):
            return self.hover
        self.var += (self.noise**2) * dt
        h = self.hover
        pred = G - G * thrust / h
        H = G * thrust / (h * h)
        s = H * self.var * H + self.acc_var
        innov = acc_z_ned - pred
        if innov * innov / s > 9.0:  # 3 sigma gate
            innov = math.copysign(3.0 * math.sqrt(s), innov)
        k = self.var * H / s
        self.hover = min(0.9, max(0.1, h + k * innov))
        self.var = max(1e-8, (1.0 - k * H) * self.var)
        return self.hover


@dataclass
class SmootherLimits:
    xy_vel: float = 5.0  # MPC_XY_CRUISE
    z_vel_up: float = 3.0  # MPC_Z_V_AUTO_UP
    z_vel_dn: float = 1.5  # MPC_Z_V_AUTO_DN
    xy_acc: float = 3.0  # MPC_ACC_HOR
    z_acc: float = 3.0  # MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX


class SetpointSmoother:
    """Moves a reference point towards a target with speed and acceleration limits
    (a second-order stand-in for PX4's jerk-limited auto trajectories)."""

    def __init__(self) -> None:
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]

    def reset(self, pos: Vec3, vel: Vec3 = (0.0, 0.0, 0.0)) -> None:
        self.pos = list(pos)
        self.vel = list(vel)

    def step(self, target: Vec3, lim: SmootherLimits, dt: float) -> None:
        p, v = self.pos, self.vel
        # horizontal: braking profile towards the target
        dx, dy = target[0] - p[0], target[1] - p[1]
        d = math.hypot(dx, dy)
        if d > 1e-4:
            s = min(lim.xy_vel, math.sqrt(2.0 * 0.7 * lim.xy_acc * d), 1.5 * d / max(dt, 1e-3))
            vdx, vdy = dx / d * s, dy / d * s
        else:
            vdx = vdy = 0.0
        ax, ay = (vdx - v[0]) / dt, (vdy - v[1]) / dt
        an = math.hypot(ax, ay)
        if an > lim.xy_acc:
            ax, ay = ax / an * lim.xy_acc, ay / an * lim.xy_acc
        v[0] += ax * dt
        v[1] += ay * dt
        # vertical
        dz = target[2] - p[2]
        vmax = lim.z_vel_dn if dz > 0 else lim.z_vel_up
        s = min(vmax, math.sqrt(2.0 * 0.7 * lim.z_acc * abs(dz)), 1.5 * abs(dz) / max(dt, 1e-3))
        vdz = math.copysign(s, dz)
        az = max(-lim.z_acc, min(lim.z_acc, (vdz - v[2]) / dt))
        v[2] += az * dt
        for i in range(3):
            p[i] += v[i] * dt
        if d < 1e-3 and abs(dz) < 1e-3 and abs(v[0]) + abs(v[1]) + abs(v[2]) < 1e-2:
            p[0], p[1], p[2] = target
            v[0] = v[1] = v[2] = 0.0
