"""The vehicle end's MAVLink codec of the simulator link: it packs the flight vehicle's
sensors and truth and decodes a lone HIL_ACTUATOR_CONTROLS frame (the autopilot end's codec is
:mod:`~quadsil.bridge.simulator_link.hil_codec`, the other direction). Fields: docs/hil-step.md.

* HIL_SENSOR (107), ``id`` 0: accel/gyro FRD every IMU step (fields_updated 63), + 448 when
  the mag sample is new, + 6656 (abs_pressure, pressure_alt, temperature) when the baro
  sample is new. Pressure in hPa.
* HIL_GPS (113): ``time_usec`` in UTC Unix microseconds, eph/epv as accuracy in cm, velocities
  in cm/s NED, cog in cdeg.
* HIL_STATE_QUATERNION (115): truth, attitude FRD->NED, rates FRD, velocity cm/s NED,
  acceleration NED in m/s^2 * 1000. HEARTBEAT at 1 Hz (PX4 ignores it).

Frames are converted only through ``quadsil.bridge.frames``; integer fields are clamped to
their wire range. The two 250 Hz messages are packed by compiled code into a preallocated
buffer (:mod:`~quadsil.bridge.simulator_link.hil_pack`), HIL_GPS and the heartbeat by
pymavlink's ``send`` into the same buffer: byte for byte what ``MAVLink.send`` produces
(pinned by tests/test_hil_messages.py).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.frames import FlatLocalTangentPlane, enu_to_ned_xyz
from quadsil.bridge.mavlink.mavlink_v2 import lone_frame_payload
from quadsil.bridge.simulator_link.hil_pack import (
    MAX_FRAME,
    float32_scratch,
    pack_hil_sensor,
    pack_hil_state_quaternion,
)
from quadsil.vehicle.flight_vehicle import FlightVehicle, SensorFrame

#: HIL_SENSOR fields_updated groups (PX4 SimulatorMavlink.hpp SensorSource).
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_IMU = FIELDS_ACCEL | FIELDS_GYRO  # 63
FIELDS_MAG = 0b111000000  # 448
FIELDS_BARO = 0b1101000000000  # 6656: abs_pressure | pressure_alt | temperature

MAV_MODE_FLAG_SAFETY_ARMED = 128
_ZERO3 = (0.0, 0.0, 0.0)
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP = 1


def _i16(v: float) -> int:
    if v != v:
        return 0
    return -32767 if v < -32767 else (32767 if v > 32767 else int(round(v)))


def _u16(v: float, hi: int = 65534) -> int:
    if v != v:
        return 0
    return 0 if v < 0 else (hi if v > hi else int(round(v)))


def _i32(v: float) -> int:
    if v != v:
        return 0
    return -2147483647 if v < -2147483647 else (2147483647 if v > 2147483647 else int(round(v)))


_GPS = mavlink2.MAVLink_hil_gps_message
_ACTUATORS = mavlink2.MAVLink_hil_actuator_controls_message
_ACTUATORS_LEN = _ACTUATORS.unpacker.size  # 81


def decode_actuator_frame(data: bytes) -> tuple[int, tuple, int] | None:
    """(time_usec, controls[16], mode) if ``data`` is exactly one valid unsigned MAVLink 2
    HIL_ACTUATOR_CONTROLS frame, else None (then let pymavlink's parser have it)."""
    payload = lone_frame_payload(data, _ACTUATORS.id, _ACTUATORS.crc_extra, _ACTUATORS_LEN)
    if payload is None:
        return None
    v = _ACTUATORS.unpacker.unpack_from(payload)
    return v[0], v[2:18], v[18]


class _FrameBuffer:
    """File-like sink: the step's frames in one preallocated byte array (the compiled
    packers write into it, pymavlink's ``send`` through :meth:`write`), taken for one
    ``sendall``."""

    __slots__ = ("buf", "pos")

    def __init__(self, size: int = 4096) -> None:
        self.buf = np.zeros(size, np.uint8)
        self.pos = 0

    def room(self, n: int) -> None:
        """Make room for ``n`` more bytes."""
        if self.pos + n > len(self.buf):
            grown = np.zeros(2 * (self.pos + n), np.uint8)
            grown[: self.pos] = self.buf[: self.pos]
            self.buf = grown

    def write(self, data: bytes) -> None:
        n = len(data)
        self.room(n)
        self.buf[self.pos : self.pos + n] = np.frombuffer(data, np.uint8)
        self.pos += n

    def take(self) -> bytes:
        data = self.buf[: self.pos].tobytes()
        self.pos = 0
        return data


class HilEncoder:
    """Packs one connection's outgoing HIL stream (own sequence numbers, MAVLink 2)."""

    def __init__(self, vehicle: FlightVehicle, system_id: int, component_id: int = 200) -> None:
        self.vehicle = vehicle
        home = vehicle.config.home
        self.ltp = FlatLocalTangentPlane(home.lat_deg, home.lon_deg, home.alt_amsl_m)
        self._out = _FrameBuffer()
        self.mav = mavlink2.MAVLink(self._out, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._bits = float32_scratch()
        # load the compiled packers now (from numba's cache), not in the first lockstep step
        scratch = np.zeros(MAX_FRAME, np.uint8)
        pack_hil_sensor(scratch, 0, 0, 1, 1, 0, _ZERO3, _ZERO3, _ZERO3, 0.0, 0.0, 0.0, 0,
                        self._bits)
        pack_hil_state_quaternion(scratch, 0, 0, 1, 1, 0, (1.0,) + (0.0,) * 12, _ZERO3, 0.0,
                                  0.0, 0.0, self._bits)
        f = vehicle.frame
        # Last mag (FLU) / baro values, re-sent (with their group bit clear) when not new.
        self._mag = (0.0, 0.0, 0.0)
        self._baro = (0.0, 0.0, 0.0)
        if f.mag is not None:
            self._mag = f.mag.field_flu_gauss
        if f.baro is not None:
            self._baro = (f.baro.pressure_pa * 0.01, f.baro.pressure_alt_m, f.baro.temperature_c)

    def take(self) -> bytes:
        """The bytes packed since the last call."""
        return self._out.take()

    def sensor(self, time_usec: int, frame: SensorFrame) -> None:
        """HIL_SENSOR (+ HIL_GPS when the frame has a fix is done by :meth:`gps`)."""
        imu = frame.imu
        fields = 0
        accel = gyro = _ZERO3
        if imu is not None:
            accel, gyro = imu.accel_flu_m_s2, imu.gyro_flu_rad_s
            fields = FIELDS_IMU
        if frame.mag is not None:
            self._mag = frame.mag.field_flu_gauss
            fields |= FIELDS_MAG
        if frame.baro is not None:
            b = frame.baro
            self._baro = (b.pressure_pa * 0.01, b.pressure_alt_m, b.temperature_c)
            fields |= FIELDS_BARO
        p_hpa, p_alt, temp = self._baro
        out, mav = self._out, self.mav
        out.room(MAX_FRAME)
        out.pos = pack_hil_sensor(out.buf, out.pos, mav.seq, mav.srcSystem, mav.srcComponent,
                                  time_usec, accel, gyro, self._mag, p_hpa, p_alt, temp, fields,
                                  self._bits)  # fmt: skip
        mav.seq = (mav.seq + 1) & 0xFF

    def gps(self, utc_usec: int, frame: SensorFrame) -> None:
        """HIL_GPS for the frame's fix (exact geodetic conversion), if it has one."""
        g = frame.gps
        if g is None:
            return
        e, n, u = g.pos_enu_m
        lat, lon, alt = self.ltp.geodetic_from_enu((e, n, u))
        vn, ve, vd = enu_to_ned_xyz(*g.vel_enu_m_s)
        speed = math.hypot(vn, ve)
        cog = math.degrees(math.atan2(ve, vn)) % 360.0
        msg = _GPS(
            utc_usec,
            g.fix_type,
            _i32(lat * 1e7),
            _i32(lon * 1e7),
            _i32(alt * 1e3),
            _u16(g.eph_m * 100.0),
            _u16(g.epv_m * 100.0),
            _u16(speed * 100.0),
            _i16(vn * 100.0),
            _i16(ve * 100.0),
            _i16(vd * 100.0),
            _u16(cog * 100.0, 35999),
            g.satellites,
            0,
            0,
        )
        self.mav.send(msg)  # 10 Hz: pymavlink's own path

    def groundtruth(self, time_usec: int) -> None:
        """HIL_STATE_QUATERNION from the vehicle's true state."""
        body = self.vehicle.body
        x = body.x
        lat, lon, alt = self.ltp.geodetic_from_enu_xyz(x[0], x[1], x[2])
        out, mav = self._out, self.mav
        out.room(MAX_FRAME)
        out.pos = pack_hil_state_quaternion(out.buf, out.pos, mav.seq, mav.srcSystem,
                                            mav.srcComponent, time_usec, tuple(x),
                                            body.accel_enu_m_s2, lat, lon, alt, self._bits)
        mav.seq = (mav.seq + 1) & 0xFF

    def heartbeat(self) -> None:
        """A simulator HEARTBEAT (MAV_TYPE_GENERIC, no autopilot)."""
        self.mav.send(
            mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_GENERIC,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavlink2.MAV_STATE_ACTIVE,
                3,
            )
        )
