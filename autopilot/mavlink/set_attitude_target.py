"""SET_ATTITUDE_TARGET (82) as the embedded autopilot's links read it: an unsigned MAVLink 2
frame alone in its datagram becomes an :class:`AttitudeTarget`, a record of the message's
fields with the message methods the receive path calls, unpacked in one ``struct`` call.

The offboard client answers every ODOMETRY with one such setpoint (250 Hz in the offboard
lockstep); pymavlink's message object costs several times the rest of its decoding to build.
The record carries what pymavlink's ``MAVLink.decode`` would give the handlers (the same field
values, ``q`` as a list) plus ``thrust_body``, the upstream extension (payload bytes 39-50)
pymavlink's bundled dialect lacks. Anything else (signed, several frames, another message, a
bad checksum) is left to the link's other decoders; tests compare the record with pymavlink's
message.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.mavlink.mavlink_v2 import lone_frame_payload

M = mavlink2

MSG_ID = M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
CRC_EXTRA = M.MAVLink_set_attitude_target_message.crc_extra
#: The payload with its extension: time_boot_ms, q[4], the three body rates, thrust, target
#: system and component, type_mask (pymavlink's wire order), then thrust_body[3].
PAYLOAD = struct.Struct("<I4f4fBBB3f")


class AttitudeTarget:
    """One received SET_ATTITUDE_TARGET (see module doc)."""

    __slots__ = ("time_boot_ms", "target_system", "target_component", "type_mask", "q",
                 "body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust", "thrust_body",
                 "_src_system", "_src_component", "_seq", "_msgbuf")  # fmt: skip

    def get_type(self) -> str:
        return "SET_ATTITUDE_TARGET"

    def get_msgId(self) -> int:  # noqa: N802 (pymavlink's spelling)
        return MSG_ID

    def get_srcSystem(self) -> int:  # noqa: N802
        return self._src_system

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._src_component

    def get_seq(self) -> int:
        return self._seq

    def get_msgbuf(self) -> bytes:
        return self._msgbuf

    def to_dict(self) -> dict:
        """pymavlink's ``to_dict`` of the message (without the extension)."""
        return {"mavpackettype": "SET_ATTITUDE_TARGET",
                **{name: getattr(self, name) for name in M.MAVLink_set_attitude_target_message
                   .fieldnames}}  # fmt: skip


def decode_attitude_target(parser: mavlink2.MAVLink, data: bytes) -> AttitudeTarget | None:
    """``data`` as an :class:`AttitudeTarget` when it is exactly one unsigned MAVLink 2
    SET_ATTITUDE_TARGET frame with a good checksum and ``parser`` checks no signatures, else
    None. Counted on ``parser`` as its ``parse_buffer`` would count the frame."""
    if parser.signing.secret_key is not None:
        return None
    payload = lone_frame_payload(data, MSG_ID, CRC_EXTRA, PAYLOAD.size)
    if payload is None:
        return None
    (ms, q0, q1, q2, q3, roll_rate, pitch_rate, yaw_rate, thrust, target_system,
     target_component, type_mask, tb0, tb1, tb2) = PAYLOAD.unpack_from(payload)  # fmt: skip
    m = AttitudeTarget()
    m.time_boot_ms, m.target_system, m.target_component, m.type_mask = (
        ms, target_system, target_component, type_mask)
    m.q = [q0, q1, q2, q3]
    m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust = (
        roll_rate, pitch_rate, yaw_rate, thrust)
    m.thrust_body = (tb0, tb1, tb2)
    m._seq, m._src_system, m._src_component, m._msgbuf = data[4], data[5], data[6], data
    parser.total_bytes_received += len(data)
    parser.total_packets_received += 1
    return m
