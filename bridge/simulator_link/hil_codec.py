"""The autopilot end's MAVLink 2 codec of the simulator link: it parses the vehicle's
HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION and packs HIL_ACTUATOR_CONTROLS (the vehicle
end's codec is :mod:`~quadsil.bridge.simulator_link.hil_messages`, the other direction).

:class:`HilParser` frames the TCP byte stream itself without a pymavlink message object per
frame, checks the CRC (:func:`quadsil.bridge.mavlink.mavlink_v2.mavlink_crc` with pymavlink's
CRC extras) and unpacks with pymavlink's ``struct`` layouts (MAVLink 2 truncates trailing
zeros, so payloads are zero-padded first). Other valid frames are skipped; invalid bytes (bad
CRC, unknown ids, MAVLink 1) are counted and skipped one byte at a time until in sync again.
Frames are packed by :func:`quadsil.bridge.mavlink.mavlink_v2.frame_payload_v2`.
"""

from __future__ import annotations

import struct
from collections import namedtuple

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.mavlink.mavlink_v2 import frame_payload_v2, mavlink_crc

STX_V2 = 0xFD
HEADER_LEN = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid x3
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

class _Decoder:
    """Unpacks one message type into a light message object: a named tuple with the MAVLink
    field names (arrays as tuples) and the message name as ``mtype``."""

    def __init__(self, cls) -> None:
        self.type = cls.msgname
        self.crc_extra = cls.crc_extra
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        self.names = list(cls.ordered_fieldnames)
        self.lengths = list(cls.array_lengths)
        self.simple = all(n == 0 for n in self.lengths)
        base = namedtuple(cls.msgname.lower(), self.names)
        self.message = type(cls.msgname.lower(), (base,), {"__slots__": (),
                                                          "mtype": cls.msgname})

    def decode(self, payload: bytes):
        if len(payload) < self.size:
            payload = payload + bytes(self.size - len(payload))
        vals = self.struct.unpack_from(payload)
        if self.simple:
            return self.message._make(vals)
        grouped = []
        i = 0
        for n in self.lengths:
            if n:
                grouped.append(vals[i : i + n])
                i += n
            else:
                grouped.append(vals[i])
                i += 1
        return self.message._make(grouped)


DECODERS = {
    mavlink2.MAVLINK_MSG_ID_HIL_SENSOR: _Decoder(mavlink2.MAVLink_hil_sensor_message),
    mavlink2.MAVLINK_MSG_ID_HIL_GPS: _Decoder(mavlink2.MAVLink_hil_gps_message),
    mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: _Decoder(
        mavlink2.MAVLink_hil_state_quaternion_message
    ),
}


class HilParser:
    """Incremental MAVLink 2 parser for the HIL link (see module doc)."""

    def __init__(self, wanted: set[int] | None = None) -> None:
        self.buf = bytearray()
        self.wanted = set(DECODERS) if wanted is None else set(wanted)
        self.bad_bytes = 0
        self.bad_frames = 0
        self.last_error = ""

    def feed(self, data: bytes) -> list:
        buf = self.buf
        buf += data
        out: list = []
        i = 0
        n = len(buf)
        crc_map = mavlink2.mavlink_map
        while True:
            j = buf.find(STX_V2, i)
            if j < 0:
                self.bad_bytes += n - i
                i = n
                break
            if j > i:
                self.bad_bytes += j - i
                self.last_error = "bytes outside a MAVLink 2 frame"
            i = j
            if n - i < HEADER_LEN + 2:
                break
            plen = buf[i + 1]
            total = HEADER_LEN + plen + 2 + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
            if n - i < total:
                break
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            dec = DECODERS.get(msgid)
            cls = crc_map.get(msgid) if dec is None else None
            extra = dec.crc_extra if dec is not None else (cls.crc_extra if cls else None)
            end = i + HEADER_LEN + plen
            crc = buf[end] | (buf[end + 1] << 8)
            if extra is None or mavlink_crc(buf[i + 1 : end], extra) != crc:
                self.bad_frames += 1
                self.last_error = "unknown message id" if extra is None else "bad CRC"
                i += 1
                continue
            if dec is not None and msgid in self.wanted:
                try:
                    out.append(dec.decode(bytes(buf[i + HEADER_LEN : end])))
                except struct.error as exc:
                    self.bad_frames += 1
                    self.last_error = f"cannot unpack {dec.type}: {exc}"
            i += total
        del buf[:i]
        if len(buf) > 1 << 16:  # never hold on to an unbounded tail
            self.bad_bytes += len(buf)
            buf.clear()
        return out


_ACT = mavlink2.MAVLink_hil_actuator_controls_message
_ACT_STRUCT = _ACT.unpacker
_ACT_ID = mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS


class HilEncoder:
    """Packs HIL_ACTUATOR_CONTROLS frames (MAVLink 2, unsigned) for one system id."""

    def __init__(self, system_id: int, component_id: int = 1) -> None:
        self.mav = mavlink2.MAVLink(
            None, srcSystem=system_id & 0xFF, srcComponent=component_id & 0xFF
        )

    def actuator_controls(self, time_usec: int, controls, mode: int, flags: int) -> bytes:
        payload = _ACT_STRUCT.pack(time_usec, flags, *controls, mode)
        return frame_payload_v2(self.mav, _ACT_ID, _ACT.crc_extra, payload)
