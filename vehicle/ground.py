"""Ground contact and crash detection for the 6-DOF body: compliant feet on a flat ground.

The ground is the plane z = ``height_m`` (world ENU); the feet (one under each rotor arm by
default) lie in the body plane z = 0, so a vehicle at rest stands level at z = height_m.

* Normal force per foot (penalty / Kelvin-Voigt contact, as Gazebo's ODE soft contact):
  N = k d - c dz/dt >= 0, preloaded so that the full weight compresses each foot by
  ``static_sag_m``; critically damped on compression (``damping_ratio``), damped by
  ``rebound_damping_ratio`` on extension.
* Friction per foot: a spring-damper anchored where the foot touched, limited to the Coulomb
  cone |F_t| <= mu N (static friction without creep; the anchor slides at the limit).
* The wrench is evaluated at every RK4 stage in sub-steps of at most ``max_substep_s``, the
  anchors moved after each: compiled (:func:`rk4_contact_step`, bit for bit
  ``RigidBody.step_with_wrench`` over :meth:`Ground.wrench`, its readable reference); far from
  the ground the plain RK4 step runs.
* Rest: a landed body slower than ``rest_speed_m_s`` / ``rest_rate_rad_s`` for
  ``rest_time_s`` is frozen until the applied wrench changes by a fraction of the weight.
* Crashes (the body then stays put until reset): HARD_IMPACT (touchdown faster than
  ``crash_speed_m_s``), FLIPPED (tilt above ``max_tilt_deg`` on the ground), DIVERGED.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.vehicle.rigid_body import PX, PY, PZ, QW, QX, QY, QZ, VX, VY, VZ, RigidBody


@numba.njit(cache=True)
def gear_may_touch(pz: float, vz: float, wx: float, wy: float, wz: float, reach_m: float,
                   z_touch_m: float, dt_s: float) -> bool:
    """True if a foot of an airborne body may touch the ground within dt_s (its lowest
    possible point: the reach of the feet below the centre, moving at the body's speeds)."""
    gap = pz - reach_m - z_touch_m
    return gap < 0.05 + 2.0 * dt_s * (abs(vz) + reach_m * (abs(wx) + abs(wy) + abs(wz)))


@numba.njit(cache=True)
def state_diverged(px: float, py: float, pz: float, vx: float, vy: float, vz: float,
                   qw: float, wx: float, wy: float, wz: float, max_distance_m: float) -> bool:
    """True if the state is not finite or beyond ``max_distance_m`` on an axis."""
    return not (abs(px) < max_distance_m and abs(py) < max_distance_m
                and abs(pz) < max_distance_m and math.isfinite(qw + wx + wy + wz)
                and math.isfinite(vx + vy + vz))


@numba.njit(cache=True)
def lowest_foot_m(qw: float, qx: float, qy: float, qz: float, feet: np.ndarray) -> float:
    """World z of the lowest foot relative to the centre of mass (``feet``: rows x, y, z
    in body FLU, one column per foot)."""
    r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
    lowest = math.inf
    for i in range(feet.shape[1]):
        z = r20 * feet[0, i] + r21 * feet[1, i] + r22 * feet[2, i]
        if z < lowest:
            lowest = z
    return lowest


@numba.njit(cache=True)
def contact_wrench(px: float, py: float, pz: float, vx: float, vy: float, vz: float, w: float,
                   x: float, y: float, z: float, p: float, q: float, r: float,
                   feet: np.ndarray, anchor_xy: np.ndarray, anchored: np.ndarray,
                   gp: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """The feet's contact at one state: (world ENU acceleration (m/s^2), body FLU torque
    (N m)) of the normal and friction forces (module doc). ``feet``: rows x, y, z in body FLU,
    a column per foot; ``anchor_xy``/``anchored``: each foot's friction anchor; ``gp``:
    :meth:`Ground.contact_params`."""
    k, c, c_up, mu, z_touch, im = gp[0], gp[1], gp[2], gp[3], gp[4], gp[5]
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    wx = r00 * p + r01 * q + r02 * r  # body rate in world axes
    wy = r10 * p + r11 * q + r12 * r
    wz = r20 * p + r21 * q + r22 * r
    fx = fy = fz = tx = ty = tz = 0.0
    for i in range(feet.shape[1]):
        bx, by, bz = feet[0, i], feet[1, i], feet[2, i]
        oz = r20 * bx + r21 * by + r22 * bz
        d = z_touch - pz - oz
        if d <= 0.0:
            continue
        ox = r00 * bx + r01 * by + r02 * bz
        oy = r10 * bx + r11 * by + r12 * bz
        uz = vz + wx * oy - wy * ox  # foot velocity v + w x o
        n = k * d - (c if uz < 0.0 else c_up) * uz
        if n <= 0.0:
            continue
        ux = vx + wy * oz - wz * oy
        uy = vy + wz * ox - wx * oz
        if not anchored[i]:
            gx = -c * ux
            gy = -c * uy
        else:
            gx = -k * (px + ox - anchor_xy[i, 0]) - c * ux
            gy = -k * (py + oy - anchor_xy[i, 1]) - c * uy
        g2 = gx * gx + gy * gy
        lim = mu * n
        if g2 > lim * lim:
            sc = lim / math.sqrt(g2)
            gx *= sc
            gy *= sc
        fx += gx
        fy += gy
        fz += n
        tx += oy * n - oz * gy
        ty += oz * gx - ox * n
        tz += ox * gy - oy * gx
    return (
        fx * im,
        fy * im,
        fz * im,
        r00 * tx + r10 * ty + r20 * tz,
        r01 * tx + r11 * ty + r21 * tz,
        r02 * tx + r12 * ty + r22 * tz,
    )


@numba.njit(cache=True)
def anchor_feet(s: np.ndarray, feet: np.ndarray, anchor_xy: np.ndarray, anchored: np.ndarray,
                gp: np.ndarray, reset: bool) -> None:
    """Anchor the feet that touch at state ``s`` where they are (``reset``) or, for a foot
    already anchored, drag its anchor along while the friction cone is exceeded; a foot off
    the ground loses its anchor."""
    px, py, pz, vz = s[0], s[1], s[2], s[5]
    w, x, y, z, p, q, r = s[6], s[7], s[8], s[9], s[10], s[11], s[12]
    k, c, c_up, mu, z_touch = gp[0], gp[1], gp[2], gp[3], gp[4]
    r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    wx, wy = r00 * p + r01 * q + r02 * r, r10 * p + r11 * q + r12 * r
    for i in range(feet.shape[1]):
        bx, by, bz = feet[0, i], feet[1, i], feet[2, i]
        d = z_touch - pz - (r20 * bx + r21 * by + r22 * bz)
        if d <= 0.0:
            anchored[i] = False
            continue
        ox = r00 * bx + r01 * by + r02 * bz
        oy = r10 * bx + r11 * by + r12 * bz
        if reset or not anchored[i]:
            anchor_xy[i, 0] = px + ox
            anchor_xy[i, 1] = py + oy
            anchored[i] = True
            continue
        ex, ey = px + ox - anchor_xy[i, 0], py + oy - anchor_xy[i, 1]
        e = math.sqrt(ex * ex + ey * ey)
        uz = vz + wx * oy - wy * ox
        n = k * d - (c if uz < 0.0 else c_up) * uz
        lim = mu * max(0.0, n) / k  # spring deflection the friction cone allows
        if e > lim:
            sc = lim / e
            anchor_xy[i, 0] = px + ox - ex * sc
            anchor_xy[i, 1] = py + oy - ey * sc


@numba.njit(cache=True)
def _contact_rates(s: np.ndarray, fb: np.ndarray, consts: np.ndarray, g: float,
                   feet: np.ndarray, anchor_xy: np.ndarray, anchored: np.ndarray,
                   gp: np.ndarray, out: np.ndarray) -> None:
    """d/dt of ``s`` as :meth:`RigidBody.derivative` with the contact wrench added to the
    held inputs ``fb`` (body force, external acceleration, body torque, rotor momentum)."""
    cx, cy, cz, ux, uy, uz = contact_wrench(s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7],
                                            s[8], s[9], s[10], s[11], s[12], feet, anchor_xy,
                                            anchored, gp)
    vx, vy, vz, w, x, y, z, p, q, r = s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12]
    fx, fy, fz = fb[0], fb[1], fb[2]
    im, dx, dy, dz = consts[0], consts[1], consts[2], consts[3]
    ax = (1 - 2 * (y * y + z * z)) * fx + 2 * (x * y - w * z) * fy + 2 * (x * z + w * y) * fz
    ay = 2 * (x * y + w * z) * fx + (1 - 2 * (x * x + z * z)) * fy + 2 * (y * z - w * x) * fz
    az = 2 * (x * z - w * y) * fx + 2 * (y * z + w * x) * fy + (1 - 2 * (x * x + y * y)) * fz
    out[0], out[1], out[2] = vx, vy, vz
    out[3] = ax * im + (fb[3] + cx) - dx * vx
    out[4] = ay * im + (fb[4] + cy) - dy * vy
    out[5] = az * im + (fb[5] + cz) - dz * vz - g
    out[6] = -0.5 * (x * p + y * q + z * r)
    out[7] = 0.5 * (w * p + y * r - z * q)
    out[8] = 0.5 * (w * q + z * p - x * r)
    out[9] = 0.5 * (w * r + x * q - y * p)
    iix, iiy, iiz = consts[4], consts[5], consts[6]
    d1, d2, d3 = consts[7], consts[8], consts[9]
    ex, ey, ez = consts[10], consts[11], consts[12]
    h = fb[9]
    out[10] = ((fb[6] + ux) - d1 * q * r - h * q - ex * p) * iix
    out[11] = ((fb[7] + uy) - d2 * r * p + h * p - ey * q) * iiy
    out[12] = ((fb[8] + uz) - d3 * p * q - ez * r) * iiz


@numba.njit(cache=True)
def rk4_contact_step(x: np.ndarray, fb: np.ndarray, dt_s: float, substeps: int,
                     consts: np.ndarray, g: float, feet: np.ndarray, anchor_xy: np.ndarray,
                     anchored: np.ndarray, gp: np.ndarray, work: np.ndarray,
                     out: np.ndarray) -> None:
    """``dt_s`` in ``substeps`` classical RK4 steps of the body in contact (the wrench at
    every stage, the anchors moved after each sub-step, the quaternion renormalised): the
    interpreted ``RigidBody.step_with_wrench`` with :meth:`Ground.wrench` and
    :meth:`Ground.update_anchors`, bit for bit. ``x``: the 13 states, updated in place;
    ``work``: a (5, 13) scratch array; ``out[:3]``: the mean world acceleration over
    ``dt_s``."""
    v0x, v0y, v0z = x[3], x[4], x[5]
    h = dt_s / substeps
    k1, k2, k3, k4, st = work[0], work[1], work[2], work[3], work[4]
    for _ in range(substeps):
        _contact_rates(x, fb, consts, g, feet, anchor_xy, anchored, gp, k1)
        hd = 0.5 * h
        for j in range(13):
            st[j] = x[j] + hd * k1[j]
        _contact_rates(st, fb, consts, g, feet, anchor_xy, anchored, gp, k2)
        for j in range(13):
            st[j] = x[j] + hd * k2[j]
        _contact_rates(st, fb, consts, g, feet, anchor_xy, anchored, gp, k3)
        for j in range(13):
            st[j] = x[j] + h * k3[j]
        _contact_rates(st, fb, consts, g, feet, anchor_xy, anchored, gp, k4)
        c = h / 6.0
        for j in range(13):
            x[j] = x[j] + c * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])
        n = 1.0 / math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
        x[6] *= n
        x[7] *= n
        x[8] *= n
        x[9] *= n
        anchor_feet(x, feet, anchor_xy, anchored, gp, False)
    inv_dt = 1.0 / dt_s
    out[0] = (x[3] - v0x) * inv_dt
    out[1] = (x[4] - v0y) * inv_dt
    out[2] = (x[5] - v0z) * inv_dt


class ContactState(enum.Enum):
    """Where the vehicle is with respect to the ground."""

    AIRBORNE = "airborne"
    LANDED = "landed"
    CRASHED = "crashed"


class CrashReason(enum.Enum):
    """Why a vehicle crashed (NONE while it has not)."""

    NONE = "none"
    HARD_IMPACT = "hard_impact"
    FLIPPED = "flipped"
    DIVERGED = "diverged"


@dataclass(frozen=True)
class GroundParams:
    """Ground plane, contact model and crash thresholds (contact values assumed, see above)."""

    height_m: float = 0.0  # m, ground plane z in world ENU
    crash_speed_m_s: float = 3.0  # m/s, vertical touchdown speed above which it is a crash
    max_tilt_deg: float = 60.0  # deg, tilt while touching the ground above which it has flipped
    max_distance_m: float = 1.0e5  # m, |position| beyond which the state counts as diverged
    static_sag_m: float = 0.004  # m, gear compression under the full weight (sets k)
    damping_ratio: float = 1.0  # 1: critically damped vertical mode on compression (sets c)
    rebound_damping_ratio: float = 3.0  # on extension: a strut damps its rebound more
    friction_coefficient: float = 0.8  # Coulomb mu, feet on ground (rubber on concrete ~0.8)
    gear_span_fraction: float = 1.0  # feet under the rotors at this fraction of their (x, y)
    max_substep_s: float = 0.002  # s, longest RK4 step while the feet may touch
    rest_speed_m_s: float = 5.0e-4  # m/s, below this (and the rate below) ...
    rest_rate_rad_s: float = 2.0e-3  # rad/s
    rest_time_s: float = 0.05  # s, ... for this long: put to rest
    wake_force_fraction: float = 0.01  # wake when the applied force changes by this x weight


class Ground:
    """Feet contact, friction, rest and crash state machine acting on a :class:`RigidBody`."""

    def __init__(
        self,
        params: GroundParams,
        mass_kg: float,
        gravity_m_s2: float,
        feet_flu_m: Sequence[tuple[float, float, float]],
    ) -> None:
        if not (params.static_sag_m > 0 and params.damping_ratio >= 0
                and params.rebound_damping_ratio >= 0 and params.friction_coefficient >= 0
                and params.max_substep_s > 0):
            raise ValueError("ground contact parameters must be positive")
        if len(feet_flu_m) < 3:
            raise ValueError("the vehicle needs at least three feet")
        self.params = params
        self.feet = tuple((float(x), float(y), float(z)) for x, y, z in feet_flu_m)
        n = len(self.feet)
        self._m = float(mass_kg)
        self._inv_m = 1.0 / self._m
        self.weight_n = self._m * gravity_m_s2
        #: N/m and N s/m per foot: the sag under the weight, critical damping of the body's
        #: vertical mode (all feet together: k_total = n k, c_total = 2 zeta sqrt(k_total m)).
        self.stiffness_n_m = self.weight_n / (n * params.static_sag_m)
        critical = 2.0 * math.sqrt(n * self.stiffness_n_m * self._m) / n
        self.damping_n_s_m = params.damping_ratio * critical
        self.rebound_damping_n_s_m = params.rebound_damping_ratio * critical
        self._mu = params.friction_coefficient
        self._z_touch = params.height_m + params.static_sag_m  # unloaded foot touches here
        #: the feet as rows x, y, z (body FLU), one column per foot (for the compiled checks)
        self.feet_array = np.array(self.feet).T.copy()
        self._reach_m = max(math.sqrt(x * x + y * y + z * z) for x, y, z in self.feet)
        self._cos_max_tilt = math.cos(math.radians(params.max_tilt_deg))
        self._wake_force_n = params.wake_force_fraction * self.weight_n
        self._wake_torque_nm = self._wake_force_n * self._reach_m
        #: what the compiled contact reads: k, c, c_up, mu, z_touch, 1/m
        self.contact_params = np.array((self.stiffness_n_m, self.damping_n_s_m,
                                        self.rebound_damping_n_s_m, self._mu, self._z_touch,
                                        self._inv_m))
        #: each foot's friction anchor (world ENU x, y) and whether it has one
        self.anchor_xy = np.zeros((n, 2))
        self.anchored = np.zeros(n, dtype=np.bool_)
        # a contact step's buffers: the state, the held inputs, RK4 scratch, the acceleration
        self._x, self._fb, self._work, self._acc = (np.zeros(13), np.zeros(10),
                                                    np.zeros((5, 13)), np.zeros(3))
        self.reset()
        # load the compiled contact step now (from numba's cache), not in a lockstep step
        self._x[6] = 1.0
        rk4_contact_step(self._x, self._fb, 0.004, 2, np.ones(13), 9.8, self.feet_array,
                         self.anchor_xy.copy(), self.anchored.copy(), self.contact_params,
                         self._work, self._acc)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Landed and at rest (the caller places the body, see :meth:`place`)."""
        self.state = ContactState.LANDED
        self.crash_reason = CrashReason.NONE
        self.last_touchdown_speed_m_s = 0.0
        self.resting = True
        self._rest_inputs: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._quiet_s = 0.0
        self.anchored[:] = False

    def substeps(self, dt_s: float) -> int:
        """RK4 sub-steps for a step of dt_s while in contact."""
        return max(1, math.ceil(dt_s / self.params.max_substep_s - 1e-9))

    def place(self, body: RigidBody) -> None:
        """Put the body at rest on the ground: origin at height_m, level, heading kept."""
        x = body.x
        x[PZ] = self.params.height_m
        x[3] = x[4] = x[5] = 0.0
        x[10] = x[11] = x[12] = 0.0
        level_keep_yaw(x)
        body.accel_enu_m_s2 = (0.0, 0.0, 0.0)
        self.state = ContactState.LANDED
        self.resting = True
        self._rest_inputs = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._quiet_s = 0.0
        self._anchor_feet(x, reset=True)

    def release(self) -> None:
        """The body is in the air (placed above the ground)."""
        self.state = ContactState.AIRBORNE
        self.resting = False
        self._quiet_s = 0.0
        self.anchored[:] = False

    def hold(self, body: RigidBody) -> None:
        """A crashed body stays motionless where it is."""
        x = body.x
        x[3] = x[4] = x[5] = 0.0
        x[10] = x[11] = x[12] = 0.0
        body.accel_enu_m_s2 = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ rest
    def stays_at_rest(self, f_body, a_ext, tau_body) -> bool:
        """While resting: True if the applied inputs have not changed enough to wake it."""
        (f0, a0, t0) = self._rest_inputs
        m = self._m
        df = (abs(f_body[0] - f0[0]) + abs(f_body[1] - f0[1]) + abs(f_body[2] - f0[2])
              + m * (abs(a_ext[0] - a0[0]) + abs(a_ext[1] - a0[1]) + abs(a_ext[2] - a0[2])))
        dt = abs(tau_body[0] - t0[0]) + abs(tau_body[1] - t0[1]) + abs(tau_body[2] - t0[2])
        if df <= self._wake_force_n and dt <= self._wake_torque_nm:
            return True
        self.resting = False
        self._quiet_s = 0.0
        return False

    # ------------------------------------------------------------------ contact physics
    def near(self, x: list[float], dt_s: float) -> bool:
        """True if a foot may touch the ground within the next dt_s (use the contact step)."""
        if self.state is not ContactState.AIRBORNE:
            return True
        return gear_may_touch(x[PZ], x[VZ], x[10], x[11], x[12], self._reach_m, self._z_touch,
                              dt_s)

    def wrench(self, s) -> tuple[float, float, float, float, float, float]:
        """Contact at state s: (world ENU acceleration (m/s^2), body FLU torque (N m))
        (:func:`contact_wrench`)."""
        return contact_wrench(*s, self.feet_array, self.anchor_xy, self.anchored,
                              self.contact_params)

    def update_anchors(self, x: list[float]) -> None:
        """Between sub-steps: anchor new contacts, let slipping feet drag their anchor."""
        self._anchor_feet(x, reset=False)

    def _anchor_feet(self, s, reset: bool) -> None:
        anchor_feet(np.asarray(s, dtype=np.float64), self.feet_array, self.anchor_xy,
                    self.anchored, self.contact_params, reset)

    def step_in_contact(self, body: RigidBody, dt_s: float, f_body, a_ext, tau_body,
                        h_rotor_z: float) -> None:
        """Advance ``body`` by ``dt_s`` with its feet in contact, in :meth:`substeps` RK4
        sub-steps (:func:`rk4_contact_step`, compiled)."""
        fb = self._fb
        fb[0], fb[1], fb[2] = f_body
        fb[3], fb[4], fb[5] = a_ext
        fb[6], fb[7], fb[8] = tau_body
        fb[9] = h_rotor_z
        x = self._x
        x[:] = body.x
        rk4_contact_step(x, fb, dt_s, self.substeps(dt_s), body.consts, body.gravity_m_s2,
                         self.feet_array, self.anchor_xy, self.anchored, self.contact_params,
                         self._work, self._acc)
        body.x = x.tolist()
        a = self._acc
        body.accel_enu_m_s2 = (float(a[0]), float(a[1]), float(a[2]))

    # ------------------------------------------------------------------ after a step
    def after_step(self, body: RigidBody, vz_before_m_s: float, dt_s: float, f_body, a_ext,
                   tau_body) -> None:
        """Classify the integrated state: touchdown, lift-off, rest, crash or divergence."""
        x = body.x
        p = self.params
        if state_diverged(x[PX], x[PY], x[PZ], x[VX], x[VY], x[VZ], x[QW], x[10], x[11], x[12],
                          p.max_distance_m):
            body.set_state(pos_enu_m=(0.0, 0.0, p.height_m))
            self._crash(CrashReason.DIVERGED, body)
            return
        w, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
        r20, r21, r22 = 2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), 1 - 2 * (qx * qx + qy * qy)
        lowest = lowest_foot_m(w, qx, qy, qz, self.feet_array)
        if x[PZ] + lowest >= self._z_touch and x[PZ] >= p.height_m:
            if self.state is not ContactState.AIRBORNE:
                self.release()  # lift-off
            return
        if self.state is ContactState.AIRBORNE:  # touchdown
            speed = -vz_before_m_s
            self.last_touchdown_speed_m_s = speed
            self.state = ContactState.LANDED
            if speed > p.crash_speed_m_s:
                x[PZ] = p.height_m  # the gear is crushed: the body lies on the ground
                self._crash(CrashReason.HARD_IMPACT, body)
                return
        if r22 < self._cos_max_tilt:  # r22: cosine of the tilt from upright
            x[PZ] = max(x[PZ], p.height_m)
            self._crash(CrashReason.FLIPPED, body)
            return
        # Rest: slow for rest_time_s while the ground carries weight (thrust < weight).
        v2 = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
        w2 = x[10] * x[10] + x[11] * x[11] + x[12] * x[12]
        up = r20 * f_body[0] + r21 * f_body[1] + r22 * f_body[2] + self._m * a_ext[2]
        if not (v2 < p.rest_speed_m_s ** 2 and w2 < p.rest_rate_rad_s ** 2
                and up < (1.0 - p.wake_force_fraction) * self.weight_n):
            self._quiet_s = 0.0
            return
        self._quiet_s += dt_s
        if self._quiet_s >= p.rest_time_s - 1e-12:
            x[3] = x[4] = x[5] = 0.0
            x[10] = x[11] = x[12] = 0.0
            self.resting = True
            self._quiet_s = 0.0
            self._rest_inputs = (tuple(f_body), tuple(a_ext), tuple(tau_body))

    def _crash(self, reason: CrashReason, body: RigidBody) -> None:
        self.state = ContactState.CRASHED
        self.crash_reason = reason
        self.resting = False
        self.hold(body)


def level_keep_yaw(x: list[float]) -> None:
    """Replace the attitude in state list x by the level attitude with the same heading."""
    w, qx, qy, qz = x[QW], x[QX], x[QY], x[QZ]
    yaw = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    x[QW] = math.cos(0.5 * yaw)
    x[QX] = 0.0
    x[QY] = 0.0
    x[QZ] = math.sin(0.5 * yaw)
