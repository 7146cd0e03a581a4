"""MAVLink FTP of the embedded autopilot (PX4 ``mavlink_ftp.cpp``), without a file system.

PX4 announces the FTP capability and QGC/MAVSDK try it (component metadata, logs), so every
request is answered at once and clients fall back instead of waiting for timeouts: ACK for
TerminateSession/ResetSessions, NAK FileNotFound for the file opcodes (list, open, read, ...,
crc), NAK UnknownCommand otherwise. Payload layout per the MAVLink FTP spec (seq u16, session,
opcode, size, req_opcode, burst_complete, padding, offset u32, data[239]).
"""

from __future__ import annotations

import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.link_state import COMPONENT_ID, LinkState

M = mavlink2

# MAVLink FTP opcodes and errors (mavlink-devguide en/services/ftp.md)
_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS = 1, 2
_FTP_FILE_OPCODES = {3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15}  # list, open, read, ..., crc
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 7, 10


def answer_ftp(ls: LinkState, msg: Any, system_id: int) -> None:
    """Answer one FILE_TRANSFER_PROTOCOL request addressed to ``system_id`` on ``ls``."""
    if msg.target_system not in (0, system_id) or msg.target_component not in (
        0,
        COMPONENT_ID,
    ):
        return
    req = bytes(msg.payload)
    if len(req) < 12:
        return
    seq, session, opcode = struct.unpack_from("<HBB", req)
    if opcode in (_FTP_ACK, _FTP_NAK):
        return
    if opcode in (_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS):
        reply_opcode, size, data = _FTP_ACK, 0, b""
    elif opcode in _FTP_FILE_OPCODES:
        reply_opcode, size, data = _FTP_NAK, 1, bytes((_FTP_ERR_FILE_NOT_FOUND,))
    else:
        reply_opcode, size, data = _FTP_NAK, 1, bytes((_FTP_ERR_UNKNOWN_COMMAND,))
    header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, reply_opcode, size,
                         opcode, 0, 0, 0)  # fmt: skip
    payload = (header + data).ljust(251, b"\0")
    ls.send(
        M.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)
        )
    )
