"""Scalar quaternion and 3-vector helpers for the autopilot's hot loop.

Plain floats and tuples, no NumPy: for 3- and 4-element math in a 250 Hz Python loop this is
several times faster than small-array NumPy calls. Quaternions are (w, x, y, z) and rotate
body vectors into the world frame (inside the autopilot: FRD -> NED, as in PX4's
``matrix::Quatf``). Moved here from autopilot/quat.py so that control/ (the PX4-like
inner loop, control/px4_*.py) and the offline flight runner can use them; bridge/frames.py
takes its scalar ZYX/wrap helpers and the scalar ENU/FLU <-> NED/FRD closed forms from here
too (one copy). ``bridge/frames.py`` stays the place bridge code converts frames through; the
two closed forms at the end exist here only because control/ and missions/ may not import
bridge/ (docs/architecture.md) and the offline flight runner feeds the NED/FRD inner loop.
"""

from __future__ import annotations

import math

import numba

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

Q_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qconj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def qnormalize(q: Quat) -> Quat:
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n < 1e-12:
        return Q_IDENTITY
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def qcanonical(q: Quat) -> Quat:
    """The same rotation with w >= 0."""
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def qrotate(q: Quat, v: Vec3) -> Vec3:
    """q v q*: a body vector expressed in the world frame."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * cross(q_vec, v)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def qrotate_inv(q: Quat, v: Vec3) -> Vec3:
    """q* v q: a world vector expressed in the body frame."""
    return qrotate((q[0], -q[1], -q[2], -q[3]), v)


def qdcm_z(q: Quat) -> Vec3:
    """Third column of the rotation matrix: the body z axis in the world frame."""
    w, x, y, z = q
    return (2.0 * (w * y + x * z), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z)


def qfrom_axis_angle_vec(r: Vec3) -> Quat:
    """Quaternion of the rotation vector r (axis * angle)."""
    a = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    if a < 1e-9:
        return qnormalize((1.0, 0.5 * r[0], 0.5 * r[1], 0.5 * r[2]))
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), r[0] * s, r[1] * s, r[2] * s)


def py_pow(x: float, y: float) -> float:
    """``x ** y`` as the interpreter computes it: libm's ``pow``. The autopilot's compiled code
    (autopilot/flight/jit.py) calls the same ``pow`` for it, where numba's own ``x ** 2`` is
    ``x * x``, which differs from ``pow`` in the last bit now and then."""
    return x**y


def qfrom_two_vectors(src: Vec3, dst: Vec3) -> Quat:
    """Shortest rotation taking direction src onto direction dst (both non-zero)."""
    cx = src[1] * dst[2] - src[2] * dst[1]
    cy = src[2] * dst[0] - src[0] * dst[2]
    cz = src[0] * dst[1] - src[1] * dst[0]
    d = src[0] * dst[0] + src[1] * dst[1] + src[2] * dst[2]
    ns = math.sqrt(
        (py_pow(src[0], 2) + py_pow(src[1], 2) + py_pow(src[2], 2))
        * (py_pow(dst[0], 2) + py_pow(dst[1], 2) + py_pow(dst[2], 2))
    )
    if d < -0.99999 * ns:
        # Opposite vectors: a half turn about any axis orthogonal to src.
        ax = (0.0, -src[2], src[1]) if abs(src[0]) < 0.9 else (-src[1], src[0], 0.0)
        return qnormalize((0.0, ax[0], ax[1], ax[2]))
    return qnormalize((d + ns, cx, cy, cz))


def qfrom_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX Euler angles to quaternion (same formula as frames.quat_from_euler_zyx)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def qeuler(q: Quat) -> Vec3:
    """ZYX Euler angles (roll, pitch, yaw) of a unit quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def qyaw(q: Quat) -> float:
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def qangle_between(a: Quat, b: Quat) -> float:
    """Rotation angle (rad) of a^-1 b."""
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return 2.0 * math.acos(min(1.0, d))


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def finite(*xs: float) -> bool:
    """True if every value is a finite float."""
    return all(math.isfinite(x) for x in xs)


def euler_rates_zyx(
    roll: float, pitch: float, rate_body: tuple[float, float, float]
) -> tuple[float, float, float]:
    """ZYX Euler-angle rates (roll, pitch, yaw rates) from body rates (p, q, r).

    Valid for either frame pair as long as angles and rates belong to the same one
    (quadsil's phi, theta with FLU rates, or MAVLink's roll, pitch with FRD rates);
    singular at pitch = +-90 deg (the cosine is floored there).
    """
    p, q, r = rate_body
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    if abs(cp) < 1e-6:
        cp = math.copysign(1e-6, cp)
    tp = math.sin(pitch) / cp
    return (
        p + sr * tp * q + cr * tp * r,
        cr * q - sr * r,
        (sr * q + cr * r) / cp,
    )


@numba.njit(cache=True)
def body_rates_zyx(
    roll: float, pitch: float, euler_rates: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Body rates (p, q, r) from ZYX Euler-angle rates: the inverse of :func:`euler_rates_zyx`
    (defined at every attitude)."""
    rd, pd, yd = euler_rates
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (rd - sp * yd, cr * pd + sr * cp * yd, -sr * pd + cr * cp * yd)


# --------------------------------------------------------------------------- frame closed forms
# Re-exported by bridge/frames.py (quat_enu_flu_to_ned_frd_wxyz, flu_to_frd_xyz), pinned there
# against the array versions by tests/test_frames.py.
_S = math.sqrt(0.5)


def q_ned_frd_from_enu_flu(w: float, x: float, y: float, z: float) -> Quat:
    """Attitude FLU->ENU to FRD->NED (and back: both fixed rotations are half turns) for a
    unit quaternion, w >= 0 out. Closed form of Q_NED_FROM_ENU * q * Q_FLU_FROM_FRD with
    Q_NED_FROM_ENU = (0, s, s, 0), Q_FLU_FROM_FRD = (0, 1, 0, 0), s = sqrt(1/2)."""
    a, b, c, d = _S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z)
    return (-a, -b, -c, -d) if a < 0.0 else (a, b, c, d)


def flu_to_frd_xyz(x: float, y: float, z: float) -> Vec3:
    """A body vector FLU -> FRD (and back), as a tuple of floats."""
    return x, -y, -z
