"""MAVLink 2 framing for the fast paths that pack or check frames without pymavlink's
``MAVLink.send`` and parser: the vehicle's HIL link (``hil_messages``), the autopilot's HIL
codec and UDP links, and the offboard node.

The frame layout and the checksum for Python callers, byte for byte what pymavlink makes
(pinned by tests/test_hil_messages.py and tests/test_link_fastpath.py); the vehicle's compiled
HIL packers frame into their buffer with the same layout in compiled code
(bridge/simulator_link/hil_pack.py ``_frame``, pinned by the same tests). It is kept apart from
``hil_messages``, which imports the vehicle model, so that the autopilot and the node can
frame messages without importing the vehicle.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

HEADER = struct.Struct("<BBBBBBBHB")  # STX, len, incompat, compat, seq, sysid, compid, msgid
CRC16 = struct.Struct("<H")
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's CRC-16/MCRF4XX, if pymavlink has it
_BYTE = tuple(bytes((i,)) for i in range(256))  # the CRC extra as one byte, prebuilt


def mavlink_crc(data: bytes | bytearray | memoryview, crc_extra: int) -> int:
    """MAVLink's CRC-16/MCRF4XX of a frame's header and payload (``data``: everything after
    the start byte, before the checksum) with the message's CRC extra."""
    if _MCRF4XX is not None:  # no copy: fastcrc reads any buffer and chains its state
        return _MCRF4XX(_BYTE[crc_extra], _MCRF4XX(data, 0xFFFF))
    c = mavlink2.x25crc(bytes(data))
    c.accumulate(bytes((crc_extra,)))
    return c.crc


def lone_frame_payload(data: bytes | bytearray, msgid: int, crc_extra: int,
                       size: int) -> bytes | bytearray | None:
    """The payload of ``data``, zero-padded to ``size`` bytes (MAVLink 2 trims trailing
    zeros), when ``data`` is exactly one unsigned MAVLink 2 frame of message ``msgid`` with a
    good checksum under ``crc_extra``; else None (then pymavlink's parser has it)."""
    n = len(data)
    if (n < 12 or data[0] != 253 or data[2] != 0 or n != data[1] + 12
            or (data[7] | (data[8] << 8) | (data[9] << 16)) != msgid):
        return None
    if data[n - 2] | (data[n - 1] << 8) != mavlink_crc(memoryview(data)[1 : n - 2], crc_extra):
        return None
    payload = data[10 : n - 2]
    if len(payload) < size:
        payload += bytes(size - len(payload))
    return payload


def frame_payload_v2(mav: mavlink2.MAVLink, msgid: int, crc_extra: int, payload: bytes) -> bytes:
    """A MAVLink 2 frame of message ``msgid`` around its packed payload, as ``mav.send``
    would make it (trailing zeros trimmed, mav's ids and sequence number, CRC extra); bumps
    mav.seq. Unsigned: signing needs pymavlink's ``send``."""
    body = payload.rstrip(b"\x00") or payload[:1]
    frame = HEADER.pack(253, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent,
                        msgid & 0xFFFF, msgid >> 16) + body  # fmt: skip
    mav.seq = (mav.seq + 1) & 0xFF
    return frame + CRC16.pack(mavlink_crc(frame[1:], crc_extra))
