"""The offboard node's state input: ODOMETRY (331) from the API link as paper-model state.

:func:`state_from_odometry` turns one ODOMETRY (NED position, FRD->NED attitude, velocity in
BODY_FRD or LOCAL_NED, FRD body rates) into a :class:`StateSample`: the paper model's 12-state
(model/paper_model.py S_* slots: world ENU, ZYX Euler angles and their rates) with the sample's
time_usec. Frame conversions are bridge/frames.py's scalar paths.

:func:`fast_odometry` decodes an unsigned MAVLink 2 ODOMETRY frame without pymavlink's parser
(the 250 Hz stream; every other message is rare), and :func:`frames_v2` cuts a datagram of
several frames (the autopilot sends one datagram per poll, autopilot/mavlink/udp_link.py) so
that an ODOMETRY sharing it still takes the fast decoder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge import frames
from quadsil.bridge.mavlink.mavlink_v2 import mavlink_crc
from quadsil.model.paper_model import (
    N_STATE,
    S_PHI,
    S_PHID,
    S_PSI,
    S_PSID,
    S_THETA,
    S_THETAD,
    S_X,
    S_XD,
    S_Y,
    S_YD,
    S_Z,
    S_ZD,
)

M = mavlink2


@dataclass(frozen=True)
class StateSample:
    """One estimator sample, converted to quadsil's frames."""

    time_usec: int
    x12: np.ndarray  # S_* slots, world ENU, ZYX Euler (paper model state)
    q_enu_flu: tuple[float, float, float, float]


def state_from_odometry(msg) -> StateSample | None:
    """ODOMETRY (NED position, FRD->NED attitude, velocity in BODY_FRD or LOCAL_NED, FRD
    rates) -> the paper model's 12-state in ENU / ZYX Euler; None if not usable.

    Plain floats throughout (bridge/frames.py scalar paths): this runs at 250 Hz of
    simulated time, several times faster than real time.
    """
    qw, qx, qy, qz = (float(v) for v in msg.q)
    px, py, pz = float(msg.x), float(msg.y), float(msg.z)
    vx, vy, vz = float(msg.vx), float(msg.vy), float(msg.vz)
    rr, pr, yr = float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)
    if not all(math.isfinite(v) for v in (qw, qx, qy, qz, px, py, pz, vx, vy, vz, rr, pr, yr)):
        return None
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not 0.5 < norm < 1.5:
        return None
    q_ned_frd = (qw / norm, qx / norm, qy / norm, qz / norm)
    if int(msg.child_frame_id) in (M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_NED):
        vel_ned = frames.vector_frd_to_ned(q_ned_frd, (vx, vy, vz))
    else:  # MAV_FRAME_LOCAL_NED / LOCAL_FRD: already in the world frame
        vel_ned = (vx, vy, vz)
    q_enu_flu = frames.quat_ned_frd_to_enu_flu_wxyz(*q_ned_frd)
    phi, theta, psi = frames.euler_zyx_from_quat(q_enu_flu)
    rate_flu = frames.flu_to_frd_xyz(rr, pr, yr)  # the same sign flip both ways
    phid, thetad, psid = frames.euler_rates_zyx(phi, theta, rate_flu)
    x = np.empty(N_STATE)
    x[S_X], x[S_Y], x[S_Z] = frames.enu_to_ned_xyz(px, py, pz)  # NED->ENU is the same swap
    x[S_XD], x[S_YD], x[S_ZD] = frames.enu_to_ned_xyz(*vel_ned)
    x[S_PHI], x[S_THETA], x[S_PSI] = phi, theta, psi
    x[S_PHID], x[S_THETAD], x[S_PSID] = phid, thetad, psid
    return StateSample(int(msg.time_usec), x, q_enu_flu)


class FastOdometry:
    """An ODOMETRY decoded without pymavlink's parser (see :func:`fast_odometry`): the fields
    the node reads, and the few message methods it calls."""

    __slots__ = ("time_usec", "x", "y", "z", "q", "vx", "vy", "vz", "rollspeed",
                 "pitchspeed", "yawspeed", "child_frame_id", "_src", "_frame")  # fmt: skip

    def get_type(self) -> str:
        return "ODOMETRY"

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[1]

    def get_msgbuf(self) -> bytes:
        return self._frame


def _field_index(cls, names: tuple[str, ...]) -> tuple[tuple[str, int, int], ...]:
    """(name, first index, array length or 0) of ``names`` in ``cls``'s unpacked tuple."""
    where, i = {}, 0
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        where[name] = (i, n)
        i += n or 1
    return tuple((name, *where[name]) for name in names)


_ODOMETRY = M.MAVLink_odometry_message
_ODOMETRY_ID = M.MAVLINK_MSG_ID_ODOMETRY
_ODOMETRY_FIELDS = _field_index(_ODOMETRY, FastOdometry.__slots__[:12])
_ODOMETRY_SIZE = _ODOMETRY.unpacker.size


def fast_odometry(data: bytes) -> FastOdometry | None:
    """``data`` as one ODOMETRY when it is exactly one unsigned MAVLink 2 ODOMETRY frame with a
    good CRC, else None (then pymavlink parses it).

    pymavlink parses byte by byte and builds a message object with both 21-float covariance
    lists; ODOMETRY comes at 250 Hz of simulated time, several times faster than real time,
    and every other message is rare. The CRC is X.25 with the message's CRC_EXTRA, as in
    :mod:`quadsil.bridge.simulator_link.hil_codec`; MAVLink 2 drops trailing zero bytes of the
    payload, so it is padded back before unpacking.
    """
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] != 0 or n != data[1] + 12:
        return None
    if (data[7] | (data[8] << 8) | (data[9] << 16)) != _ODOMETRY_ID:
        return None
    end = n - 2
    if mavlink_crc(data[1:end], _ODOMETRY.crc_extra) != (data[end] | (data[end + 1] << 8)):
        return None
    payload = data[10:end]
    if len(payload) < _ODOMETRY_SIZE:
        payload = payload + bytes(_ODOMETRY_SIZE - len(payload))
    vals = _ODOMETRY.unpacker.unpack_from(payload)
    msg = FastOdometry()
    for name, i, length in _ODOMETRY_FIELDS:
        setattr(msg, name, vals[i : i + length] if length else vals[i])
    msg._src = (data[5], data[6])
    msg._frame = bytes(data)
    return msg


def frames_v2(data: bytes) -> list[bytes] | None:
    """``data`` cut into its MAVLink 2 frames when it is nothing but whole MAVLink 2 frames
    back to back (by each header's length and signature flag; CRCs unchecked), else None.

    The autopilot sends what one poll produced as one datagram (several frames,
    autopilot/mavlink/udp_link.py), so the 250 Hz ODOMETRY may share its datagram with a
    COMMAND_ACK or a HEARTBEAT; cut apart, ODOMETRY still takes :func:`fast_odometry`.
    """
    out: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        if n - i < 12 or data[i] != 0xFD:
            return None
        end = i + data[i + 1] + 12 + (13 if data[i + 2] & 0x01 else 0)
        if end > n:
            return None
        out.append(data[i:end])
        i = end
    return out

__all__ = ["FastOdometry", "StateSample", "fast_odometry", "frames_v2", "state_from_odometry"]
