"""A fast MAVLink 2 codec for the three HIL messages the autopilot reads and the one it sends.

pymavlink builds a message object per frame and parses byte by byte (px4-mavlink.md E2);
at 250 Hz lockstep and well over 10x real time that is a measurable share of the step. This
codec frames the TCP byte stream itself, checks the CRC (X.25/MCRF4XX with each message's
CRC_EXTRA: ``bridge/mavlink_v2.mavlink_crc``, with pymavlink's message definitions) and unpacks
HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION with precompiled ``struct`` formats (MAVLink 2
truncates trailing zero bytes, so payloads are zero-padded first). Other valid frames are
skipped; invalid bytes (bad CRC, unknown ids, MAVLink 1) are counted and skipped one byte at
a time until the stream is in sync again. HIL_ACTUATOR_CONTROLS is packed the same way.
"""

from __future__ import annotations

import struct
from types import SimpleNamespace

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.mavlink.mavlink_v2 import mavlink_crc

STX_V2 = 0xFD
HEADER_LEN = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid x3
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

class _Decoder:
    """Unpacks one message type into a SimpleNamespace with the MAVLink field names."""

    def __init__(self, cls) -> None:
        self.type = cls.msgname
        self.crc_extra = cls.crc_extra
        self.struct = cls.unpacker
        self.size = cls.unpacker.size
        self.names = list(cls.ordered_fieldnames)
        self.lengths = list(cls.array_lengths)
        self.simple = all(n == 0 for n in self.lengths)

    def decode(self, payload: bytes) -> SimpleNamespace:
        if len(payload) < self.size:
            payload = payload + bytes(self.size - len(payload))
        vals = self.struct.unpack_from(payload)
        if self.simple:
            d = dict(zip(self.names, vals, strict=True))
        else:
            d = {}
            i = 0
            for name, n in zip(self.names, self.lengths, strict=True):
                if n:
                    d[name] = vals[i : i + n]
                    i += n
                else:
                    d[name] = vals[i]
                    i += 1
        d["mtype"] = self.type
        return SimpleNamespace(**d)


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

    def feed(self, data: bytes) -> list[SimpleNamespace]:
        buf = self.buf
        buf += data
        out: list[SimpleNamespace] = []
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
        self.sysid = system_id & 0xFF
        self.compid = component_id & 0xFF
        self.seq = 0

    def actuator_controls(self, time_usec: int, controls, mode: int, flags: int) -> bytes:
        payload = _ACT_STRUCT.pack(time_usec, flags, *controls, mode).rstrip(b"\x00") or b"\x00"
        header = bytes(
            (
                STX_V2,
                len(payload),
                0,
                0,
                self.seq,
                self.sysid,
                self.compid,
                _ACT_ID & 0xFF,
                (_ACT_ID >> 8) & 0xFF,
                _ACT_ID >> 16,
            )
        )
        self.seq = (self.seq + 1) & 0xFF
        crc = mavlink_crc(header[1:] + payload, _ACT.crc_extra)
        return header + payload + bytes((crc & 0xFF, crc >> 8))
