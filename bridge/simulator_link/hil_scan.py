"""The autopilot end's scan of the simulator link's TCP byte stream, compiled (numba): the
MAVLink 2 frames a buffer holds, found and checked in one call.

:func:`scan_frames` walks the buffer as :class:`~quadsil.bridge.simulator_link.hil_codec.HilParser`
documents: a frame starts at a 0xFD byte; bytes before one are stray; a frame whose message id
has no CRC extra (``crc_extra`` below 0 there: not a message of pymavlink's common dialect) or
whose CRC-16/MCRF4XX (the checksum of :mod:`~quadsil.bridge.mavlink.mavlink_v2`, computed by
``hil_pack.crc_mcrf4xx``) does not match is bad, and the scan goes on one byte after its start;
a frame not yet whole ends the scan. The good frames' (message id, payload start, payload
length) go to ``frames``; the caller unpacks the ones it wants.
"""

from __future__ import annotations

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.hil_pack import crc_mcrf4xx

STX_V2 = 0xFD
HEADER_LEN = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid x3
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

#: What the scan's last error code stands for (HilParser.last_error).
ERRORS = ("", "bytes outside a MAVLink 2 frame", "unknown message id", "bad CRC")


def crc_extras() -> np.ndarray:
    """The CRC extra of every message id of pymavlink's common dialect (-1: no such id)."""
    table = np.full(max(mavlink2.mavlink_map) + 1, -1, np.int16)
    for msgid, cls in mavlink2.mavlink_map.items():
        table[msgid] = cls.crc_extra
    return table


@numba.njit(cache=True)
def scan_frames(buf: np.ndarray, start: int, crc_extra: np.ndarray,
                frames: np.ndarray) -> tuple[int, int, int, int, int]:
    """The good frames of ``buf[start:]`` (uint8) in ``frames`` (int64, one row per frame:
    message id, payload start, payload length), at most its rows; returns (frames found,
    where the scan stopped: the first byte not consumed, stray bytes, bad frames, the last
    error's code in :data:`ERRORS`, 0 for none)."""
    n = buf.shape[0]
    i = start
    count = bad_bytes = bad_frames = error = 0
    while True:
        j = i
        while j < n and buf[j] != STX_V2:
            j += 1
        if j >= n:
            bad_bytes += n - i
            i = n
            break
        if j > i:
            bad_bytes += j - i
            error = 1
        i = j
        if n - i < HEADER_LEN + 2:
            break
        plen = int(buf[i + 1])
        total = HEADER_LEN + plen + 2 + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
        if n - i < total:
            break
        msgid = int(buf[i + 7]) | (int(buf[i + 8]) << 8) | (int(buf[i + 9]) << 16)
        extra = crc_extra[msgid] if msgid < crc_extra.shape[0] else -1
        end = i + HEADER_LEN + plen
        if extra < 0 or crc_mcrf4xx(buf, i + 1, end, extra) != (int(buf[end])
                                                                | (int(buf[end + 1]) << 8)):
            bad_frames += 1
            error = 2 if extra < 0 else 3
            i += 1
            continue
        if count == frames.shape[0]:
            break  # no row left: the rest at the next call
        frames[count, 0] = msgid
        frames[count, 1] = i + HEADER_LEN
        frames[count, 2] = plen
        count += 1
        i += total
    return count, i, bad_bytes, bad_frames, error


__all__ = ["ERRORS", "crc_extras", "scan_frames"]
