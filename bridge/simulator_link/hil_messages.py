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
their wire range. The 250 Hz messages are framed by ``quadsil.bridge.mavlink.mavlink_v2`` with
pymavlink's payload layouts, byte for byte what ``MAVLink.send`` produces (pinned by a test).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.frames import (
    FlatLocalTangentPlane,
    enu_to_ned_xyz,
    flu_to_frd_xyz,
    quat_enu_flu_to_ned_frd_wxyz,
)
from quadsil.bridge.mavlink.mavlink_v2 import (
    CRC16,
    frame_payload_v2,
    mavlink_crc,
)
from quadsil.vehicle.flight_vehicle import FlightVehicle, SensorFrame

#: HIL_SENSOR fields_updated groups (PX4 SimulatorMavlink.hpp SensorSource).
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_IMU = FIELDS_ACCEL | FIELDS_GYRO  # 63
FIELDS_MAG = 0b111000000  # 448
FIELDS_BARO = 0b1101000000000  # 6656: abs_pressure | pressure_alt | temperature

MAV_MODE_FLAG_SAFETY_ARMED = 128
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


_SENSOR = mavlink2.MAVLink_hil_sensor_message
_GPS = mavlink2.MAVLink_hil_gps_message
_STATE_Q = mavlink2.MAVLink_hil_state_quaternion_message
_HEARTBEAT = mavlink2.MAVLink_heartbeat_message
_ACTUATORS = mavlink2.MAVLink_hil_actuator_controls_message
_ACTUATORS_LEN = _ACTUATORS.unpacker.size  # 81


def frame_v2(mav: mavlink2.MAVLink, msg_cls, payload: bytes) -> bytes:
    """A MAVLink 2 frame of ``msg_cls`` around a packed payload (:func:`frame_payload_v2`)."""
    return frame_payload_v2(mav, msg_cls.id, msg_cls.crc_extra, payload)


def decode_actuator_frame(data: bytes) -> tuple[int, tuple, int] | None:
    """(time_usec, controls[16], mode) if ``data`` is exactly one valid unsigned MAVLink 2
    HIL_ACTUATOR_CONTROLS frame, else None (then let pymavlink's parser have it)."""
    n = len(data)
    if n < 12 or data[0] != 253 or data[2] != 0 or n != 12 + data[1]:
        return None
    if data[7] != _ACTUATORS.id or data[8] != 0 or data[9] != 0:
        return None
    if CRC16.unpack_from(data, n - 2)[0] != mavlink_crc(data[1:-2], _ACTUATORS.crc_extra):
        return None
    payload = data[10:-2]
    if len(payload) < _ACTUATORS_LEN:
        payload = payload + bytes(_ACTUATORS_LEN - len(payload))
    v = _ACTUATORS.unpacker.unpack(payload[:_ACTUATORS_LEN])
    return v[0], v[2:18], v[18]


class _Collect:
    """File-like sink that gathers packed frames for one ``sendall``."""

    __slots__ = ("parts",)

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.parts.append(buf)

    def take(self) -> bytes:
        data = b"".join(self.parts)
        self.parts.clear()
        return data


class HilEncoder:
    """Packs one connection's outgoing HIL stream (own sequence numbers, MAVLink 2)."""

    def __init__(self, vehicle: FlightVehicle, system_id: int, component_id: int = 200) -> None:
        self.vehicle = vehicle
        home = vehicle.config.home
        self.ltp = FlatLocalTangentPlane(home.lat_deg, home.lon_deg, home.alt_amsl_m)
        self._out = _Collect()
        self.mav = mavlink2.MAVLink(self._out, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        f = vehicle.frame
        # Last mag/baro values, re-sent (with their group bit clear) when not new.
        self._mag = (0.0, 0.0, 0.0)
        self._baro = (0.0, 0.0, 0.0)
        if f.mag is not None:
            self._mag = flu_to_frd_xyz(*f.mag.field_flu_gauss)
        if f.baro is not None:
            self._baro = (f.baro.pressure_pa * 0.01, f.baro.pressure_alt_m, f.baro.temperature_c)

    def take(self) -> bytes:
        """The bytes packed since the last call."""
        return self._out.take()

    def sensor(self, time_usec: int, frame: SensorFrame) -> None:
        """HIL_SENSOR (+ HIL_GPS when the frame has a fix is done by :meth:`gps`)."""
        imu = frame.imu
        fields = 0
        ax = ay = az = gx = gy = gz = 0.0
        if imu is not None:
            ax, ay, az = flu_to_frd_xyz(*imu.accel_flu_m_s2)
            gx, gy, gz = flu_to_frd_xyz(*imu.gyro_flu_rad_s)
            fields = FIELDS_IMU
        if frame.mag is not None:
            self._mag = flu_to_frd_xyz(*frame.mag.field_flu_gauss)
            fields |= FIELDS_MAG
        if frame.baro is not None:
            b = frame.baro
            self._baro = (b.pressure_pa * 0.01, b.pressure_alt_m, b.temperature_c)
            fields |= FIELDS_BARO
        mx, my, mz = self._mag
        p_hpa, p_alt, temp = self._baro
        self._out.parts.append(frame_v2(self.mav, _SENSOR, _SENSOR.unpacker.pack(
            time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, p_hpa, 0.0, p_alt, temp, fields, 0
        )))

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
        x = self.vehicle.body.x
        q = quat_enu_flu_to_ned_frd_wxyz(x[6], x[7], x[8], x[9])
        p, qr, r = flu_to_frd_xyz(x[10], x[11], x[12])
        lat, lon, alt = self.ltp.geodetic_from_enu_xyz(x[0], x[1], x[2])
        vn, ve, vd = enu_to_ned_xyz(x[3], x[4], x[5])
        an, ae, ad = enu_to_ned_xyz(*self.vehicle.body.accel_enu_m_s2)
        speed = _u16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0)
        self._out.parts.append(frame_v2(self.mav, _STATE_Q, _STATE_Q.unpacker.pack(
            time_usec, q[0], q[1], q[2], q[3], p, qr, r,
            _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1e3),
            _i16(vn * 100.0), _i16(ve * 100.0), _i16(vd * 100.0), speed, speed,
            _i16(an * 1000.0), _i16(ae * 1000.0), _i16(ad * 1000.0),
        )))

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
