"""The autopilot end's MAVLink 2 codec of the simulator link: it parses the vehicle's
HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION and packs HIL_ACTUATOR_CONTROLS (the vehicle
end's codec is :mod:`~quadsil.bridge.simulator_link.hil_messages`, the other direction).

:class:`HilParser` frames the TCP byte stream itself without a pymavlink message object per
frame, checks the CRC (:func:`quadsil.bridge.mavlink.mavlink_v2.mavlink_crc` with pymavlink's
CRC extras) and unpacks with pymavlink's ``struct`` layouts (MAVLink 2 truncates trailing
zeros, so payloads are zero-padded first). Other valid frames are skipped; invalid bytes (bad
CRC, unknown ids, MAVLink 1) are counted and skipped one byte at a time until in sync again.
HIL_ACTUATOR_CONTROLS is packed by compiled code
(:func:`quadsil.bridge.simulator_link.hil_pack.pack_hil_actuator_controls`).
"""

from __future__ import annotations

import struct
from collections import namedtuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.mavlink.mavlink_v2 import mavlink_crc
from quadsil.bridge.simulator_link.hil_pack import (
    ACTUATORS_FRAME,
    float32_scratch,
    pack_hil_actuator_controls,
)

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


class HilEncoder:
    """Packs HIL_ACTUATOR_CONTROLS frames (MAVLink 2, unsigned) for one system id, compiled
    into one buffer (``hil_pack.pack_hil_actuator_controls``: the bytes of pymavlink's
    ``send``); the packer is loaded when the encoder is built."""

    def __init__(self, system_id: int, component_id: int = 1) -> None:
        self.system_id, self.component_id = system_id & 0xFF, component_id & 0xFF
        self.seq = 0
        self._buf = np.zeros(ACTUATORS_FRAME, np.uint8)
        self._view = memoryview(self._buf)
        self._bits = float32_scratch()
        # the compiled packer loaded (or compiled) now, not at the first step
        pack_hil_actuator_controls(self._buf, 0, 0, 0, 0, 0, (0.0,) * 4, False, 0, 0,
                                   self._bits)

    def actuator_frame(self, time_usec: int, motors: tuple[float, float, float, float],
                       armed: bool, mode: int, flags: int) -> memoryview:
        """The frame answering ``time_usec``: controls 1..4 ``motors`` clamped to [0, 1]
        when ``armed``, else all zero; valid until the next call."""
        end = pack_hil_actuator_controls(self._buf, 0, self.seq, self.system_id,
                                         self.component_id, time_usec, motors, armed, mode,
                                         flags, self._bits)  # fmt: skip
        self.seq = (self.seq + 1) & 0xFF
        return self._view[:end]
