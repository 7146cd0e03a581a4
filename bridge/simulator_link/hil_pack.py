"""The simulator link's 250 Hz HIL frames packed by compiled code straight into a
preallocated byte buffer (numba): the vehicle's HIL_SENSOR and HIL_STATE_QUATERNION, and the
autopilot's HIL_ACTUATOR_CONTROLS (its codec: :mod:`~quadsil.bridge.simulator_link.hil_codec`).

Each packer converts frames with the scalar conversions of ``quadsil.bridge.frames``
(compiled from their one source), rounds and clamps the integer fields as
:mod:`~quadsil.bridge.simulator_link.hil_messages` documents, lays the payload out as
pymavlink's ``struct`` format does (little-endian, the fields sorted by size), trims its
trailing zero bytes and frames it as MAVLink 2 with the CRC-16/MCRF4XX of
:mod:`~quadsil.bridge.mavlink.mavlink_v2`: byte for byte what ``MAVLink.send`` makes (pinned
by tests/test_hil_messages.py). A float beyond float32's range packs as infinity (``struct``
would raise).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.frames import enu_to_ned_xyz, flu_to_frd_xyz, quat_enu_flu_to_ned_frd_wxyz

_SENSOR_ID = mavlink2.MAVLink_hil_sensor_message.id
_SENSOR_CRC_EXTRA = mavlink2.MAVLink_hil_sensor_message.crc_extra
_STATE_Q_ID = mavlink2.MAVLink_hil_state_quaternion_message.id
_STATE_Q_CRC_EXTRA = mavlink2.MAVLink_hil_state_quaternion_message.crc_extra
_ACTUATORS_ID = mavlink2.MAVLink_hil_actuator_controls_message.id
_ACTUATORS_CRC_EXTRA = mavlink2.MAVLink_hil_actuator_controls_message.crc_extra
#: Bytes of the vehicle's longest frame (10 header + 65 payload + 2 CRC).
MAX_FRAME = 77
#: Bytes of a HIL_ACTUATOR_CONTROLS frame (10 header + 81 payload + 2 CRC).
ACTUATORS_FRAME = 93

_enu_to_ned = numba.njit(cache=True)(enu_to_ned_xyz)
_flu_to_frd = numba.njit(cache=True)(flu_to_frd_xyz)
_quat_to_ned_frd = numba.njit(cache=True)(quat_enu_flu_to_ned_frd_wxyz)


@numba.njit(cache=True)
def _rint(v: float, lo: float, hi: float) -> int:
    """Round half to even (Python's ``round``), clamped to [lo, hi]; NaN -> 0."""
    if v != v:
        return 0
    if v < lo:
        return int(lo)
    if v > hi:
        return int(hi)
    return int(np.rint(v))


@numba.njit(cache=True)
def _put_uint(buf: np.ndarray, at: int, value: int, size: int) -> None:
    for k in range(size):
        buf[at + k] = (value >> (8 * k)) & 0xFF


@numba.njit(cache=True)
def _put_f32(buf: np.ndarray, at: int, value: float, bits: np.ndarray) -> None:
    bits[0] = value  # float32 rounding, as struct's "f"
    _put_uint(buf, at, int(bits.view(np.uint32)[0]), 4)


@numba.njit(cache=True)
def _frame(buf: np.ndarray, pos: int, payload_len: int, seq: int, system_id: int,
           component_id: int, msgid: int, crc_extra: int) -> int:
    """Frame the payload already written at ``buf[pos + 10:]``: trim trailing zeros (keep
    one byte), write the header before it and the CRC after it; returns the end."""
    start = pos + 10
    n = payload_len
    while n > 1 and buf[start + n - 1] == 0:
        n -= 1
    buf[pos] = 253
    buf[pos + 1] = n
    buf[pos + 2] = 0
    buf[pos + 3] = 0
    buf[pos + 4] = seq
    buf[pos + 5] = system_id
    buf[pos + 6] = component_id
    _put_uint(buf, pos + 7, msgid, 3)
    crc = 0xFFFF
    end = start + n
    for i in range(pos + 1, end + 1):
        b = buf[i] if i < end else crc_extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return end + 2


@numba.njit(cache=True)
def pack_hil_sensor(buf, pos, seq, system_id, component_id, time_usec, accel_flu, gyro_flu,
                    mag_flu, pressure_hpa, pressure_alt_m, temperature_c, fields_updated,
                    bits):  # fmt: skip
    """HIL_SENSOR (id 0) at ``buf[pos:]`` from body FLU accel, gyro and mag (3-tuples; FRD on
    the wire); returns the end of the frame."""
    p = pos + 10
    for k in range(65):
        buf[p + k] = 0
    _put_uint(buf, p, time_usec, 8)
    ax, ay, az = _flu_to_frd(accel_flu[0], accel_flu[1], accel_flu[2])
    gx, gy, gz = _flu_to_frd(gyro_flu[0], gyro_flu[1], gyro_flu[2])
    mx, my, mz = _flu_to_frd(mag_flu[0], mag_flu[1], mag_flu[2])
    values = (ax, ay, az, gx, gy, gz, mx, my, mz, pressure_hpa, 0.0, pressure_alt_m,
              temperature_c)  # fmt: skip
    for k in range(13):
        _put_f32(buf, p + 8 + 4 * k, values[k], bits)
    _put_uint(buf, p + 60, fields_updated, 4)
    return _frame(buf, pos, 65, seq, system_id, component_id, _SENSOR_ID, _SENSOR_CRC_EXTRA)


@numba.njit(cache=True)
def pack_hil_state_quaternion(buf, pos, seq, system_id, component_id, time_usec, x,
                              accel_enu, lat_deg, lon_deg, alt_m, bits):  # fmt: skip
    """HIL_STATE_QUATERNION at ``buf[pos:]`` from the rigid-body state ``x`` (13-tuple,
    ENU/FLU), the world acceleration ENU and the position's geodetic coordinates; returns
    the end of the frame."""
    p = pos + 10
    for k in range(64):
        buf[p + k] = 0
    _put_uint(buf, p, time_usec, 8)
    q = _quat_to_ned_frd(x[6], x[7], x[8], x[9])
    rp, rq, rr = _flu_to_frd(x[10], x[11], x[12])
    vn, ve, vd = _enu_to_ned(x[3], x[4], x[5])
    an, ae, ad = _enu_to_ned(accel_enu[0], accel_enu[1], accel_enu[2])
    floats = (q[0], q[1], q[2], q[3], rp, rq, rr)
    for k in range(7):
        _put_f32(buf, p + 8 + 4 * k, floats[k], bits)
    i32 = 2147483647.0
    _put_uint(buf, p + 36, _rint(lat_deg * 1e7, -i32, i32), 4)
    _put_uint(buf, p + 40, _rint(lon_deg * 1e7, -i32, i32), 4)
    _put_uint(buf, p + 44, _rint(alt_m * 1e3, -i32, i32), 4)
    i16 = 32767.0
    _put_uint(buf, p + 48, _rint(vn * 100.0, -i16, i16), 2)
    _put_uint(buf, p + 50, _rint(ve * 100.0, -i16, i16), 2)
    _put_uint(buf, p + 52, _rint(vd * 100.0, -i16, i16), 2)
    speed = _rint(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0, 0.0, 65534.0)
    _put_uint(buf, p + 54, speed, 2)
    _put_uint(buf, p + 56, speed, 2)
    _put_uint(buf, p + 58, _rint(an * 1000.0, -i16, i16), 2)
    _put_uint(buf, p + 60, _rint(ae * 1000.0, -i16, i16), 2)
    _put_uint(buf, p + 62, _rint(ad * 1000.0, -i16, i16), 2)
    return _frame(buf, pos, 64, seq, system_id, component_id, _STATE_Q_ID,
                  _STATE_Q_CRC_EXTRA)  # fmt: skip


@numba.njit(cache=True)
def _unit(u: float) -> float:
    """``min(1.0, max(0.0, u))`` as Python evaluates it: NaN and -0.0 give 0.0."""
    v = u if u > 0.0 else 0.0
    return v if v < 1.0 else 1.0


@numba.njit(cache=True)
def pack_hil_actuator_controls(buf, pos, seq, system_id, component_id, time_usec, motors,
                               armed, mode, flags, bits):  # fmt: skip
    """HIL_ACTUATOR_CONTROLS (id 93) at ``buf[pos:]``: controls 1..4 the ``motors`` (a
    4-tuple) clamped to [0, 1] when ``armed``, else zero, controls 5..16 zero; returns the end
    of the frame."""
    p = pos + 10
    for k in range(81):
        buf[p + k] = 0
    _put_uint(buf, p, time_usec, 8)
    _put_uint(buf, p + 8, flags, 8)
    if armed:
        for k in range(4):
            _put_f32(buf, p + 16 + 4 * k, _unit(motors[k]), bits)
    buf[p + 80] = mode
    return _frame(buf, pos, 81, seq, system_id, component_id, _ACTUATORS_ID,
                  _ACTUATORS_CRC_EXTRA)  # fmt: skip


def float32_scratch() -> np.ndarray:
    """The one-float scratch array the packers convert through."""
    return np.zeros(1, np.float32)
