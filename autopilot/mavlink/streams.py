"""Telemetry messages of the embedded autopilot, built from the flight core's Snapshot.

Each builder turns a :class:`~quadsil.autopilot.flight.core_api.Snapshot` into one pymavlink
message (or None when PX4 would have nothing to send, e.g. no global position yet). Fields are
filled as PX4's stream classes do (PX4 ``src/modules/mavlink/streams/*.hpp``).
:data:`DEFAULT_RATES_HZ` holds PX4's default rates per link mode
(``mavlink_main.cpp`` ``configure_streams_to_default``, with the SITL GCS overrides of
``px4-rc.mavlink``).
"""

from __future__ import annotations

import enum
import math
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.core_api import Snapshot
from quadsil.bridge.frames import vector_ned_to_frd
from quadsil.bridge.mavlink.px4_enums import (
    LandedState,
    Px4Mode,
)

M = mavlink2

MAV_AUTOPILOT_PX4 = 12
#: MAV_PROTOCOL_CAPABILITY bits PX4 sets (mavlink_main.cpp send_autopilot_capabilities):
#: MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT, PARAM_ENCODE_BYTEWISE, FTP,
#: SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, SET_ACTUATOR_TARGET,
#: FLIGHT_TERMINATION, COMPASS_CALIBRATION, MAVLINK2, MISSION_FENCE, MISSION_RALLY.
PX4_CAPABILITIES = 64767
#: PX4 version we claim: v1.15.0 official release, packed major<<24|minor<<16|patch<<8|type.
PX4_FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255


class LinkMode(enum.Enum):
    """PX4 mavlink instance modes used by SITL."""

    NORMAL = "normal"  # GCS link
    ONBOARD = "onboard"  # API / offboard link


_ID = {
    name: getattr(M, f"MAVLINK_MSG_ID_{name}")
    for name in [
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "ODOMETRY",
        "HIGHRES_IMU",
        "ALTITUDE",
        "VFR_HUD",
        "GPS_RAW_INT",
        "HOME_POSITION",
        "GPS_GLOBAL_ORIGIN",
        "BATTERY_STATUS",
        "ATTITUDE_TARGET",
        "POSITION_TARGET_LOCAL_NED",
        "SERVO_OUTPUT_RAW",
        "ACTUATOR_OUTPUT_STATUS",
        "ESTIMATOR_STATUS",
        "SYSTEM_TIME",
        "TIMESYNC",
        "SCALED_PRESSURE",
        "MISSION_CURRENT",
    ]
}

#: The streams whose packers read only the fields of the flight core's ``stream_view()``
#: (autopilot/flight/core.py StreamView): PX4 SITL's 50 Hz GCS-link streams.
VIEW_STREAMS = frozenset(_ID[name] for name in (
    "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
    "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW"))

#: Default stream rates (Hz) per link mode; 0 = available on request only.
#: GPS_RAW_INT is "on every update" on onboard links in PX4; we send it at 10 Hz.
DEFAULT_RATES_HZ: dict[LinkMode, dict[int, float]] = {
    LinkMode.NORMAL: {
        _ID["SYS_STATUS"]: 1.0,
        _ID["EXTENDED_SYS_STATE"]: 1.0,
        _ID["ATTITUDE"]: 50.0,
        _ID["ATTITUDE_QUATERNION"]: 50.0,
        _ID["LOCAL_POSITION_NED"]: 50.0,
        _ID["GLOBAL_POSITION_INT"]: 50.0,
        _ID["ODOMETRY"]: 0.0,
        _ID["HIGHRES_IMU"]: 0.0,
        _ID["ALTITUDE"]: 1.0,
        _ID["VFR_HUD"]: 4.0,
        _ID["GPS_RAW_INT"]: 5.0,
        _ID["HOME_POSITION"]: 0.5,
        _ID["GPS_GLOBAL_ORIGIN"]: 1.0,  # checked at 1 Hz, sent when new (ON_CHANGE)
        _ID["BATTERY_STATUS"]: 0.5,
        _ID["ATTITUDE_TARGET"]: 50.0,
        _ID["POSITION_TARGET_LOCAL_NED"]: 50.0,
        _ID["SERVO_OUTPUT_RAW"]: 50.0,
        _ID["ACTUATOR_OUTPUT_STATUS"]: 0.0,
        _ID["ESTIMATOR_STATUS"]: 0.5,
        _ID["SYSTEM_TIME"]: 0.0,
        _ID["TIMESYNC"]: 0.0,
        _ID["SCALED_PRESSURE"]: 1.0,
        _ID["MISSION_CURRENT"]: 1.0,
    },
    LinkMode.ONBOARD: {
        _ID["SYS_STATUS"]: 5.0,
        _ID["EXTENDED_SYS_STATE"]: 5.0,
        _ID["ATTITUDE"]: 100.0,
        _ID["ATTITUDE_QUATERNION"]: 50.0,
        _ID["LOCAL_POSITION_NED"]: 30.0,
        _ID["GLOBAL_POSITION_INT"]: 50.0,
        _ID["ODOMETRY"]: 30.0,
        _ID["HIGHRES_IMU"]: 50.0,
        _ID["ALTITUDE"]: 10.0,
        _ID["VFR_HUD"]: 10.0,
        _ID["GPS_RAW_INT"]: 10.0,
        _ID["HOME_POSITION"]: 0.5,
        _ID["GPS_GLOBAL_ORIGIN"]: 1.0,  # checked at 1 Hz, sent when new (ON_CHANGE)
        _ID["BATTERY_STATUS"]: 0.5,
        _ID["ATTITUDE_TARGET"]: 10.0,
        _ID["POSITION_TARGET_LOCAL_NED"]: 10.0,
        _ID["SERVO_OUTPUT_RAW"]: 10.0,
        _ID["ACTUATOR_OUTPUT_STATUS"]: 0.0,
        _ID["ESTIMATOR_STATUS"]: 1.0,
        _ID["SYSTEM_TIME"]: 1.0,
        _ID["TIMESYNC"]: 10.0,
        _ID["SCALED_PRESSURE"]: 1.0,
        _ID["MISSION_CURRENT"]: 1.0,
    },
}

#: Streams sent only when their content differs from the last one sent on the link (and at
#: once on request), as PX4's GPS_GLOBAL_ORIGIN stream (streams/GPS_GLOBAL_ORIGIN.hpp: the EKF
#: origin, checked at the stream's rate, sent the first time and whenever it moves).
ON_CHANGE = frozenset({_ID["GPS_GLOBAL_ORIGIN"]})

_S = M  # short alias for MAV_SYS_STATUS_* bits
_SENSORS_PRESENT = (
    _S.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _S.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _S.MAV_SYS_STATUS_SENSOR_GPS
    | _S.MAV_SYS_STATUS_AHRS
    | _S.MAV_SYS_STATUS_SENSOR_BATTERY
    | _S.MAV_SYS_STATUS_PREARM_CHECK
)
_CONTROL_BITS = (
    _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
_IMU_BITS = (
    _S.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _S.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
)

_MANUAL_MAIN = {1, 2, 3, 7}  # MANUAL, ALTCTL, POSCTL, STABILIZED


def base_mode(custom_mode: int, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4's HEARTBEAT stream derives it (streams/HEARTBEAT.hpp).

    CUSTOM_MODE_ENABLED always; MANUAL_INPUT + STABILIZE in the manual modes; MANUAL_INPUT in
    ACRO; AUTO + GUIDED + STABILIZE in AUTO modes; STABILIZE in OFFBOARD; SAFETY_ARMED when
    armed.
    """
    main = (custom_mode >> 16) & 0xFF
    b = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if main in _MANUAL_MAIN:
        b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif main == 5:
        b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif main == 4:
        b |= (
            M.MAV_MODE_FLAG_AUTO_ENABLED
            | M.MAV_MODE_FLAG_GUIDED_ENABLED
            | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    elif main == 6:
        b |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        b |= M.MAV_MODE_FLAG_SAFETY_ARMED
    return b


def _ms(usec: int) -> int:
    return (usec // 1000) & 0xFFFFFFFF


def _clip_u16(v: float) -> int:
    return int(min(max(v, 0), 65535))


def _clip_i16(v: float) -> int:
    return int(min(max(v, -32768), 32767))


def _i32(v: float) -> int:
    return int(min(max(v, -(2**31)), 2**31 - 1))


def _finite(v: float, fallback: float = 0.0) -> float:
    return v if math.isfinite(v) else fallback


_NAN_COV = [math.nan] + [0.0] * 20
_ODOM_HEAD = struct.Struct("<Qfff4fffffff")  # time_usec .. yawspeed of ODOMETRY's wire order
#: ODOMETRY's constant tail: both covariances (unknown: NaN first), frame_id, child_frame_id,
#: reset_counter, estimator_type, quality, as :meth:`StreamBuilder.odometry` fills them.
_ODOM_TAIL = struct.pack("<21f21fBBBBb", *_NAN_COV, *_NAN_COV, M.MAV_FRAME_LOCAL_NED,
                         M.MAV_FRAME_BODY_FRD, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)  # fmt: skip
assert _ODOM_HEAD.size + len(_ODOM_TAIL) == M.MAVLink_odometry_message.unpacker.size
# payload layouts (pymavlink's structs, fields in wire order)
_ATTITUDE = M.MAVLink_attitude_message.unpacker
_ATTITUDE_QUATERNION = M.MAVLink_attitude_quaternion_message.unpacker
_LOCAL_POSITION_NED = M.MAVLink_local_position_ned_message.unpacker
_GLOBAL_POSITION_INT = M.MAVLink_global_position_int_message.unpacker
_ATTITUDE_TARGET = M.MAVLink_attitude_target_message.unpacker
_POSITION_TARGET_LOCAL_NED = M.MAVLink_position_target_local_ned_message.unpacker
_SERVO_OUTPUT_RAW = M.MAVLink_servo_output_raw_message.unpacker
_HIGHRES_IMU = M.MAVLink_highres_imu_message.unpacker


class StreamBuilder:
    """Builds telemetry messages; ``build(msg_id, snap)`` returns a message or None.

    The streams sent most often (ODOMETRY at up to 250 Hz, the 50 Hz streams) can also
    be packed straight into their payload (``packer(msg_id)``), the bytes pymavlink's
    ``pack`` of the built message lays out, without the message object: about three times
    cheaper, which counts in lockstep faster than real time (tests compare both).
    """

    def __init__(self, uid_base: int, unix_epoch_start_usec: int) -> None:
        self.uid = uid_base
        self.unix_epoch_start_usec = unix_epoch_start_usec
        self._builders: dict[int, Callable[[Snapshot], mavlink2.MAVLink_message | None]] = {
            _ID["SYS_STATUS"]: self.sys_status,
            _ID["EXTENDED_SYS_STATE"]: self.extended_sys_state,
            _ID["ATTITUDE"]: self.attitude,
            _ID["ATTITUDE_QUATERNION"]: self.attitude_quaternion,
            _ID["LOCAL_POSITION_NED"]: self.local_position_ned,
            _ID["GLOBAL_POSITION_INT"]: self.global_position_int,
            _ID["ODOMETRY"]: self.odometry,
            _ID["HIGHRES_IMU"]: self.highres_imu,
            _ID["ALTITUDE"]: self.altitude,
            _ID["VFR_HUD"]: self.vfr_hud,
            _ID["GPS_RAW_INT"]: self.gps_raw_int,
            _ID["HOME_POSITION"]: self.home_position,
            _ID["GPS_GLOBAL_ORIGIN"]: self.gps_global_origin,
            _ID["BATTERY_STATUS"]: self.battery_status,
            _ID["ATTITUDE_TARGET"]: self.attitude_target,
            _ID["POSITION_TARGET_LOCAL_NED"]: self.position_target_local_ned,
            _ID["SERVO_OUTPUT_RAW"]: self.servo_output_raw,
            _ID["ACTUATOR_OUTPUT_STATUS"]: self.actuator_output_status,
            _ID["ESTIMATOR_STATUS"]: self.estimator_status,
            _ID["SYSTEM_TIME"]: self.system_time,
            _ID["TIMESYNC"]: self.timesync_request,
            _ID["SCALED_PRESSURE"]: self.scaled_pressure,
        }

        self._packers: dict[int, Callable[[Snapshot], bytes | None]] = {
            _ID["ODOMETRY"]: self.odometry_payload,
            _ID["ATTITUDE"]: self.attitude_payload,
            _ID["ATTITUDE_QUATERNION"]: self.attitude_quaternion_payload,
            _ID["LOCAL_POSITION_NED"]: self.local_position_ned_payload,
            _ID["GLOBAL_POSITION_INT"]: self.global_position_int_payload,
            _ID["ATTITUDE_TARGET"]: self.attitude_target_payload,
            _ID["POSITION_TARGET_LOCAL_NED"]: self.position_target_local_ned_payload,
            _ID["SERVO_OUTPUT_RAW"]: self.servo_output_raw_payload,
            _ID["HIGHRES_IMU"]: self.highres_imu_payload,
        }

    def known(self, msg_id: int) -> bool:
        return msg_id in self._builders

    @staticmethod
    def crc_extra(msg_id: int) -> int:
        """The CRC_EXTRA of ``msg_id`` (for framing a packed payload)."""
        return M.mavlink_map[msg_id].crc_extra

    def packer(self, msg_id: int) -> Callable[[Snapshot], bytes | None] | None:
        """``snap -> payload`` of ``msg_id`` (None where :meth:`build` gives None), for the
        frequent streams; None for the others (build them)."""
        return self._packers.get(msg_id)

    def build(self, msg_id: int, snap: Snapshot) -> mavlink2.MAVLink_message | None:
        fn = self._builders.get(msg_id)
        return fn(snap) if fn is not None else None

    # ------------------------------------------------------------------ builders
    def heartbeat(self, snap: Snapshot, mav_type: int) -> mavlink2.MAVLink_heartbeat_message:
        return M.MAVLink_heartbeat_message(
            mav_type,
            MAV_AUTOPILOT_PX4,
            base_mode(snap.custom_mode, snap.armed),
            snap.custom_mode & 0xFFFFFFFF,
            snap.system_status,
            3,
        )

    def autopilot_version(self) -> mavlink2.MAVLink_autopilot_version_message:
        return M.MAVLink_autopilot_version_message(
            PX4_CAPABILITIES,
            PX4_FLIGHT_SW_VERSION,
            PX4_FLIGHT_SW_VERSION,
            0,
            0,
            list(b"quadsil\0"),
            [0] * 8,
            [0] * 8,
            0,
            0,
            self.uid,
            [0] * 18,
        )

    def sys_status(self, s: Snapshot) -> mavlink2.MAVLink_sys_status_message:
        present = _SENSORS_PRESENT | _CONTROL_BITS
        enabled = _SENSORS_PRESENT | (_CONTROL_BITS if s.armed else 0)
        health = _S.MAV_SYS_STATUS_SENSOR_BATTERY | _CONTROL_BITS
        if s.sensors_healthy:
            health |= _IMU_BITS
        if s.global_position_valid and s.gps_fix_type >= 3:
            health |= _S.MAV_SYS_STATUS_SENSOR_GPS
        if s.local_position_valid:
            health |= _S.MAV_SYS_STATUS_AHRS
        if s.prearm_ok:
            health |= _S.MAV_SYS_STATUS_PREARM_CHECK
        voltage = _clip_u16(s.battery_voltage_v * 1000.0) if s.battery_voltage_v > 0 else 65535
        current = _clip_i16(s.battery_current_a * 100.0) if s.battery_current_a >= 0 else -1
        return M.MAVLink_sys_status_message(
            present, enabled, health, 0, voltage, current,
            int(min(max(s.battery_remaining_pct, -1), 100)), 0, 0, 0, 0, 0, 0, 0, 0, 0,
        )  # fmt: skip

    def extended_sys_state(self, s: Snapshot) -> mavlink2.MAVLink_extended_sys_state_message:
        return M.MAVLink_extended_sys_state_message(0, int(s.landed_state))

    # Fields of the messages whose constructor order is their wire order: one tuple for the
    # builder and the packer alike.
    @staticmethod
    def _attitude_fields(s: Snapshot) -> tuple:
        p, q, r = s.rate_frd_rad_s
        return (_ms(s.time_usec), s.roll_rad, s.pitch_rad, s.yaw_rad, p, q, r)

    @staticmethod
    def _local_position_ned_fields(s: Snapshot) -> tuple:
        x, y, z = s.pos_ned_m
        vx, vy, vz = s.vel_ned_m_s
        return (_ms(s.time_usec), x, y, z, vx, vy, vz)

    @staticmethod
    def _global_position_int_fields(s: Snapshot) -> tuple:
        vx, vy, vz = s.vel_ned_m_s
        hdg = math.degrees(s.yaw_rad) % 360.0
        return (
            _ms(s.time_usec),
            _i32(s.lat_deg * 1e7),
            _i32(s.lon_deg * 1e7),
            _i32(s.alt_amsl_m * 1000.0),
            _i32(s.alt_rel_m * 1000.0),
            _clip_i16(vx * 100.0),
            _clip_i16(vy * 100.0),
            _clip_i16(vz * 100.0),
            int(hdg * 100.0) % 36000,
        )

    def attitude(self, s: Snapshot) -> mavlink2.MAVLink_attitude_message:
        return M.MAVLink_attitude_message(*self._attitude_fields(s))

    def attitude_payload(self, s: Snapshot) -> bytes:
        return _ATTITUDE.pack(*self._attitude_fields(s))

    def attitude_quaternion(self, s: Snapshot) -> mavlink2.MAVLink_attitude_quaternion_message:
        w, x, y, z = s.q_ned_frd
        p, q, r = s.rate_frd_rad_s
        return M.MAVLink_attitude_quaternion_message(
            _ms(s.time_usec), w, x, y, z, p, q, r, [0.0, 0.0, 0.0, 0.0]
        )

    def attitude_quaternion_payload(self, s: Snapshot) -> bytes:
        w, x, y, z = s.q_ned_frd
        p, q, r = s.rate_frd_rad_s
        return _ATTITUDE_QUATERNION.pack(_ms(s.time_usec), w, x, y, z, p, q, r, 0.0, 0.0, 0.0,
                                         0.0)  # fmt: skip

    def local_position_ned(self, s: Snapshot) -> mavlink2.MAVLink_local_position_ned_message | None:
        if not s.local_position_valid:
            return None
        return M.MAVLink_local_position_ned_message(*self._local_position_ned_fields(s))

    def local_position_ned_payload(self, s: Snapshot) -> bytes | None:
        if not s.local_position_valid:
            return None
        return _LOCAL_POSITION_NED.pack(*self._local_position_ned_fields(s))

    def global_position_int(
        self, s: Snapshot
    ) -> mavlink2.MAVLink_global_position_int_message | None:
        if not s.global_position_valid:
            return None
        return M.MAVLink_global_position_int_message(*self._global_position_int_fields(s))

    def global_position_int_payload(self, s: Snapshot) -> bytes | None:
        if not s.global_position_valid:
            return None
        return _GLOBAL_POSITION_INT.pack(*self._global_position_int_fields(s))

    def odometry(self, s: Snapshot) -> mavlink2.MAVLink_odometry_message | None:
        if not s.local_position_valid:
            return None
        x, y, z = s.pos_ned_m
        vb = vector_ned_to_frd(s.q_ned_frd, s.vel_ned_m_s)
        p, q, r = s.rate_frd_rad_s
        nan_cov = list(_NAN_COV)
        return M.MAVLink_odometry_message(
            s.time_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, x, y, z,
            list(s.q_ned_frd), vb[0], vb[1], vb[2], p, q, r, nan_cov, list(nan_cov), 0,
            M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
        )  # fmt: skip

    def odometry_payload(self, s: Snapshot) -> bytes | None:
        """:meth:`odometry`'s payload: the varying head in wire order, then the constant tail."""
        if not s.local_position_valid:
            return None
        x, y, z = s.pos_ned_m
        vb = vector_ned_to_frd(s.q_ned_frd, s.vel_ned_m_s)
        p, q, r = s.rate_frd_rad_s
        qw, qx, qy, qz = s.q_ned_frd
        return _ODOM_HEAD.pack(s.time_usec, x, y, z, qw, qx, qy, qz, vb[0], vb[1], vb[2], p, q,
                               r) + _ODOM_TAIL  # fmt: skip

    @staticmethod
    def _highres_imu_fields(s: Snapshot) -> tuple:
        ax, ay, az = s.accel_frd_m_s2
        gx, gy, gz = s.gyro_frd_rad_s
        mx, my, mz = s.mag_frd_gauss
        pressure_alt = 44330.0 * (1.0 - (max(s.abs_pressure_hpa, 1e-3) / 1013.25) ** 0.190295)
        return (s.time_usec, ax, ay, az, gx, gy, gz, mx, my, mz, s.abs_pressure_hpa, 0.0,
                pressure_alt, s.temperature_c, 0x1BFF, 0)  # fmt: skip

    def highres_imu(self, s: Snapshot) -> mavlink2.MAVLink_highres_imu_message:
        return M.MAVLink_highres_imu_message(*self._highres_imu_fields(s))

    def highres_imu_payload(self, s: Snapshot) -> bytes:
        return _HIGHRES_IMU.pack(*self._highres_imu_fields(s))  # fields in wire order

    def altitude(self, s: Snapshot) -> mavlink2.MAVLink_altitude_message:
        return M.MAVLink_altitude_message(
            s.time_usec, s.alt_amsl_m, s.alt_amsl_m, -s.pos_ned_m[2], s.alt_rel_m,
            math.nan, math.nan,
        )  # fmt: skip

    def vfr_hud(self, s: Snapshot) -> mavlink2.MAVLink_vfr_hud_message:
        vx, vy, vz = s.vel_ned_m_s
        gs = math.hypot(vx, vy)
        hdg = int(math.degrees(s.yaw_rad) % 360.0)
        throttle = int(min(max(s.thrust_setpoint, 0.0), 1.0) * 100.0)
        return M.MAVLink_vfr_hud_message(gs, gs, hdg, throttle, s.alt_amsl_m, -vz)

    def gps_raw_int(self, s: Snapshot) -> mavlink2.MAVLink_gps_raw_int_message:
        vn, ve, _vd = s.gps_vel_ned_m_s
        vel = math.hypot(vn, ve)
        cog = int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) if vel > 0.1 else 65535
        return M.MAVLink_gps_raw_int_message(
            s.time_usec, s.gps_fix_type, _i32(s.gps_lat_deg * 1e7), _i32(s.gps_lon_deg * 1e7),
            _i32(s.gps_alt_m * 1000.0), _clip_u16(s.gps_eph_m * 100.0),
            _clip_u16(s.gps_epv_m * 100.0), _clip_u16(vel * 100.0), cog, s.gps_satellites,
            _i32(s.gps_alt_m * 1000.0), int(min(max(s.gps_eph_m * 1000.0, 0), 2**32 - 1)),
            int(min(max(s.gps_epv_m * 1000.0, 0), 2**32 - 1)), 100, 0, 0,
        )  # fmt: skip

    def home_position(self, s: Snapshot) -> mavlink2.MAVLink_home_position_message | None:
        if not s.home_valid:
            return None
        hx, hy, hz = s.extra.get("home_ned_m", (0.0, 0.0, 0.0))
        return M.MAVLink_home_position_message(
            _i32(s.home_lat_deg * 1e7), _i32(s.home_lon_deg * 1e7),
            _i32(s.home_alt_amsl_m * 1000.0), hx, hy, hz, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
            s.time_usec,
        )  # fmt: skip

    def gps_global_origin(self, s: Snapshot) -> mavlink2.MAVLink_gps_global_origin_message | None:
        """The EKF origin (the geodetic point of the local frame's zero), once it is set;
        ``time_usec`` is when it was set, as PX4's ``ref_timestamp``."""
        origin = s.extra.get("ekf_origin")
        if origin is None:
            return None
        lat, lon, alt_m, t_usec = origin
        return M.MAVLink_gps_global_origin_message(
            _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt_m * 1000.0), int(t_usec)
        )

    def battery_status(self, s: Snapshot) -> mavlink2.MAVLink_battery_status_message:
        voltages = [65535] * 10
        if s.battery_voltage_v > 0:
            voltages[0] = _clip_u16(s.battery_voltage_v * 1000.0)
        pct = int(min(max(s.battery_remaining_pct, -1), 100))
        charge = M.MAV_BATTERY_CHARGE_STATE_OK
        if 0 <= pct <= 5:
            charge = M.MAV_BATTERY_CHARGE_STATE_EMERGENCY
        elif 0 <= pct <= 7:
            charge = M.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif 0 <= pct <= 15:
            charge = M.MAV_BATTERY_CHARGE_STATE_LOW
        current = _clip_i16(s.battery_current_a * 100.0) if s.battery_current_a >= 0 else -1
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, voltages, current,
            -1, -1, pct, 0, charge, [0, 0, 0, 0], 0, 0,
        )  # fmt: skip

    def attitude_target(self, s: Snapshot) -> mavlink2.MAVLink_attitude_target_message:
        p, q, r = s.rate_setpoint_frd_rad_s
        return M.MAVLink_attitude_target_message(
            _ms(s.time_usec), 0, list(s.q_setpoint_ned_frd), _finite(p), _finite(q),
            _finite(r), _finite(s.thrust_setpoint),
        )  # fmt: skip

    def attitude_target_payload(self, s: Snapshot) -> bytes:
        p, q, r = s.rate_setpoint_frd_rad_s
        qw, qx, qy, qz = s.q_setpoint_ned_frd
        return _ATTITUDE_TARGET.pack(_ms(s.time_usec), qw, qx, qy, qz, _finite(p), _finite(q),
                                     _finite(r), _finite(s.thrust_setpoint), 0)  # fmt: skip

    @staticmethod
    def _position_target_mask(s: Snapshot) -> int:
        x, y, z = s.pos_setpoint_ned_m
        vx, vy, vz = s.vel_setpoint_ned_m_s
        mask = 0
        for bit, v in ((1, x), (2, y), (4, z), (8, vx), (16, vy), (32, vz)):
            if not math.isfinite(v):
                mask |= bit
        return mask | 64 | 128 | 256 | 2048  # accelerations and yaw rate not reported

    def position_target_local_ned(
        self, s: Snapshot
    ) -> mavlink2.MAVLink_position_target_local_ned_message:
        x, y, z = s.pos_setpoint_ned_m
        vx, vy, vz = s.vel_setpoint_ned_m_s
        return M.MAVLink_position_target_local_ned_message(
            _ms(s.time_usec), M.MAV_FRAME_LOCAL_NED, self._position_target_mask(s), x, y, z,
            vx, vy, vz, 0.0, 0.0, 0.0, s.yaw_rad, 0.0,
        )  # fmt: skip

    def position_target_local_ned_payload(self, s: Snapshot) -> bytes:
        x, y, z = s.pos_setpoint_ned_m
        vx, vy, vz = s.vel_setpoint_ned_m_s
        return _POSITION_TARGET_LOCAL_NED.pack(
            _ms(s.time_usec), x, y, z, vx, vy, vz, 0.0, 0.0, 0.0, s.yaw_rad, 0.0,
            self._position_target_mask(s), M.MAV_FRAME_LOCAL_NED,
        )  # fmt: skip

    @staticmethod
    def _servo_pwm(s: Snapshot) -> list[int]:
        pwm = [0] * 16
        for i, u in enumerate(s.actuator_outputs[:16]):
            pwm[i] = int(1000 + 1000 * min(max(_finite(u), 0.0), 1.0))
        return pwm

    def servo_output_raw(self, s: Snapshot) -> mavlink2.MAVLink_servo_output_raw_message:
        return M.MAVLink_servo_output_raw_message(s.time_usec & 0xFFFFFFFF, 0, *self._servo_pwm(s))

    def servo_output_raw_payload(self, s: Snapshot) -> bytes:
        pwm = self._servo_pwm(s)
        return _SERVO_OUTPUT_RAW.pack(s.time_usec & 0xFFFFFFFF, *pwm[:8], 0, *pwm[8:])

    def actuator_output_status(
        self, s: Snapshot
    ) -> mavlink2.MAVLink_actuator_output_status_message:
        values = [0.0] * 32
        n = min(len(s.actuator_outputs), 32)
        for i in range(n):
            values[i] = _finite(float(s.actuator_outputs[i]))
        return M.MAVLink_actuator_output_status_message(s.time_usec, (1 << n) - 1, values)

    def estimator_status(self, s: Snapshot) -> mavlink2.MAVLink_estimator_status_message:
        flags = 0
        if s.sensors_healthy:
            flags |= M.ESTIMATOR_ATTITUDE
        if s.local_position_valid:
            flags |= (
                M.ESTIMATOR_VELOCITY_HORIZ
                | M.ESTIMATOR_VELOCITY_VERT
                | M.ESTIMATOR_POS_HORIZ_REL
                | M.ESTIMATOR_POS_VERT_ABS
                | M.ESTIMATOR_PRED_POS_HORIZ_REL
            )
        if s.global_position_valid:
            flags |= M.ESTIMATOR_POS_HORIZ_ABS | M.ESTIMATOR_PRED_POS_HORIZ_ABS
        if s.landed_state == LandedState.ON_GROUND:
            flags |= M.ESTIMATOR_CONST_POS_MODE
        return M.MAVLink_estimator_status_message(
            s.time_usec, flags, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, s.gps_eph_m, s.gps_epv_m
        )

    def system_time(self, s: Snapshot) -> mavlink2.MAVLink_system_time_message:
        return M.MAVLink_system_time_message(
            self.unix_epoch_start_usec + s.time_usec, _ms(s.time_usec)
        )

    def timesync_request(self, s: Snapshot) -> mavlink2.MAVLink_timesync_message:
        return M.MAVLink_timesync_message(0, s.time_usec * 1000)

    def scaled_pressure(self, s: Snapshot) -> mavlink2.MAVLink_scaled_pressure_message:
        return M.MAVLink_scaled_pressure_message(
            _ms(s.time_usec), s.abs_pressure_hpa, 0.0, _clip_i16(s.temperature_c * 100.0), 0
        )

    def mission_current(
        self, s: Snapshot, finished: bool = False
    ) -> mavlink2.MAVLink_mission_current_message:
        """MISSION_CURRENT as PX4's stream fills it: COMPLETE once the mission is finished
        (``finished``, or ``mission_seq`` past the end), else ACTIVE in AUTO.MISSION,
        PAUSED after the first item, NOT_STARTED; NO_MISSION and total 65535 without one.
        MAVSDK's ``is_mission_finished`` waits for COMPLETE."""
        total = s.mission_count
        in_mission = s.custom_mode == Px4Mode.AUTO_MISSION
        if total <= 0:
            state, seq, total_field = M.MISSION_STATE_NO_MISSION, 0, 65535
        else:
            seq = min(max(s.mission_seq, 0), total)
            total_field = total
            if finished or seq >= total:
                state = M.MISSION_STATE_COMPLETE
            elif in_mission and s.armed:
                state = M.MISSION_STATE_ACTIVE
            elif seq > 0:
                state = M.MISSION_STATE_PAUSED
            else:
                state = M.MISSION_STATE_NOT_STARTED
        return M.MAVLink_mission_current_message(
            min(seq, 65535), total_field, state, 1 if in_mission else 0
        )


MSG_ID = _ID
