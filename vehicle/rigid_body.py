"""Quaternion 6-DOF rigid body in world ENU / body FLU, integrated with fixed-step RK4.

State: position p and velocity v in world ENU (m, m/s), attitude quaternion q = (w, x, y, z)
rotating body FLU into world ENU, body rates w in FLU (rad/s). The physics of eq. (1):

    dp/dt = v
    m dv/dt = R(q) F_b - xi_lin * v + m (0, 0, -g) + m a_ext
    dq/dt = q * (0, w) / 2
    I dw/dt = tau_b - w x (I w) - w x (0, 0, h) - xi_ang * w

with F_b the body force, xi_lin the paper's xi_x, xi_y, xi_z, tau_b the body torque,
h = I_r sum(spin_i omega_i) the rotors' angular momentum (the gyroscopic term) and xi_ang
the angular damping. F_b, a_ext, tau_b and h are held over a step; drag, damping and the
gyroscopic and Euler terms are evaluated at every stage; q is renormalised every step.
:meth:`RigidBody.step_with_wrench` adds a state-dependent wrench (ground contact) at every
stage (the readable reference of the compiled ground contact step,
``quadsil.vehicle.ground.rk4_contact_step``). The state is a list of plain floats; the free
step runs compiled (:func:`rk4_free_step`, numba, bit for bit its interpreted source).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np

#: Indices into :attr:`RigidBody.x`.
PX, PY, PZ, VX, VY, VZ, QW, QX, QY, QZ, WX, WY, WZ = range(13)


@dataclass
class RigidBodyState:
    """A copy of the rigid-body state in named arrays (ENU / FLU)."""

    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    q_enu_flu: np.ndarray  # (w, x, y, z), body FLU -> world ENU
    rate_flu_rad_s: np.ndarray


def rotate_body_to_world(q: tuple[float, float, float, float] | list[float], v) -> tuple:
    """R(q) v for a unit quaternion (w, x, y, z) and a 3-vector, as a tuple."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def rotate_world_to_body(q: tuple[float, float, float, float] | list[float], v) -> tuple:
    """R(q)^T v: a world ENU vector expressed in body FLU."""
    w, x, y, z = q
    vx, vy, vz = v
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
        2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
        2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


class RigidBody:
    """The 6-DOF body. ``x`` is the state list (see the index constants above)."""

    def __init__(
        self,
        mass_kg: float,
        inertia_kg_m2: tuple[float, float, float],
        linear_drag_n_s_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        angular_damping_n_m_s_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
        gravity_m_s2: float = 9.80665,
    ) -> None:
        if mass_kg <= 0 or min(inertia_kg_m2) <= 0:
            raise ValueError("mass and inertia must be positive")
        self.mass_kg = float(mass_kg)
        self.inertia_kg_m2 = tuple(float(i) for i in inertia_kg_m2)
        self.gravity_m_s2 = float(gravity_m_s2)
        self._inv_m = 1.0 / self.mass_kg
        self._dlin = tuple(d / self.mass_kg for d in linear_drag_n_s_m)  # 1/s
        ix, iy, iz = self.inertia_kg_m2
        self._inv_i = (1.0 / ix, 1.0 / iy, 1.0 / iz)
        self._i_diff = (iz - iy, ix - iz, iy - ix)
        self._dang = tuple(float(d) for d in angular_damping_n_m_s_rad)
        #: what :func:`rk4_free_step` (and the compiled air and contact steps) read: 1/m,
        #: drag/m, 1/I, the Euler terms, damping
        self.consts = np.array((self._inv_m, *self._dlin, *self._inv_i, *self._i_diff,
                                 *self._dang))
        # load the compiled step now (from numba's cache), not in the first lockstep step
        rk4_free_step(*(1.0,) * 13, *(0.0,) * 10, 1.0, self.consts)
        self.x: list[float] = [0.0] * 13
        self.x[QW] = 1.0
        #: Mean world acceleration over the last step (m/s^2, ENU); what an IMU integrates.
        self.accel_enu_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ state access
    def set_state(
        self,
        pos_enu_m=(0.0, 0.0, 0.0),
        vel_enu_m_s=(0.0, 0.0, 0.0),
        q_enu_flu=(1.0, 0.0, 0.0, 0.0),
        rate_flu_rad_s=(0.0, 0.0, 0.0),
    ) -> None:
        """Set the full state (the quaternion is normalised)."""
        qw, qx, qy, qz = (float(c) for c in q_enu_flu)
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self.x = [
            *(float(c) for c in pos_enu_m),
            *(float(c) for c in vel_enu_m_s),
            qw / n,
            qx / n,
            qy / n,
            qz / n,
            *(float(c) for c in rate_flu_rad_s),
        ]
        self.accel_enu_m_s2 = (0.0, 0.0, 0.0)

    def state(self) -> RigidBodyState:
        """A copy of the state as arrays."""
        x = self.x
        return RigidBodyState(
            pos_enu_m=np.array(x[0:3]),
            vel_enu_m_s=np.array(x[3:6]),
            q_enu_flu=np.array(x[6:10]),
            rate_flu_rad_s=np.array(x[10:13]),
        )

    # ------------------------------------------------------------------ dynamics
    def derivative(self, s, f_body, a_ext, tau_body, h_rotor_z: float) -> tuple:
        """d/dt of the state list ``s`` under held inputs (see the module docstring)."""
        _, _, _, vx, vy, vz, w, x, y, z, p, q, r = s
        fx, fy, fz = f_body
        im = self._inv_m
        dx, dy, dz = self._dlin
        # R(q) f_body / m
        ax = (1 - 2 * (y * y + z * z)) * fx + 2 * (x * y - w * z) * fy + 2 * (x * z + w * y) * fz
        ay = 2 * (x * y + w * z) * fx + (1 - 2 * (x * x + z * z)) * fy + 2 * (y * z - w * x) * fz
        az = 2 * (x * z - w * y) * fx + 2 * (y * z + w * x) * fy + (1 - 2 * (x * x + y * y)) * fz
        ax = ax * im + a_ext[0] - dx * vx
        ay = ay * im + a_ext[1] - dy * vy
        az = az * im + a_ext[2] - dz * vz - self.gravity_m_s2
        tx, ty, tz = tau_body
        iix, iiy, iiz = self._inv_i
        d1, d2, d3 = self._i_diff
        ex, ey, ez = self._dang
        h = h_rotor_z
        return (
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            -0.5 * (x * p + y * q + z * r),
            0.5 * (w * p + y * r - z * q),
            0.5 * (w * q + z * p - x * r),
            0.5 * (w * r + x * q - y * p),
            (tx - d1 * q * r - h * q - ex * p) * iix,
            (ty - d2 * r * p + h * p - ey * q) * iiy,
            (tz - d3 * p * q - ez * r) * iiz,
        )

    def step(self, dt_s: float, f_body, a_ext, tau_body, h_rotor_z: float = 0.0) -> None:
        """Advance one fixed RK4 step of dt_s seconds with the inputs held.

        The same equations as :meth:`derivative`, written out on scalars in the compiled
        :func:`rk4_free_step` (no lists, no calls per stage): the hot path of every HIL step.
        """
        fx, fy, fz = f_body
        tx, ty, tz = tau_body
        r = rk4_free_step(*self.x, fx, fy, fz, a_ext[0], a_ext[1],
                          a_ext[2] - self.gravity_m_s2, tx, ty, tz, h_rotor_z, dt_s,
                          self.consts)  # fmt: skip
        self.x = list(r[:13])
        self.accel_enu_m_s2 = r[13:]

    def step_reference(self, dt_s: float, f_body, a_ext, tau_body, h_rotor_z: float = 0.0) -> None:
        """The same RK4 step written generically over :meth:`derivative` (kept as the
        readable reference that the unrolled :meth:`step` is tested against)."""
        s0 = self.x
        deriv = self.derivative
        self.x = _rk4(s0, lambda s: deriv(s, f_body, a_ext, tau_body, h_rotor_z), dt_s)
        inv_dt = 1.0 / dt_s
        s = self.x
        self.accel_enu_m_s2 = (
            (s[3] - s0[3]) * inv_dt,
            (s[4] - s0[4]) * inv_dt,
            (s[5] - s0[5]) * inv_dt,
        )

    def step_with_wrench(
        self,
        dt_s: float,
        f_body,
        a_ext,
        tau_body,
        h_rotor_z: float,
        wrench: Callable[[list[float]], tuple[float, float, float, float, float, float]],
        substeps: int = 1,
        between: Callable[[list[float]], None] | None = None,
    ) -> None:
        """Advance dt_s in ``substeps`` RK4 steps with an extra state-dependent wrench.

        ``wrench(s)`` gives (world ENU acceleration (m/s^2), body FLU torque (N m)) at state s
        and is evaluated at every RK4 stage (ground contact: its force depends on the
        position and velocity of the feet); ``between(x)`` runs after each sub-step.
        :attr:`accel_enu_m_s2` is the mean over the whole dt_s, which is what an IMU
        integrating over the step measures (contact force included).
        """
        x0 = self.x
        v0x, v0y, v0z = x0[3], x0[4], x0[5]
        ax, ay, az = a_ext
        tx, ty, tz = tau_body
        deriv = self.derivative

        def f(s):
            cx, cy, cz, ux, uy, uz = wrench(s)
            return deriv(s, f_body, (ax + cx, ay + cy, az + cz), (tx + ux, ty + uy, tz + uz),
                         h_rotor_z)

        h = dt_s / substeps
        for _ in range(substeps):
            self.x = _rk4(self.x, f, h)
            if between is not None:
                between(self.x)
        inv_dt = 1.0 / dt_s
        x = self.x
        self.accel_enu_m_s2 = ((x[3] - v0x) * inv_dt, (x[4] - v0y) * inv_dt,
                               (x[5] - v0z) * inv_dt)


def _rk4(s0: list[float], f: Callable[[list[float]], tuple], h: float) -> list[float]:
    """One classical RK4 step of ds/dt = f(s), quaternion (indices 6-9) renormalised."""
    k1 = f(s0)
    hd = 0.5 * h
    k2 = f([a + hd * b for a, b in zip(s0, k1)])
    k3 = f([a + hd * b for a, b in zip(s0, k2)])
    k4 = f([a + h * b for a, b in zip(s0, k3)])
    c = h / 6.0
    s = [a + c * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s0, k1, k2, k3, k4)]
    n = 1.0 / math.sqrt(s[6] * s[6] + s[7] * s[7] + s[8] * s[8] + s[9] * s[9])
    s[6] *= n
    s[7] *= n
    s[8] *= n
    s[9] *= n
    return s


@numba.njit(cache=True)
def rk4_free_step(px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, fx, fy, fz, gx, gy, gz,
                  tx, ty, tz, h, dt_s, consts):  # fmt: skip
    """One RK4 step of :meth:`RigidBody.derivative`'s equations on scalars: the 13 states,
    the body force, the external plus gravity acceleration (g*), the body torque, the rotor
    momentum h, the step and ``RigidBody.consts``; returns the 13 new states (quaternion
    renormalised) and the mean world acceleration over the step."""
    im, cx, cy, cz, iix, iiy, iiz, d1, d2, d3, ex, ey, ez = (
        consts[0], consts[1], consts[2], consts[3], consts[4], consts[5], consts[6],
        consts[7], consts[8], consts[9], consts[10], consts[11], consts[12])  # fmt: skip

    def f(vx, vy, vz, w, x, y, z, p, q, r):
        return (
            ((1 - 2 * (y * y + z * z)) * fx + 2 * (x * y - w * z) * fy
             + 2 * (x * z + w * y) * fz) * im + gx - cx * vx,
            (2 * (x * y + w * z) * fx + (1 - 2 * (x * x + z * z)) * fy
             + 2 * (y * z - w * x) * fz) * im + gy - cy * vy,
            (2 * (x * z - w * y) * fx + 2 * (y * z + w * x) * fy
             + (1 - 2 * (x * x + y * y)) * fz) * im + gz - cz * vz,
            -0.5 * (x * p + y * q + z * r),
            0.5 * (w * p + y * r - z * q),
            0.5 * (w * q + z * p - x * r),
            0.5 * (w * r + x * q - y * p),
            (tx - d1 * q * r - h * q - ex * p) * iix,
            (ty - d2 * r * p + h * p - ey * q) * iiy,
            (tz - d3 * p * q - ez * r) * iiz,
        )

    a1x, a1y, a1z, b1w, b1x, b1y, b1z, c1x, c1y, c1z = f(vx, vy, vz, qw, qx, qy, qz,
                                                        wx, wy, wz)
    k = 0.5 * dt_s
    v2x, v2y, v2z = vx + k * a1x, vy + k * a1y, vz + k * a1z
    a2x, a2y, a2z, b2w, b2x, b2y, b2z, c2x, c2y, c2z = f(
        v2x, v2y, v2z, qw + k * b1w, qx + k * b1x, qy + k * b1y, qz + k * b1z,
        wx + k * c1x, wy + k * c1y, wz + k * c1z,
    )
    v3x, v3y, v3z = vx + k * a2x, vy + k * a2y, vz + k * a2z
    a3x, a3y, a3z, b3w, b3x, b3y, b3z, c3x, c3y, c3z = f(
        v3x, v3y, v3z, qw + k * b2w, qx + k * b2x, qy + k * b2y, qz + k * b2z,
        wx + k * c2x, wy + k * c2y, wz + k * c2z,
    )
    k = dt_s
    v4x, v4y, v4z = vx + k * a3x, vy + k * a3y, vz + k * a3z
    a4x, a4y, a4z, b4w, b4x, b4y, b4z, c4x, c4y, c4z = f(
        v4x, v4y, v4z, qw + k * b3w, qx + k * b3x, qy + k * b3y, qz + k * b3z,
        wx + k * c3x, wy + k * c3y, wz + k * c3z,
    )
    c = dt_s / 6.0
    nvx = vx + c * (a1x + 2.0 * (a2x + a3x) + a4x)
    nvy = vy + c * (a1y + 2.0 * (a2y + a3y) + a4y)
    nvz = vz + c * (a1z + 2.0 * (a2z + a3z) + a4z)
    nqw = qw + c * (b1w + 2.0 * (b2w + b3w) + b4w)
    nqx = qx + c * (b1x + 2.0 * (b2x + b3x) + b4x)
    nqy = qy + c * (b1y + 2.0 * (b2y + b3y) + b4y)
    nqz = qz + c * (b1z + 2.0 * (b2z + b3z) + b4z)
    n = 1.0 / math.sqrt(nqw * nqw + nqx * nqx + nqy * nqy + nqz * nqz)
    inv_dt = 1.0 / dt_s
    return (
        px + c * (vx + 2.0 * (v2x + v3x) + v4x),
        py + c * (vy + 2.0 * (v2y + v3y) + v4y),
        pz + c * (vz + 2.0 * (v2z + v3z) + v4z),
        nvx,
        nvy,
        nvz,
        nqw * n,
        nqx * n,
        nqy * n,
        nqz * n,
        wx + c * (c1x + 2.0 * (c2x + c3x) + c4x),
        wy + c * (c1y + 2.0 * (c2y + c3y) + c4y),
        wz + c * (c1z + 2.0 * (c2z + c3z) + c4z),
        (nvx - vx) * inv_dt,
        (nvy - vy) * inv_dt,
        (nvz - vz) * inv_dt,
    )
