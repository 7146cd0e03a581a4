"""The offboard node's setpoint output: SET_ATTITUDE_TARGET (82) with attitude and thrust.

One setpoint is a NED/FRD attitude quaternion (w, x, y, z) and a normalised thrust in [0, 1],
stamped with the time_boot_ms of the state sample it answers; type_mask
:data:`ATTITUDE_AND_THRUST` tells the autopilot to ignore the three body rates.
:func:`attitude_target_frame` gives the bytes pymavlink's ``send`` would, packed and framed
without it (unsigned links); :func:`attitude_target_message` is the message for a signing
pymavlink sender.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.mavlink.mavlink_v2 import frame_payload_v2

M = mavlink2

ATTITUDE_AND_THRUST = 7  # type_mask: ignore the three body rates
#: SET_ATTITUDE_TARGET's wire layout (time_boot_ms, q[4], the three body rates, thrust,
#: target system and component, type_mask: pymavlink's ``pack`` order)
_SET_ATTITUDE_TARGET = M.MAVLink_set_attitude_target_message.unpacker
_SET_ATTITUDE_TARGET_ID = M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SET_ATTITUDE_TARGET_CRC_EXTRA = M.MAVLink_set_attitude_target_message.crc_extra


def _time_boot_ms(time_usec: int) -> int:
    return (time_usec // 1000) & 0xFFFFFFFF


def attitude_target_frame(mav: mavlink2.MAVLink, time_usec: int, q_ned_frd, thrust: float,
                          target_system: int, target_component: int) -> bytes:
    """One unsigned MAVLink 2 SET_ATTITUDE_TARGET frame from ``mav`` (its ids, its next
    sequence number): the bytes of ``mav.send``, at a fifth of its cost."""
    qw, qx, qy, qz = (float(v) for v in q_ned_frd)
    payload = _SET_ATTITUDE_TARGET.pack(
        _time_boot_ms(time_usec), qw, qx, qy, qz, 0.0, 0.0, 0.0, float(thrust), target_system,
        target_component, ATTITUDE_AND_THRUST,
    )  # fmt: skip
    return frame_payload_v2(mav, _SET_ATTITUDE_TARGET_ID, _SET_ATTITUDE_TARGET_CRC_EXTRA, payload)


def attitude_target_message(time_usec: int, q_ned_frd, thrust: float, target_system: int,
                            target_component: int) -> mavlink2.MAVLink_set_attitude_target_message:
    """The same setpoint as a pymavlink message (for ``mav.send``, e.g. when signing)."""
    return M.MAVLink_set_attitude_target_message(
        _time_boot_ms(time_usec), target_system, target_component, ATTITUDE_AND_THRUST,
        [float(v) for v in q_ned_frd], 0.0, 0.0, 0.0, float(thrust),
    )  # fmt: skip


__all__ = ["ATTITUDE_AND_THRUST", "attitude_target_frame", "attitude_target_message"]
