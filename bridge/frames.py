"""Frame conversions between quadsil's frames and MAVLink's — the only module that does them.

Inside quadsil the world frame is ENU (x east, y north, z up), the body frame is FLU
(x forward, y left, z up) and attitudes are ZYX Euler angles (phi, theta, psi) or
quaternions (w, x, y, z) rotating body FLU vectors into world ENU. On MAVLink the world frame
is NED, the body frame is FRD, and attitude quaternions rotate FRD into NED (PX4 convention).

Geodetic conversions use a local tangent plane around a home point on the WGS-84 ellipsoid
(exact ECEF round trip), which is what PX4's own map projection approximates near home.

Every function takes and returns plain floats or NumPy arrays; nothing here allocates in a
way that matters for 250 Hz links.
"""

from __future__ import annotations

import math

import numpy as np

from quadsil.model.quaternion import euler_rates_zyx as euler_rates_zyx

# Scalar helpers shared with control/ (which may not import bridge/): one copy, there.
from quadsil.model.quaternion import flu_to_frd_xyz as flu_to_frd_xyz
from quadsil.model.quaternion import (
    q_ned_frd_from_enu_flu,
    qeuler,
    qfrom_euler,
)
from quadsil.model.quaternion import wrap_pi as wrap_pi

#: ZYX Euler angles (roll, pitch, yaw) of a unit quaternion (w, x, y, z).
euler_zyx_from_quat = qeuler

# --------------------------------------------------------------------------- vectors


def enu_to_ned(v_enu: np.ndarray) -> np.ndarray:
    """A world vector from ENU (east, north, up) to NED (north, east, down)."""
    v = np.asarray(v_enu, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """A world vector from NED to ENU (the map is its own inverse up to the sign of z)."""
    v = np.asarray(v_ned, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def flu_to_frd(v_flu: np.ndarray) -> np.ndarray:
    """A body vector from FLU (forward, left, up) to FRD (forward, right, down)."""
    v = np.asarray(v_flu, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu(v_frd: np.ndarray) -> np.ndarray:
    """A body vector from FRD to FLU."""
    v = np.asarray(v_frd, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


# --------------------------------------------------------------------------- quaternions

_S = math.sqrt(0.5)
#: Rotation taking ENU coordinates to NED coordinates (180 deg about (1, 1, 0)/sqrt 2).
Q_NED_FROM_ENU = np.array([0.0, _S, _S, 0.0])
#: Rotation taking FRD coordinates to FLU coordinates (180 deg about body x).
Q_FLU_FROM_FRD = np.array([0.0, 1.0, 0.0, 0.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of quaternions (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _canonical(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (q and -q are the same rotation)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def quat_enu_flu_to_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Attitude FLU->ENU (quadsil) to attitude FRD->NED (MAVLink, PX4)."""
    return _canonical(quat_multiply(quat_multiply(Q_NED_FROM_ENU, q_enu_flu), Q_FLU_FROM_FRD))


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """Attitude FRD->NED (MAVLink) to attitude FLU->ENU (quadsil)."""
    # Both fixed rotations are 180 deg turns, hence their own inverses.
    return _canonical(quat_multiply(quat_multiply(Q_NED_FROM_ENU, q_ned_frd), Q_FLU_FROM_FRD))


def quat_from_euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of the ZYX Euler sequence yaw, then pitch, then roll.

    The same formula serves both frame pairs: (phi, theta, psi) in ENU/FLU, or
    (roll, pitch, yaw) in NED/FRD.
    """
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_enu_flu_to_ned_frd(phi: float, theta: float, psi: float) -> tuple[float, float, float]:
    """ZYX angles of quadsil (phi, theta, psi; psi from east, counter-clockwise) to
    MAVLink roll, pitch, yaw (yaw from north, clockwise)."""
    return phi, -theta, wrap_pi(math.pi / 2 - psi)


def euler_ned_frd_to_enu_flu(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """MAVLink roll, pitch, yaw to quadsil's ZYX angles (phi, theta, psi)."""
    return roll, -pitch, wrap_pi(math.pi / 2 - yaw)


def vector_ned_to_frd(
    q_ned_frd: tuple[float, float, float, float], v_ned: tuple[float, float, float]
) -> tuple[float, float, float]:
    """A world NED vector expressed in the body FRD frame of attitude ``q_ned_frd`` (FRD->NED).

    Plain floats for the telemetry path (ODOMETRY velocities, PX4 ``streams/ODOMETRY.hpp``).
    """
    w, x, y, z = q_ned_frd
    vx, vy, vz = v_ned
    # R(q)^T v with R the FRD->NED rotation matrix
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y + w * z) * vy + 2 * (x * z - w * y) * vz,
        2 * (x * y - w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z + w * x) * vz,
        2 * (x * z + w * y) * vx + 2 * (y * z - w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def vector_frd_to_ned(
    q_ned_frd: tuple[float, float, float, float], v_frd: tuple[float, float, float]
) -> tuple[float, float, float]:
    """A body FRD vector expressed in world NED for attitude ``q_ned_frd`` (FRD->NED): R(q) v.

    The inverse of :func:`vector_ned_to_frd` (ODOMETRY velocities in MAV_FRAME_BODY_FRD).
    """
    w, x, y, z = q_ned_frd
    vx, vy, vz = v_frd
    return (
        (1 - 2 * (y * y + z * z)) * vx + 2 * (x * y - w * z) * vy + 2 * (x * z + w * y) * vz,
        2 * (x * y + w * z) * vx + (1 - 2 * (x * x + z * z)) * vy + 2 * (y * z - w * x) * vz,
        2 * (x * z - w * y) * vx + 2 * (y * z + w * x) * vy + (1 - 2 * (x * x + y * y)) * vz,
    )


def body_rates_from_euler_rates_zyx(
    roll: float, pitch: float, roll_rate: float, pitch_rate: float, yaw_rate: float
) -> tuple[float, float, float]:
    """Body rates (p, q, r) from ZYX Euler-angle rates: the inverse of :func:`euler_rates_zyx`
    (same frame rule; no singularity this way)."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (
        roll_rate - sp * yaw_rate,
        cr * pitch_rate + sr * cp * yaw_rate,
        -sr * pitch_rate + cr * cp * yaw_rate,
    )


def body_ned_to_local_ned(
    v_body_ned: tuple[float, float, float], yaw_rad: float
) -> tuple[float, float, float]:
    """A MAV_FRAME_BODY_NED vector (x forward, y right in the horizontal plane, z down) in
    MAV_FRAME_LOCAL_NED, rotating by the vehicle's yaw (PX4 mavlink_receiver.cpp)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x, y, z = v_body_ned
    return (c * x - s * y, s * x + c * y, z)


# --------------------------------------------------------------------------- geodetic

WGS84_A_M = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def _ecef_from_geodetic(lat_rad: float, lon_rad: float, alt_m: float) -> np.ndarray:
    sl, cl = math.sin(lat_rad), math.cos(lat_rad)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    return np.array(
        [
            (n + alt_m) * cl * math.cos(lon_rad),
            (n + alt_m) * cl * math.sin(lon_rad),
            (n * (1.0 - WGS84_E2) + alt_m) * sl,
        ]
    )


def _geodetic_from_ecef(p: np.ndarray) -> tuple[float, float, float]:
    x, y, z = p
    lon = math.atan2(y, x)
    r = math.hypot(x, y)
    lat = math.atan2(z, r * (1.0 - WGS84_E2))
    for _ in range(6):  # converges to well below a micrometre near the surface
        sl = math.sin(lat)
        n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
        alt = r / math.cos(lat) - n
        lat = math.atan2(z, r * (1.0 - WGS84_E2 * n / (n + alt)))
    sl = math.sin(lat)
    n = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * sl * sl)
    alt = r / math.cos(lat) - n
    return lat, lon, alt


class LocalTangentPlane:
    """ENU coordinates around a home point <-> geodetic latitude, longitude, altitude.

    ``alt`` is metres above the ellipsoid, which quadsil also reports as AMSL (the geoid
    separation is left out, as PX4 does for HIL_GPS).
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg
        self.alt_m = alt_m
        lat, lon = math.radians(lat_deg), math.radians(lon_deg)
        self._origin = _ecef_from_geodetic(lat, lon, alt_m)
        sl, cl = math.sin(lat), math.cos(lat)
        so, co = math.sin(lon), math.cos(lon)
        # Rows: east, north, up unit vectors in ECEF.
        self._r_enu_from_ecef = np.array(
            [[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]]
        )

    def geodetic_from_enu(self, pos_enu_m: np.ndarray) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of a point given in ENU metres from home."""
        ecef = self._origin + self._r_enu_from_ecef.T @ np.asarray(pos_enu_m, dtype=float)
        lat, lon, alt = _geodetic_from_ecef(ecef)
        return math.degrees(lat), math.degrees(lon), alt

    def enu_from_geodetic(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """ENU metres from home of a geodetic point."""
        ecef = _ecef_from_geodetic(math.radians(lat_deg), math.radians(lon_deg), alt_m)
        return self._r_enu_from_ecef @ (ecef - self._origin)

    def ned_from_geodetic(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """NED metres from home of a geodetic point."""
        return enu_to_ned(self.enu_from_geodetic(lat_deg, lon_deg, alt_m))


# --------------------------------------------------------------------------- scalar fast paths
# The same conversions on plain floats, for 250 Hz loops where building small NumPy arrays
# costs more than the arithmetic (the HIL server). Pinned against the array versions above.


def enu_to_ned_xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A world vector ENU -> NED, as a tuple of floats."""
    return y, x, -z


def ned_to_enu_xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Scalar :func:`ned_to_enu` (a world vector from NED to ENU)."""
    return y, x, -z


#: Attitude FLU->ENU to FRD->NED for a unit quaternion given as floats (w >= 0 out): the
#: closed form of Q_NED_FROM_ENU * q * Q_FLU_FROM_FRD (one copy, in model/quaternion.py).
quat_enu_flu_to_ned_frd_wxyz = q_ned_frd_from_enu_flu


def quat_ned_frd_to_enu_flu_wxyz(
    w: float, x: float, y: float, z: float
) -> tuple[float, float, float, float]:
    """Attitude FRD->NED to FLU->ENU for a unit quaternion given as floats (w >= 0 out).

    Both fixed rotations are 180 deg turns (their own inverses), so this is the same closed
    form as :func:`quat_enu_flu_to_ned_frd_wxyz`.
    """
    return quat_enu_flu_to_ned_frd_wxyz(w, x, y, z)


#: :func:`quat_from_euler_zyx` as a tuple of floats (model/quaternion.py's ``qfrom_euler``).
quat_from_euler_zyx_wxyz = qfrom_euler


class FlatLocalTangentPlane(LocalTangentPlane):
    """A :class:`LocalTangentPlane` with a cheap first-order geodetic map for 250 Hz streams.

    ``geodetic_from_enu_xyz`` uses the meridian and prime-vertical radii of curvature at home
    (lat = lat0 + n / (M + h0), lon = lon0 + e / ((N + h0) cos lat0), alt = alt0 + u); it
    differs from the exact ECEF map by millimetres within 100 m of home and by up to about
    0.2 m at 1 km (earth curvature). Use the exact methods for GPS fixes.
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        super().__init__(lat_deg, lon_deg, alt_m)
        sl = math.sin(math.radians(lat_deg))
        w = math.sqrt(1.0 - WGS84_E2 * sl * sl)
        meridian = WGS84_A_M * (1.0 - WGS84_E2) / (w * w * w)
        prime = WGS84_A_M / w
        self._deg_per_m_north = math.degrees(1.0 / (meridian + alt_m))
        self._deg_per_m_east = math.degrees(
            1.0 / ((prime + alt_m) * math.cos(math.radians(lat_deg)))
        )

    def geodetic_from_enu_xyz(self, e: float, n: float, u: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m) of ENU metres from home, first-order (see class doc)."""
        return (
            self.lat_deg + n * self._deg_per_m_north,
            self.lon_deg + e * self._deg_per_m_east,
            self.alt_m + u,
        )
