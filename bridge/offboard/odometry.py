"""The offboard node's state input: ODOMETRY (331) from the API link as paper-model state.

:func:`state_from_odometry` turns one ODOMETRY (NED position, FRD->NED attitude, velocity in
BODY_FRD or LOCAL_NED, FRD body rates) into a :class:`StateSample`: the paper model's 12-state
(model/paper_model.py S_* slots: world ENU, ZYX Euler angles and their rates) with the sample's
time_usec, in one compiled call of bridge/frames.py's scalar conversions.

:func:`fast_odometry` decodes an unsigned MAVLink 2 ODOMETRY frame without pymavlink's parser
(the 250 Hz stream; every other message is rare), and :func:`frames_v2` cuts a datagram of
several frames (the autopilot sends one datagram per poll, autopilot/mavlink/udp_link.py) so
that an ODOMETRY sharing it still takes the fast decoder.
"""

from __future__ import annotations

import math
import struct
import types
from dataclasses import dataclass

import numba
import numpy as np
from numba.core.registry import CPUDispatcher
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge import frames
from quadsil.bridge.mavlink.mavlink_v2 import lone_frame_payload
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
_BODY_FRAMES = (M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_NED)


@dataclass(frozen=True)
class StateSample:
    """One estimator sample, converted to quadsil's frames."""

    time_usec: int
    x12: np.ndarray  # S_* slots, world ENU, ZYX Euler (paper model state)
    q_enu_flu: tuple[float, float, float, float]


# bridge/frames.py's scalar conversions, compiled for the kernel below (the same source; the
# FRD->NED to FLU->ENU attitude map is the same closed form both ways, frames.py).
_vector_frd_to_ned = numba.njit(cache=True)(frames.vector_frd_to_ned)
_quat_ned_frd_to_enu_flu = numba.njit(cache=True)(frames.quat_enu_flu_to_ned_frd_wxyz)
_euler_zyx_from_quat = numba.njit(cache=True)(frames.euler_zyx_from_quat)
_flu_to_frd = numba.njit(cache=True)(frames.flu_to_frd_xyz)
_euler_rates_zyx = numba.njit(cache=True)(frames.euler_rates_zyx)
_ned_to_enu = numba.njit(cache=True)(frames.ned_to_enu_xyz)


@numba.njit(cache=True)
def odometry_state12(qw: float, qx: float, qy: float, qz: float, px: float, py: float,
                     pz: float, vx: float, vy: float, vz: float, rr: float, pr: float,
                     yr: float, body_velocity: bool,
                     x: np.ndarray) -> tuple[bool, float, float, float, float]:  # fmt: skip
    """ODOMETRY's fields (NED position, FRD->NED attitude, velocity in the body FRD frame when
    ``body_velocity`` else in NED, FRD rates) -> the 12-state in S_* slots, written into
    ``x``, and (usable, the FLU->ENU quaternion). Not usable: a non-finite field or a
    quaternion norm outside (0.5, 1.5); ``x`` is then left as it was.

    Scalars out, the state through ``x``: numba boxing a returned tuple that holds an array
    can turn a KeyboardInterrupt raised meanwhile (``quadsil fly``'s signal handler) into a
    SystemError."""
    # all finite: each times 0 is 0 (an inf or a NaN gives NaN), and a sum of zeros is 0
    if not math.isfinite(qw * 0.0 + qx * 0.0 + qy * 0.0 + qz * 0.0 + px * 0.0 + py * 0.0
                         + pz * 0.0 + vx * 0.0 + vy * 0.0 + vz * 0.0 + rr * 0.0 + pr * 0.0
                         + yr * 0.0):  # fmt: skip
        return False, 1.0, 0.0, 0.0, 0.0
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not 0.5 < norm < 1.5:
        return False, 1.0, 0.0, 0.0, 0.0
    q_ned_frd = (qw / norm, qx / norm, qy / norm, qz / norm)
    vel_ned = _vector_frd_to_ned(q_ned_frd, (vx, vy, vz)) if body_velocity else (vx, vy, vz)
    q = _quat_ned_frd_to_enu_flu(q_ned_frd[0], q_ned_frd[1], q_ned_frd[2], q_ned_frd[3])
    phi, theta, psi = _euler_zyx_from_quat(q)
    phid, thetad, psid = _euler_rates_zyx(phi, theta, _flu_to_frd(rr, pr, yr))  # one flip
    x[S_X], x[S_Y], x[S_Z] = _ned_to_enu(px, py, pz)
    x[S_XD], x[S_YD], x[S_ZD] = _ned_to_enu(vel_ned[0], vel_ned[1], vel_ned[2])
    x[S_PHI], x[S_THETA], x[S_PSI] = phi, theta, psi
    x[S_PHID], x[S_THETAD], x[S_PSID] = phid, thetad, psid
    return True, q[0], q[1], q[2], q[3]


def interpreted_odometry_state12():
    """:func:`odometry_state12`'s own source run by the interpreter over bridge/frames.py's
    interpreted conversions (every compiled helper replaced by the function it compiles):
    the baseline the tests and ``quadsil bench step`` compare the kernel with."""
    names = {k: v.py_func if isinstance(v, CPUDispatcher) else v for k, v in globals().items()}
    return types.FunctionType(odometry_state12.py_func.__code__, names)


def state_from_odometry(msg) -> StateSample | None:
    """ODOMETRY (NED position, FRD->NED attitude, velocity in BODY_FRD or LOCAL_NED, FRD
    rates) -> the paper model's 12-state in ENU / ZYX Euler; None if not usable.

    One call of the compiled :func:`odometry_state12` (bridge/frames.py's conversions): this
    runs at 250 Hz of simulated time, several times faster than real time.
    """
    qw, qx, qy, qz = msg.q
    x = np.empty(N_STATE)
    ok, w, a, b, c = odometry_state12(
        float(qw), float(qx), float(qy), float(qz), float(msg.x), float(msg.y), float(msg.z),
        float(msg.vx), float(msg.vy), float(msg.vz), float(msg.rollspeed),
        float(msg.pitchspeed), float(msg.yawspeed), int(msg.child_frame_id) in _BODY_FRAMES, x)
    return StateSample(int(msg.time_usec), x, (w, a, b, c)) if ok else None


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


_ODOMETRY = M.MAVLink_odometry_message
_ODOMETRY_ID = M.MAVLINK_MSG_ID_ODOMETRY
_ODOMETRY_SIZE = _ODOMETRY.unpacker.size
#: The fields the node reads, straight from the payload: time_usec, x, y, z, q[4], vx, vy, vz,
#: rollspeed, pitchspeed, yawspeed lead the wire layout; child_frame_id is one byte further on.
_ODOMETRY_HEAD = struct.Struct("<Qfff4fffffff")
_CHILD_FRAME_AT = struct.calcsize("<Qfff4fffffff21f21fB")
if not _ODOMETRY.unpacker.format.startswith("<Qfff4fffffff21f21fBB") or list(
        _ODOMETRY.ordered_fieldnames[:15]) != ["time_usec", "x", "y", "z", "q", "vx", "vy",
        "vz", "rollspeed", "pitchspeed", "yawspeed", "pose_covariance",
        "velocity_covariance", "frame_id", "child_frame_id"]:  # fmt: skip
    raise ImportError("pymavlink's ODOMETRY layout is not the one fast_odometry reads")


def fast_odometry(data: bytes) -> FastOdometry | None:
    """``data`` as one ODOMETRY when it is exactly one unsigned MAVLink 2 ODOMETRY frame with a
    good CRC, else None (then pymavlink parses it).

    pymavlink parses byte by byte and builds a message object with both 21-float covariance
    lists; ODOMETRY comes at 250 Hz of simulated time, several times faster than real time,
    and every other message is rare. The CRC is X.25 with the message's CRC_EXTRA, as in
    :mod:`quadsil.bridge.simulator_link.hil_codec`; MAVLink 2 drops trailing zero bytes of the
    payload, so it is padded back before unpacking.
    """
    payload = lone_frame_payload(data, _ODOMETRY_ID, _ODOMETRY.crc_extra, _ODOMETRY_SIZE)
    if payload is None:
        return None
    msg = FastOdometry()
    (msg.time_usec, msg.x, msg.y, msg.z, qw, qx, qy, qz, msg.vx, msg.vy, msg.vz,
     msg.rollspeed, msg.pitchspeed, msg.yawspeed) = _ODOMETRY_HEAD.unpack_from(payload)
    msg.q = (qw, qx, qy, qz)
    msg.child_frame_id = payload[_CHILD_FRAME_AT]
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

__all__ = ["FastOdometry", "StateSample", "fast_odometry", "frames_v2",
           "interpreted_odometry_state12", "odometry_state12", "state_from_odometry"]
