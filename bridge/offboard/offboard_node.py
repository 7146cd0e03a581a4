"""The offboard node: a paper controller flying a paper mission through an autopilot's API link.

A MAVLink 2 participant on UDP 127.0.0.1:14540+i, the port PX4 SITL's API link (and quadsil's
embedded autopilot) sends to (px4-mavlink.md B1). It works the same against both:

1. waits for the autopilot's HEARTBEAT (component 1) and answers on the address it came from;
2. asks for ODOMETRY (331) at 250 Hz with SET_MESSAGE_INTERVAL (B7); one ODOMETRY carries
   position, attitude, velocity and body rates of one estimator sample with one time_usec, so
   every message is one complete state sample;
3. waits for a valid position (ODOMETRY is only sent with a valid local position) and, if the
   autopilot reports it, the SYS_STATUS pre-arm bit (MAV_SYS_STATUS_PREARM_CHECK in
   ``health``: "can arm in the current mode"; PX4 sets it in ``health`` only, never in
   ``present``, so for an autopilot whose HEARTBEAT says PX4 the bit counts without it);
4. streams setpoints (level, current yaw, zero thrust) on every sample for
   ``preflight_stream_s`` of autopilot time — the >= 2 Hz proof of life PX4 needs before
   OFFBOARD (C1) — then asks for OFFBOARD (DO_SET_MODE, custom main mode 6) and arms
   (a TEMPORARILY_REJECTED arming, PX4's answer while a health check flaps, is asked again
   once the pre-arm bit is back, and t = 0 moves to a later whole second: ``_arm``);
5. t = 0 is a fixed instant of autopilot time (``start_at_s``, 15 s by default; the node
   arms one second before it), so runs with the same seed meet the same sensor noise and
   disturbance phase; from then on, on every new sample, the
   state is converted NED/FRD -> ENU/FLU (bridge/frames.py), the controller
   (control/discrete.py) gives Fz and the desired attitude, Fz is turned into PX4's
   normalised thrust by :class:`ThrustModel`, and one SET_ATTITUDE_TARGET (type_mask 7 =
   attitude + thrust, C2) goes out; the climb from the ground is part of the first step;
6. after the mission's duration: NAV_LAND, then waits for the autopilot to disarm.

Pacing: every step is triggered by a state sample, and every time in the flight is the
autopilot's time_usec (simulated time in lockstep). The wall clock only bounds waits for
messages (a silent link is a failure). Each SET_ATTITUDE_TARGET carries the time of the
sample it answers (time_boot_ms). What the node cannot do alone: the lockstep loop is vehicle
<-> autopilot, and the autopilot applies a setpoint at whichever of its steps the datagram has
arrived by, so at ``--speed max`` the delay from sample to applied setpoint depends on
scheduling (exactly one autopilot poll when paced at N x real time on an idle machine).
Bit-for-bit repeatable flights need the autopilot to wait for the answer to its last sample
before it steps on: the embedded autopilot's offboard lockstep (``quadsil autopilot
--offboard-lockstep``, autopilot/mavlink/endpoint.py; ``quadsil fly`` turns it on in lockstep),
which PX4 does not have. For it the node answers every sample while the vehicle is disarmed or
in OFFBOARD, commands go out just before that answer, and NAV_LAND carries one too.

Thrust: with no torque demand PX4's allocator and the embedded one put every motor at the
collective thrust t; the vehicle turns a motor command u into a rotor speed by its ESC map and
each rotor gives k omega^2, so t = u(sqrt(Fz / (n k))) (:class:`ThrustModel`; iris:
omega = 100 + 1000 u rad/s, hover t = 0.705 from the airframe file, not MPC_THR_HOVER).

Logs: a CSV time series (reference, state, errors, setpoint, d_hat, true d when the
disturbance spec is known, all controller and observer states), flushed as it goes, and a
.tlog of the link (each frame prefixed by its 64-bit big-endian Unix time in microseconds,
the format MAVProxy, QGroundControl and pymavlink read).
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import os
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge import frames
from quadsil.bridge.mavlink.mavlink_v2 import (
    frame_payload_v2,
    mavlink_crc,
)
from quadsil.bridge.mavlink.signing import enable_signing
from quadsil.control.discrete import FLIGHT_ESTIMATED_AXES, DiscreteController, DiscreteOutput
from quadsil.control.flight_setpoint import FLIGHT_TILT_MAX_RAD as FLIGHT_TILT_MAX_RAD
from quadsil.control.flight_setpoint import FlightSetpointLaw
from quadsil.control.flight_setpoint import flight_options as _flight_options
from quadsil.control.indices import (
    A_BAND,
    N_ACC,
    SETTLING_BAND,
    indices_add,
    indices_result,
    indices_start,
)
from quadsil.control.laws import (
    N_CONTROLLER_STATES,
    N_OBSERVER_STATES,
    ControllerKind,
    ObserverKind,
)
from quadsil.control.options import ControlOptions
from quadsil.missions.references import Reference
from quadsil.model.paper_model import (
    AXIS_NAMES,
    N_STATE,
    S_PHI,
    S_PHID,
    S_PSI,
    S_PSID,
    S_THETA,
    S_THETAD,
    S_X,
    S_XD,
    S_Y,
    S_YD,
    S_Z,
    S_ZD,
    ModelReading,
)
from quadsil.model.reference_layout import (
    N_REF,
    R_X,
    R_Y,
    R_YAW,
    R_Z,
    Mission,
)
from quadsil.vehicle.flight_airframe import FlightAirframe
from quadsil.vehicle.thrust_model import ThrustModel, paper_params_for

log = logging.getLogger(__name__)
M = mavlink2

API_REMOTE_PORT = 14540  # PX4 SITL API link: the autopilot sends to 127.0.0.1:14540+i
SYSTEM_ID = 255
COMPONENT_ID = M.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT = M.MAV_COMP_ID_AUTOPILOT1
PX4_MAIN_OFFBOARD = 6
PX4_CUSTOM_OFFBOARD = PX4_MAIN_OFFBOARD << 16
ATTITUDE_AND_THRUST = 7  # type_mask: ignore the three body rates (px4-mavlink.md C2)
PREARM_BIT = M.MAV_SYS_STATUS_PREARM_CHECK
#: Autopilot seconds between arming requests after a temporary rejection (``_arm``).
ARM_RETRY_S = 1.0
TRACKED_AXES = ("x", "y", "z", "yaw")
#: Axes with a constant reference per mission (settling time applies), as sim/runner.py.
CONSTANT_AXES = {
    Mission.STEP: ("z", "yaw"),
    Mission.CIRCLE: ("z", "yaw"),
    Mission.EIGHT: ("z", "yaw"),
    Mission.SQUARE: ("z", "yaw"),
    Mission.SPIRAL: ("yaw",),
}


class FlightStatus(enum.Enum):
    """How a flight ended."""

    COMPLETED = "completed"  # mission flown, landed and disarmed
    NO_AUTOPILOT = "no_autopilot"  # no heartbeat / no state within the connect timeout
    NOT_READY = "not_ready"  # no valid position or pre-arm check within the timeout
    OFFBOARD_DENIED = "offboard_denied"
    ARMING_DENIED = "arming_denied"
    LINK_LOST = "link_lost"  # the autopilot went silent (died or stalled)
    LEFT_OFFBOARD = "left_offboard"  # the autopilot switched away from OFFBOARD in flight
    DISARMED = "disarmed"  # disarmed during the mission
    CRASHED = "crashed"  # attitude beyond recovery
    DIVERGED = "diverged"  # tracking error beyond any sense
    LAND_FAILED = "land_failed"  # landing not accepted or no disarm after it
    ABORTED = "aborted"  # stopped from outside (a watched process died, Ctrl-C)


class FlightAbortError(Exception):
    """Ends a flight with a status and a one-line reason."""

    def __init__(self, status: FlightStatus, reason: str) -> None:
        super().__init__(reason)
        self.status = status
        self.reason = reason


# ============================================================================ thrust model
# ThrustModel and paper_params_for live in vehicle/thrust_model.py, FLIGHT_TILT_MAX_RAD and the
# setpoint law in control/flight_setpoint.py (shared with the offline flight runner).


def flight_options(airframe: FlightAirframe, base: ControlOptions | None = None) -> ControlOptions:
    """:func:`quadsil.control.flight_setpoint.flight_options` with the airframe's rotor limits."""
    return _flight_options(base, *ThrustModel.from_airframe(airframe).limits_n())


# ============================================================================ state


@dataclass(frozen=True)
class StateSample:
    """One estimator sample, converted to quadsil's frames."""

    time_usec: int
    x12: np.ndarray  # S_* slots, world ENU, ZYX Euler (paper model state)
    q_enu_flu: tuple[float, float, float, float]


def state_from_odometry(msg) -> StateSample | None:
    """ODOMETRY (NED position, FRD->NED attitude, velocity in BODY_FRD or LOCAL_NED, FRD
    rates) -> the paper model's 12-state in ENU / ZYX Euler; None if not usable.

    Plain floats throughout (bridge/frames.py scalar paths): this runs at 250 Hz of
    simulated time, several times faster than real time.
    """
    qw, qx, qy, qz = (float(v) for v in msg.q)
    px, py, pz = float(msg.x), float(msg.y), float(msg.z)
    vx, vy, vz = float(msg.vx), float(msg.vy), float(msg.vz)
    rr, pr, yr = float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)
    if not all(math.isfinite(v) for v in (qw, qx, qy, qz, px, py, pz, vx, vy, vz, rr, pr, yr)):
        return None
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not 0.5 < norm < 1.5:
        return None
    q_ned_frd = (qw / norm, qx / norm, qy / norm, qz / norm)
    if int(msg.child_frame_id) in (M.MAV_FRAME_BODY_FRD, M.MAV_FRAME_BODY_NED):
        vel_ned = frames.vector_frd_to_ned(q_ned_frd, (vx, vy, vz))
    else:  # MAV_FRAME_LOCAL_NED / LOCAL_FRD: already in the world frame
        vel_ned = (vx, vy, vz)
    q_enu_flu = frames.quat_ned_frd_to_enu_flu_wxyz(*q_ned_frd)
    phi, theta, psi = frames.euler_zyx_from_quat(q_enu_flu)
    rate_flu = frames.flu_to_frd_xyz(rr, pr, yr)  # the same sign flip both ways
    phid, thetad, psid = frames.euler_rates_zyx(phi, theta, rate_flu)
    x = np.empty(N_STATE)
    x[S_X], x[S_Y], x[S_Z] = frames.enu_to_ned_xyz(px, py, pz)  # NED->ENU is the same swap
    x[S_XD], x[S_YD], x[S_ZD] = frames.enu_to_ned_xyz(*vel_ned)
    x[S_PHI], x[S_THETA], x[S_PSI] = phi, theta, psi
    x[S_PHID], x[S_THETAD], x[S_PSID] = phid, thetad, psid
    return StateSample(int(msg.time_usec), x, q_enu_flu)


class _FastOdometry:
    """An ODOMETRY decoded without pymavlink's parser (see :func:`fast_odometry`): the fields
    the node reads, and the few message methods it calls."""

    __slots__ = ("time_usec", "x", "y", "z", "q", "vx", "vy", "vz", "rollspeed",
                 "pitchspeed", "yawspeed", "child_frame_id", "_src", "_frame")  # fmt: skip

    def get_type(self) -> str:
        return "ODOMETRY"

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[1]

    def get_msgbuf(self) -> bytes:
        return self._frame


def _field_index(cls, names: tuple[str, ...]) -> tuple[tuple[str, int, int], ...]:
    """(name, first index, array length or 0) of ``names`` in ``cls``'s unpacked tuple."""
    where, i = {}, 0
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        where[name] = (i, n)
        i += n or 1
    return tuple((name, *where[name]) for name in names)


#: SET_ATTITUDE_TARGET's wire layout (time_boot_ms, q[4], the three body rates, thrust,
#: target system and component, type_mask: pymavlink's ``pack`` order)
_SET_ATTITUDE_TARGET = M.MAVLink_set_attitude_target_message.unpacker
_SET_ATTITUDE_TARGET_ID = M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SET_ATTITUDE_TARGET_CRC_EXTRA = M.MAVLink_set_attitude_target_message.crc_extra
_ODOMETRY = M.MAVLink_odometry_message
_ODOMETRY_ID = M.MAVLINK_MSG_ID_ODOMETRY
_ODOMETRY_FIELDS = _field_index(_ODOMETRY, _FastOdometry.__slots__[:12])
_ODOMETRY_SIZE = _ODOMETRY.unpacker.size


def fast_odometry(data: bytes) -> _FastOdometry | None:
    """``data`` as one ODOMETRY when it is exactly one unsigned MAVLink 2 ODOMETRY frame with a
    good CRC, else None (then pymavlink parses it).

    pymavlink parses byte by byte and builds a message object with both 21-float covariance
    lists; ODOMETRY comes at 250 Hz of simulated time, several times faster than real time,
    and every other message is rare. The CRC is X.25 with the message's CRC_EXTRA, as in
    :mod:`quadsil.bridge.simulator_link.hil_codec`; MAVLink 2 drops trailing zero bytes of the
    payload, so it is padded back before unpacking.
    """
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] != 0 or n != data[1] + 12:
        return None
    if (data[7] | (data[8] << 8) | (data[9] << 16)) != _ODOMETRY_ID:
        return None
    end = n - 2
    if mavlink_crc(data[1:end], _ODOMETRY.crc_extra) != (data[end] | (data[end + 1] << 8)):
        return None
    payload = data[10:end]
    if len(payload) < _ODOMETRY_SIZE:
        payload = payload + bytes(_ODOMETRY_SIZE - len(payload))
    vals = _ODOMETRY.unpacker.unpack_from(payload)
    msg = _FastOdometry()
    for name, i, length in _ODOMETRY_FIELDS:
        setattr(msg, name, vals[i : i + length] if length else vals[i])
    msg._src = (data[5], data[6])
    msg._frame = bytes(data)
    return msg


def frames_v2(data: bytes) -> list[bytes] | None:
    """``data`` cut into its MAVLink 2 frames when it is nothing but whole MAVLink 2 frames
    back to back (by each header's length and signature flag; CRCs unchecked), else None.

    The autopilot sends what one poll produced as one datagram (several frames,
    autopilot/mavlink/udp_link.py), so the 250 Hz ODOMETRY may share its datagram with a
    COMMAND_ACK or a HEARTBEAT; cut apart, ODOMETRY still takes :func:`fast_odometry`.
    """
    out: list[bytes] = []
    i, n = 0, len(data)
    while i < n:
        if n - i < 12 or data[i] != 0xFD:
            return None
        end = i + data[i + 1] + 12 + (13 if data[i + 2] & 0x01 else 0)
        if end > n:
            return None
        out.append(data[i:end])
        i = end
    return out


# ============================================================================ logs


#: Log buffers: large enough that the file is only written at the explicit flushes (whole
#: rows and frames, never half of one), which come every ``flush_every`` rows or frames.
_LOG_BUFFER_BYTES = 1 << 20


class _LogFile:
    """A log file that survives a failing disk: the first write error (e.g. ENOSPC) is
    logged once and named in :attr:`error`, the file is cut back to the end of the last
    whole flush (a failing write may have stored part of one) and everything after it is
    dropped, so that the flight goes on. Written only at :meth:`_flush` (see
    ``_LOG_BUFFER_BYTES``); what is put must be ASCII text or bytes."""

    def __init__(self, path: Path, mode: str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, mode, buffering=_LOG_BUFFER_BYTES)  # noqa: SIM115
        self.error: str | None = None
        self._flushed = 0  # bytes on disk after the last successful flush
        self._pending = 0  # bytes put since

    def _failed(self, exc: OSError) -> None:
        self.error = f"{self.path.name}: {exc.strerror or exc}"
        log.error("cannot write %s (%s): it stops here, the flight goes on", self.path,
                  exc.strerror or exc)
        # close now (the flush inside close fails again, or stores some of the rest), then
        # cut the file back to its last whole flush (shrinking needs no space)
        with contextlib.suppress(OSError):
            self._fh.close()
        with contextlib.suppress(OSError):
            os.truncate(self.path, self._flushed)

    def _put(self, data) -> None:
        if self.error is None and not self._fh.closed:
            try:
                self._fh.write(data)
                self._pending += len(data)
            except OSError as exc:
                self._failed(exc)

    def _flush(self) -> None:
        if self.error is None and not self._fh.closed:
            try:
                self._fh.flush()
                self._flushed += self._pending
                self._pending = 0
            except OSError as exc:
                self._failed(exc)

    def close(self) -> None:
        self._flush()
        if not self._fh.closed:
            self._fh.close()


class Tlog(_LogFile):
    """A MAVLink telemetry log: every frame prefixed by its Unix time (us, big-endian u64),
    flushed every ``flush_every`` frames (about 0.1 s of a 250 Hz flight)."""

    def __init__(self, path: Path, flush_every: int = 64) -> None:
        super().__init__(path, "wb")
        self._n = 0
        self._flush_every = flush_every

    def write(self, frame: bytes) -> None:
        self._put(struct.pack(">Q", int(time.time() * 1e6)) + frame)
        self._n += 1
        if self._n % self._flush_every == 0:
            self._flush()


STATE_NAMES = ("z", "zdot", "phi", "phidot", "theta", "thetadot", "psi", "psidot",
               "x", "xdot", "y", "ydot")
REF_NAMES = ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate", "yaw_acc")
INPUT_NAMES = ("fz_n", "tau_phi_nm", "tau_theta_nm", "tau_psi_nm", "fx_virtual", "fy_virtual")


def log_columns() -> tuple[str, ...]:
    """Column names of the offboard time series (one row per state sample in flight)."""
    cols = ["t_s", "time_usec", "phase"]
    cols += [f"ref_{n}" for n in REF_NAMES]
    cols += [f"state_{n}" for n in STATE_NAMES]
    cols += [f"err_{n}" for n in TRACKED_AXES]
    cols += ["sp_thrust_n", "sp_thrust_norm", "sp_phi_rad", "sp_theta_rad", "sp_psi_rad",
             "sp_qw_ned", "sp_qx_ned", "sp_qy_ned", "sp_qz_ned"]
    cols += [f"u_{n}" for n in INPUT_NAMES]
    cols += [f"dhat_{n}" for n in AXIS_NAMES]
    cols += [f"d_{n}" for n in AXIS_NAMES]
    cols += [f"cs_{k}" for k in range(N_CONTROLLER_STATES)]
    cols += [f"ob_{k}" for k in range(N_OBSERVER_STATES)]
    return tuple(cols)


def _floats(values) -> list:
    """``values`` (a numpy array or a sequence) as a list of its elements."""
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


class CsvLog(_LogFile):
    """Rows of floats to a CSV file, flushed (whole rows only) every ``flush_every`` rows
    (0.1 s of a 250 Hz flight) and at close."""

    def __init__(self, path: Path, columns: tuple[str, ...], flush_every: int = 25) -> None:
        super().__init__(path, "w")
        self.columns = columns
        self._put(",".join(columns) + "\n")
        self._flush()
        self._flush_every = flush_every
        self._row_format = ",".join(["%.9g"] * len(columns)) + "\n"
        self.rows = 0

    def add(self, values) -> None:
        if self.error is not None:
            return
        try:  # one %-format of the whole row: about a third cheaper than a join of f-strings
            text = self._row_format % tuple(values)
        except TypeError:  # a row of another length or non-numbers: the general path
            text = ",".join(f"{float(v):.9g}" for v in values) + "\n"
        self._put(text)
        self.rows += 1
        if self.rows % self._flush_every == 0:
            self._flush()


# ============================================================================ the node


class Phase(enum.IntEnum):
    CONNECT = 0
    PREFLIGHT = 1  # streaming proof-of-life setpoints, switching to OFFBOARD, arming
    MISSION = 2
    LANDING = 3


@dataclass
class NodeConfig:
    """Everything an offboard flight needs (what the run's manifest records)."""

    mission: Mission = Mission.CIRCLE
    controller: ControllerKind = ControllerKind.RFBL
    observer: ObserverKind = ObserverKind.NHDO
    #: None: for RFBL the SIL configuration (control/sil_gains.py: gains, feed-forward and the
    #: 10 rad/s NHDO, what ``quadsil fly --gains auto`` flies), else the paper's table
    gains: object | None = None
    observer_gains: np.ndarray | None = None  # None: with gains, NHDO defaults
    options: ControlOptions | None = None  # None: flight_options(airframe)
    reading: ModelReading = ModelReading.PHYSICAL
    airframe: FlightAirframe | None = None  # None: iris
    instance: int = 0
    duration_s: float | None = None  # None: the mission's duration
    printed_circle: bool = False
    stream_interval_usec: int = 4000  # 250 Hz
    preflight_stream_s: float = 0.5  # autopilot seconds of setpoints before OFFBOARD
    #: Autopilot time (s) of the mission's t = 0: a fixed instant of simulated time, so that
    #: the same seed meets the same sensor noise and disturbance phase whatever the wall
    #: clock did during start-up (the node arms ``arm_lead_s`` before it). None: start as
    #: soon as OFFBOARD and arming are accepted. If the autopilot is ready only later, the
    #: flight starts at the next whole second (and says so in the log).
    start_at_s: float | None = 15.0
    arm_lead_s: float = 1.0
    connect_timeout_s: float = 60.0  # wall: heartbeat and first state sample
    ready_timeout_s: float = 60.0  # wall: pre-arm check
    link_timeout_s: float = 5.0  # wall: silence that counts as a dead autopilot
    command_timeout_s: float = 1.0  # wall: per COMMAND_LONG attempt
    command_retries: int = 5
    land_timeout_s: float = 60.0  # autopilot seconds from NAV_LAND to disarm
    #: Until the vehicle has risen this far above where the mission started, the attitude
    #: setpoint is level (yaw from the controller): a vehicle standing on the ground cannot
    #: tilt, so a tilted setpoint with rotors partly off would pin it there.
    liftoff_height_m: float = 0.05
    crash_tilt_rad: float = math.radians(80.0)
    diverged_error_m: float = 50.0
    #: Streams of the API link switched off (SET_MESSAGE_INTERVAL -1) before the flight: the
    #: node needs only ODOMETRY, HEARTBEAT, SYS_STATUS, COMMAND_ACK and STATUSTEXT, and every
    #: other message costs both sides time at faster-than-real-time lockstep.
    disable_streams: tuple[int, ...] = (
        M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        M.MAVLINK_MSG_ID_HIGHRES_IMU, M.MAVLINK_MSG_ID_ALTITUDE, M.MAVLINK_MSG_ID_VFR_HUD,
        M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        M.MAVLINK_MSG_ID_TIMESYNC, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
        M.MAVLINK_MSG_ID_SCALED_PRESSURE, M.MAVLINK_MSG_ID_SYSTEM_TIME,
    )
    disturbance: object | None = None  # a DisturbanceSpec: logs the true d (vehicle time)
    log_path: Path | None = None
    tlog_path: Path | None = None
    host: str = "127.0.0.1"

    @property
    def duration(self) -> float:
        if self.duration_s is not None:
            return float(self.duration_s)
        return Reference(self.mission).duration_s


@dataclass
class FlightResult:
    status: FlightStatus
    reason: str
    axes: dict[str, dict]  # SIL indices per tracked axis (as quadsil sim --json)
    sim_s: float  # mission time flown
    wall_s: float  # wall time of the mission part (t = 0 to the end of the mission)
    samples: int
    hover_thrust: float
    t0_usec: int | None
    stats: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == FlightStatus.COMPLETED


class _SocketSink:
    """pymavlink ``file`` for sending: to the autopilot's address, tlogged."""

    def __init__(self, node: OffboardNode) -> None:
        self.node = node

    def write(self, buf: bytes) -> None:
        self.node._send_raw(bytes(buf))


class OffboardNode:
    """One offboard flight (see the module doc). ``abort_check`` is called about every 0.1 s of
    wall time while waiting and may return a reason to stop (e.g. a watched process died).
    ``signing_key`` (32 bytes): MAVLink 2 signing of everything the node sends, and only
    signed input accepted (quadsil.bridge.mavlink.signing); not part of the manifest."""

    def __init__(
        self,
        config: NodeConfig,
        abort_check: Callable[[], str | None] | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        from quadsil.control.comparison import default_gains
        from quadsil.control.sil_gains import auto_gains_name, sil_config
        from quadsil.vehicle.flight_vehicle import flight_airframe

        self.cfg = config
        self.abort_check = abort_check
        self.airframe = config.airframe or flight_airframe("iris")
        self.thrust_model = ThrustModel.from_airframe(self.airframe)
        self.params = paper_params_for(self.airframe)
        gains, obs_gains, options = config.gains, config.observer_gains, config.options
        if gains is None and auto_gains_name(config.controller) == "sil":
            # Table 18's gains limit-cycle behind a real attitude loop (the Zenoh mission
            # service flew a 0.3 rad/s ellipse with a 1.5 m, ~3 rad/s cycle on them)
            gains, sil_options, sil_nhdo = sil_config()
            obs_gains = sil_nhdo.to_array() if obs_gains is None else obs_gains
            options = sil_options if options is None else options
        if gains is None:
            gains = default_gains(config.controller)
        if obs_gains is None:
            from quadsil.control.nhdo import NhdoGains

            obs_gains = NhdoGains().to_array()
        self.options = flight_options(self.airframe, options)
        self.controller = DiscreteController(
            config.controller, gains, self.options, config.observer, obs_gains,
            self.params.to_array(), config.reading, FLIGHT_ESTIMATED_AXES,
        )  # fmt: skip
        self.law = FlightSetpointLaw(self.controller, self.thrust_model.normalised,
                                     config.liftoff_height_m)
        self.reference = Reference(config.mission, config.printed_circle)
        # Load (or compile) the kernels now: the first call costs seconds, far more than the
        # autopilot's offboard-loss timeout if it happened at t = 0 of the mission.
        self.controller.update(0.0, np.zeros(N_STATE), self.reference.vector(0.0))
        self.controller.reset()
        scratch = np.zeros(N_ACC)
        indices_start(scratch, 0.0)
        indices_add(scratch, 0.0, 0.0)
        self.port = API_REMOTE_PORT + (config.instance if config.instance <= 9 else 9)
        self.sock: socket.socket | None = None
        self.mav = M.MAVLink(_SocketSink(self), SYSTEM_ID, COMPONENT_ID)
        self.parser = M.MAVLink(None, SYSTEM_ID, COMPONENT_ID)
        self.parser.robust_parsing = True
        if signing_key is not None:
            enable_signing(self.mav, signing_key)
            enable_signing(self.parser, signing_key, sign_outgoing=False)
        #: Unsigned links: ODOMETRY decoded and SET_ATTITUDE_TARGET framed without pymavlink's
        #: parser and packer (the same bytes; signing needs pymavlink's).
        self._fast_path = signing_key is None
        self.tlog: Tlog | None = None
        self.csv: CsvLog | None = None
        # link state
        self.peer: tuple[str, int] | None = None
        self.target_system = 0
        self.last_rx_wall = 0.0
        self.hb_seen = False
        self.hb_armed = False
        self.hb_mode = 0
        self.hb_at_usec = -1  # autopilot time of the sample before that heartbeat
        self.prearm_known = False
        self.prearm_ok = False
        self.hb_px4 = False
        self.acks: dict[int, int] = {}
        self.outbox: list = []  # commands waiting for the next state sample
        self._inbox: deque = deque()  # (message, address) received, not yet handled
        self.statustexts: list[str] = []
        # flight state
        self.phase = Phase.CONNECT
        self.samples = 0
        self.mission_samples = 0
        self.last_sample: StateSample | None = None
        self.first_preflight_usec: int | None = None
        self.t0_usec: int | None = None
        self.start_height_m = 0.0
        self.start_usec = 0  # autopilot time of t = 0 (0: the first sample in MISSION)
        self.lifted_off = False
        self.t_mission = 0.0
        self.mission_done = False
        self.failure: FlightAbortError | None = None
        self.bad_samples = 0
        self.next_heartbeat_usec = 0
        self.acc = np.zeros((len(TRACKED_AXES), N_ACC))
        self.mission_wall_start: float | None = None
        self.mission_wall_end: float | None = None
        self.last_output: DiscreteOutput | None = None
        self.last_setpoint: tuple[tuple[float, float, float, float], float] | None = None

    # ------------------------------------------------------------------ sockets
    def open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        try:
            s.bind((self.cfg.host, self.port))
        except OSError:
            s.close()
            raise
        s.settimeout(0.05)
        self.sock = s
        if self.cfg.tlog_path is not None:
            self.tlog = Tlog(self.cfg.tlog_path)
        if self.cfg.log_path is not None:
            self.csv = CsvLog(self.cfg.log_path, log_columns())

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.tlog is not None:
            self.tlog.close()
        if self.csv is not None:
            self.csv.close()

    def _send_raw(self, buf: bytes) -> None:
        if self.peer is None or self.sock is None:
            return
        try:
            self.sock.sendto(buf, self.peer)
        except OSError as exc:
            log.warning("send to %s:%d failed: %s", *self.peer, exc)
            return
        if self.tlog is not None:
            self.tlog.write(buf)

    def _pump(self) -> None:
        """Handle one message: the next one already received, else the first of the next
        datagram (waiting at most the socket timeout for it).

        One message per call, so that :meth:`_wait_for` checks its condition between any two
        messages: what the node does next (OFFBOARD, arming, landing, the phase it answers a
        sample in) then depends only on the messages before it, never on how many happened to
        be queued when the node looked. With several per call, whether the ODOMETRY right after
        the OFFBOARD ack was answered before or after the arm command was queued depended on
        timing, and arming landed one 4 ms step apart between runs of the same seed.
        """
        assert self.sock is not None
        if not self._inbox:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("receive failed: %s", exc)
                return
            self._receive_datagram(data, addr)
            if not self._inbox:
                return
        msg, addr = self._inbox.popleft()
        if self.tlog is not None:
            self.tlog.write(bytes(msg.get_msgbuf()))
        try:
            self._handle(msg, addr)
        except FlightAbortError as exc:
            self.failure = self.failure or exc
        except (TypeError, ValueError, AttributeError, OverflowError) as exc:
            log.warning("malformed %s ignored: %r", msg.get_type(), exc)

    def _receive_datagram(self, data: bytes, addr) -> None:
        """Parse one datagram into the inbox (its valid messages, in order)."""
        if not str(addr[0]).startswith("127."):
            log.warning("datagram from non-loopback %s ignored", addr[0])
            return
        if self._fast_path and not self.parser.buf_len():
            odo = fast_odometry(data)
            if odo is not None:
                self._inbox.append((odo, addr))
                return
            frames = frames_v2(data)
            if frames is not None and len(frames) > 1:
                for frame in frames:  # the same messages in the same order, ODOMETRY fast
                    odo = fast_odometry(frame)
                    if odo is not None:
                        self._inbox.append((odo, addr))
                    else:
                        self._parse(frame, addr)
                return
        self._parse(data, addr)

    def _parse(self, data: bytes, addr) -> None:
        """pymavlink's parse of ``data`` into the inbox (its valid messages, in order)."""
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception as exc:  # malformed input must not stop the flight
            log.warning("unparsable datagram from %s:%d: %r", addr[0], addr[1], exc)
            return
        for msg in msgs:
            if not isinstance(msg, (M.MAVLink_bad_data, M.MAVLink_unknown)):
                self._inbox.append((msg, addr))

    # ------------------------------------------------------------------ messages
    def _handle(self, msg, addr) -> None:
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT:
            return
        self.last_rx_wall = time.monotonic()
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if self.peer is None:
                self.peer = (addr[0], addr[1])
                self.target_system = msg.get_srcSystem()
                log.info("autopilot system %d at %s:%d", self.target_system, *self.peer)
            if msg.get_srcSystem() != self.target_system:
                return
            self.hb_seen = True
            self.hb_px4 = msg.autopilot == M.MAV_AUTOPILOT_PX4
            self.hb_armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.hb_mode = int(msg.custom_mode)
            self.hb_at_usec = self.last_sample.time_usec if self.last_sample else -1
            return
        if msg.get_srcSystem() != self.target_system:
            return
        if mtype == "ODOMETRY":
            self._on_odometry(msg)
        elif mtype == "COMMAND_ACK":
            self.acks[int(msg.command)] = int(msg.result)
        elif mtype == "SYS_STATUS":
            # PX4 (mavlink streams/SYS_STATUS.hpp) sets the bit in health alone
            if msg.onboard_control_sensors_present & PREARM_BIT or self.hb_px4:
                self.prearm_known = True
                self.prearm_ok = bool(msg.onboard_control_sensors_health & PREARM_BIT)
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            text = text.split("\0", 1)[0]
            self.statustexts.append(text)
            log.info("autopilot: %s", text)

    def _on_odometry(self, msg) -> None:
        sample = state_from_odometry(msg)
        if sample is None:
            self.bad_samples += 1
            if self.bad_samples <= 5:
                log.warning("ODOMETRY with non-finite or invalid values ignored")
            return
        last = self.last_sample
        if last is not None and sample.time_usec <= last.time_usec:
            return  # not a new sample
        self.last_sample = sample
        self.samples += 1
        self._heartbeat(sample.time_usec)
        # Commands leave just before the setpoint that answers this sample, so an autopilot
        # that waits for that answer (offboard lockstep) also sees them at a fixed step.
        commanded = bool(self.outbox)
        while self.outbox:
            self.mav.send(self.outbox.pop(0))
        if self.phase == Phase.PREFLIGHT:
            if self.first_preflight_usec is None:
                self.first_preflight_usec = sample.time_usec
            self._send_idle(sample)
        elif self.phase == Phase.MISSION:
            if sample.time_usec < self.start_usec:
                self._send_idle(sample)  # armed, waiting for the planned t = 0
            else:
                self._mission_step(sample)
        elif self.phase == Phase.LANDING:
            if commanded and self.last_setpoint is not None:
                # NAV_LAND goes out with a setpoint too: an autopilot in offboard lockstep
                # waits for one answering this sample, and leaves OFFBOARD on the command
                self._send_attitude(sample.time_usec, *self.last_setpoint)
            self._log_row(sample, None, None)

    def _heartbeat(self, now_usec: int) -> None:
        if now_usec >= self.next_heartbeat_usec:
            self.next_heartbeat_usec = now_usec + 1_000_000
            self.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0,
                                    0, M.MAV_STATE_ACTIVE)

    # ------------------------------------------------------------------ setpoints
    def _send_attitude(self, time_usec: int, q_ned_frd, thrust: float) -> None:
        time_boot_ms = (time_usec // 1000) & 0xFFFFFFFF
        if self._fast_path:  # the bytes of mav.send, packed and framed at a fifth of its cost
            qw, qx, qy, qz = (float(v) for v in q_ned_frd)
            payload = _SET_ATTITUDE_TARGET.pack(
                time_boot_ms, qw, qx, qy, qz, 0.0, 0.0, 0.0, float(thrust), self.target_system,
                AUTOPILOT_COMPONENT, ATTITUDE_AND_THRUST,
            )  # fmt: skip
            self._send_raw(frame_payload_v2(self.mav, _SET_ATTITUDE_TARGET_ID,
                                            _SET_ATTITUDE_TARGET_CRC_EXTRA, payload))  # fmt: skip
            return
        self.mav.send(M.MAVLink_set_attitude_target_message(
            time_boot_ms, self.target_system, AUTOPILOT_COMPONENT, ATTITUDE_AND_THRUST,
            [float(v) for v in q_ned_frd], 0.0, 0.0, 0.0, float(thrust),
        ))  # fmt: skip

    def _send_idle(self, sample: StateSample) -> None:
        """Level at the current heading, zero thrust: proof of life before the mission."""
        q = frames.quat_enu_flu_to_ned_frd_wxyz(
            *frames.quat_from_euler_zyx_wxyz(0.0, 0.0, float(sample.x12[S_PSI]))
        )
        self._send_attitude(sample.time_usec, q, 0.0)

    def _mission_step(self, sample: StateSample) -> None:
        if self.mission_done:  # samples that came after the last one: hold the last setpoint
            if self.last_setpoint is not None:
                self._send_attitude(sample.time_usec, *self.last_setpoint)
            return
        if self.t0_usec is None:
            # t = 0 is the planned instant itself (the first sample may come a poll after it),
            # so mission time is vehicle time minus a fixed offset
            self.t0_usec = self.start_usec if self.start_usec > 0 else sample.time_usec
            self.start_height_m = float(sample.x12[S_Z])
            self.law.start(sample.x12)
            self._start_indices(sample)
            self.mission_wall_start = time.perf_counter()
        t = (sample.time_usec - self.t0_usec) * 1e-6
        self.t_mission = t
        r = self.reference.vector(t)
        sp = self.law.update(t, sample.x12, r)
        out, thrust, att = sp.output, sp.thrust_norm, sp.attitude_rad
        self.last_output = out
        self.lifted_off = self.law.lifted_off
        q = frames.quat_enu_flu_to_ned_frd_wxyz(*frames.quat_from_euler_zyx_wxyz(*att))
        self._send_attitude(sample.time_usec, q, thrust)
        self.last_setpoint = (q, thrust)
        self.mission_samples += 1
        err = self._errors(sample.x12, r)
        for a in range(len(TRACKED_AXES)):
            indices_add(self.acc[a], t, err[a])
        self._log_row(sample, r, out, thrust, q, err, att)
        self._check_flight(sample, t, err)
        if t >= self.cfg.duration - 1e-9:
            self.mission_done = True
            self.mission_wall_end = time.perf_counter()

    @staticmethod
    def _errors(x: np.ndarray, r: np.ndarray) -> tuple[float, float, float, float]:
        return (
            float(x[S_X] - r[R_X]),
            float(x[S_Y] - r[R_Y]),
            float(x[S_Z] - r[R_Z]),
            frames.wrap_pi(float(x[S_PSI] - r[R_YAW])),
        )

    def _start_indices(self, sample: StateSample) -> None:
        r0 = self.reference.vector(0.0)
        err = self._errors(sample.x12, r0)
        for a in range(len(TRACKED_AXES)):
            indices_start(self.acc[a], SETTLING_BAND * abs(err[a]))

    def _check_flight(self, sample: StateSample, t: float, err) -> None:
        x = sample.x12
        tilt = math.acos(max(-1.0, min(1.0, math.cos(x[S_PHI]) * math.cos(x[S_THETA]))))
        if tilt > self.cfg.crash_tilt_rad:
            raise FlightAbortError(FlightStatus.CRASHED,
                              f"vehicle tilted {math.degrees(tilt):.0f} deg at t = {t:.2f} s")
        if max(abs(e) for e in err[:3]) > self.cfg.diverged_error_m:
            raise FlightAbortError(FlightStatus.DIVERGED,
                              f"tracking error above {self.cfg.diverged_error_m:g} m "
                              f"at t = {t:.2f} s")
        # A heartbeat that left the autopilot after t = 0 plus a margin must say armed/offboard.
        if self.hb_at_usec > (self.t0_usec or 0) + 200_000:
            if not self.hb_armed:
                raise FlightAbortError(FlightStatus.DISARMED,
                                  f"autopilot disarmed during the mission at t = {t:.2f} s")
            if self.hb_mode != PX4_CUSTOM_OFFBOARD:
                raise FlightAbortError(FlightStatus.LEFT_OFFBOARD,
                                  f"autopilot left OFFBOARD (custom mode 0x{self.hb_mode:08x}) "
                                  f"at t = {t:.2f} s{self._last_text()}")

    def _last_text(self) -> str:
        return f" ({self.statustexts[-1]})" if self.statustexts else ""

    def _disturbance_at(self, time_usec: int) -> np.ndarray:
        spec = self.cfg.disturbance
        if spec is None:
            return np.full(len(AXIS_NAMES), math.nan)
        return spec.at(time_usec * 1e-6)

    def _log_row(self, sample: StateSample, r, out: DiscreteOutput | None, thrust=math.nan,
                 q=None, err=None, att=None) -> None:
        if self.csv is None:
            return
        t = (sample.time_usec - (self.t0_usec or sample.time_usec)) * 1e-6
        nan = math.nan
        if r is None:
            r = self.reference.vector(min(t, self.cfg.duration))
        if err is None:
            err = self._errors(sample.x12, r)
        # numpy arrays as lists of floats first (the same values, a quarter of the cost of
        # unpacking them element by element)
        row: list[float] = [t, sample.time_usec, int(self.phase), *_floats(r),
                            *sample.x12.tolist(), *err]  # fmt: skip
        if out is None:
            row += [nan] * 9 + [nan] * 6 + [nan] * 6
        else:
            row += [out.thrust_n, thrust, *att, *q, *_floats(out.u), *_floats(out.d_hat)]
        row += _floats(self._disturbance_at(sample.time_usec))
        if out is None:
            row += [nan] * (N_CONTROLLER_STATES + N_OBSERVER_STATES)
        else:
            row += [*_floats(out.controller_state), *_floats(out.observer_state)]
        self.csv.add(row)

    # ------------------------------------------------------------------ waiting
    def _wait_for(self, cond: Callable[[], bool], wall_timeout_s: float | None,
                  status: FlightStatus, what: str, raise_on_timeout: bool = True) -> bool:
        """Pump messages until ``cond()``; FlightAbortError on silence, an outside abort or (with
        ``raise_on_timeout``) the timeout, else False on the timeout."""
        start = time.monotonic()
        next_check = start
        while True:
            self._pump()
            if self.failure is not None:
                raise self.failure
            if cond():
                return True
            now = time.monotonic()
            if wall_timeout_s is not None and now - start > wall_timeout_s:
                if not raise_on_timeout:
                    return False
                raise FlightAbortError(status, what)
            # Silence counts once state samples flow: before the first one an autopilot in
            # lockstep may be waiting for a slow simulator with its clock (and so its
            # HEARTBEAT) stopped, and the wait's own (connect) timeout bounds it.
            if (self.last_sample is not None
                    and now - self.last_rx_wall > self.cfg.link_timeout_s):  # fmt: skip
                raise FlightAbortError(FlightStatus.LINK_LOST,
                                  f"no message from the autopilot for "
                                  f"{self.cfg.link_timeout_s:g} s")
            if self.abort_check is not None and now >= next_check:
                next_check = now + 0.1
                reason = self.abort_check()
                if reason:
                    raise FlightAbortError(FlightStatus.ABORTED, reason)

    def _wait_sim(self, seconds: float, status: FlightStatus, what: str) -> None:
        """Wait for ``seconds`` of autopilot time (counted on state samples)."""
        start = self.last_sample.time_usec if self.last_sample else None
        if start is None:
            self._wait_for(lambda: self.last_sample is not None, self.cfg.connect_timeout_s,
                           status, what)
            start = self.last_sample.time_usec
        end = start + int(seconds * 1e6)
        self._wait_for(lambda: self.last_sample.time_usec >= end, None, status, what)

    def _command(self, command: int, params: tuple[float, ...], status: FlightStatus,
                 what: str, required: bool = True) -> bool:
        """COMMAND_LONG with retries until an ACK; FlightAbortError unless ACCEPTED (or, when
        not ``required``, False)."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(self.cfg.command_retries):
            self.acks.pop(command, None)
            msg = M.MAVLink_command_long_message(self.target_system, AUTOPILOT_COMPONENT,
                                                 command, attempt, *p)
            if self.last_sample is None:
                self.mav.send(msg)
            else:
                self.outbox.append(msg)  # goes out with the answer to the next sample
            answered = self._wait_for(
                lambda: command in self.acks and self.acks[command] != M.MAV_RESULT_IN_PROGRESS,
                self.cfg.command_timeout_s, status, what, raise_on_timeout=False,
            )
            if not answered:
                continue
            result = self.acks[command]
            if result == M.MAV_RESULT_ACCEPTED:
                return True
            if not required:
                log.info("%s (result %d)", what, result)
                return False
            retry = attempt + 1 < self.cfg.command_retries
            if result == M.MAV_RESULT_TEMPORARILY_REJECTED and retry:
                self._wait_sim(0.2, status, what)
                continue
            raise FlightAbortError(status, f"{what}: result {result}{self._last_text()}")
        if not required:
            log.warning("%s: no answer", what)
            return False
        raise FlightAbortError(status, f"{what}: no answer")

    # ------------------------------------------------------------------ the flight
    def fly(self) -> FlightResult:
        """Connect, take off in OFFBOARD, fly the mission, land; never raises FlightAbortError."""
        status, reason = FlightStatus.COMPLETED, ""
        wall0 = time.perf_counter()
        cpu0 = time.process_time()
        own_socket = self.sock is None
        try:
            if own_socket:
                self.open()
            self._fly()
        except FlightAbortError as exc:
            status, reason = exc.status, exc.reason
        except KeyboardInterrupt:
            status, reason = FlightStatus.ABORTED, "interrupted"
        finally:
            if own_socket:
                self.close()
        end = self.mission_wall_end or time.perf_counter()
        wall = end - (self.mission_wall_start or wall0) if self.mission_wall_start else 0.0
        return FlightResult(
            status=status,
            reason=reason,
            axes=self.indices(),
            sim_s=self.t_mission,
            wall_s=wall,
            samples=self.mission_samples,
            hover_thrust=self.thrust_model.hover,
            t0_usec=self.t0_usec,
            stats={"samples": self.samples, "bad_samples": self.bad_samples,
                   "cpu_s": time.process_time() - cpu0,
                   "statustexts": self.statustexts[-20:]},
        )

    def _fly(self) -> None:
        cfg = self.cfg
        self._wait_for(lambda: self.hb_seen, cfg.connect_timeout_s, FlightStatus.NO_AUTOPILOT,
                       f"no HEARTBEAT from an autopilot on 127.0.0.1:{self.port} within "
                       f"{cfg.connect_timeout_s:g} s")
        self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                      (float(M.MAVLINK_MSG_ID_ODOMETRY), float(cfg.stream_interval_usec)),
                      FlightStatus.NO_AUTOPILOT, "SET_MESSAGE_INTERVAL ODOMETRY refused")
        for msg_id in cfg.disable_streams:
            self._command(M.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), -1.0),
                          FlightStatus.NO_AUTOPILOT, f"SET_MESSAGE_INTERVAL {msg_id} refused",
                          required=False)
        self._wait_for(lambda: self.last_sample is not None, cfg.connect_timeout_s,
                       FlightStatus.NOT_READY,
                       "no valid position (ODOMETRY) from the autopilot")
        self._wait_for(lambda: not self.prearm_known or self.prearm_ok, cfg.ready_timeout_s,
                       FlightStatus.NOT_READY, f"pre-arm checks not passing{self._last_text()}")
        self.phase = Phase.PREFLIGHT
        self._wait_sim(cfg.preflight_stream_s, FlightStatus.NO_AUTOPILOT,
                       "no state samples while streaming setpoints")
        if cfg.start_at_s is not None:
            self._plan_start(int(round(cfg.start_at_s * 1e6)))
        self._command(M.MAV_CMD_DO_SET_MODE,
                      (float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_MAIN_OFFBOARD), 0.0),
                      FlightStatus.OFFBOARD_DENIED, "OFFBOARD denied")
        self._arm()
        self.phase = Phase.MISSION
        self._wait_for(lambda: self.mission_done, None, FlightStatus.LINK_LOST, "mission")
        self.phase = Phase.LANDING
        self._command(M.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                                           math.nan), FlightStatus.LAND_FAILED, "land refused")
        land_start = self.last_sample.time_usec
        land_end = land_start + int(cfg.land_timeout_s * 1e6)
        self._wait_for(lambda: (not self.hb_armed and self.hb_at_usec > land_start)
                       or self.last_sample.time_usec > land_end, None,
                       FlightStatus.LAND_FAILED, "landing")
        if self.hb_armed:
            raise FlightAbortError(FlightStatus.LAND_FAILED,
                                   f"still armed {cfg.land_timeout_s:g} s after NAV_LAND")

    def _plan_start(self, planned_usec: int) -> None:
        """Mission t = 0 at ``planned_usec`` of autopilot time, or at the next whole second
        if the autopilot gets there less than ``arm_lead_s`` before it; then wait until
        ``arm_lead_s`` before it."""
        now = self.last_sample.time_usec
        start = planned_usec
        lead = int(round(self.cfg.arm_lead_s * 1e6))
        if now + lead > start:
            start = (now + lead) // 1_000_000 * 1_000_000 + 1_000_000
            log.warning("autopilot ready at %.3f s, after the planned start %.3f s - lead: "
                        "the mission starts at %.3f s instead", now * 1e-6,
                        planned_usec * 1e-6, start * 1e-6)  # fmt: skip
        self.start_usec = start
        self._wait_for(lambda: self.last_sample.time_usec >= start - lead, None,
                       FlightStatus.NO_AUTOPILOT, "waiting for the start time")

    def _arm(self) -> None:
        """Arm, riding out an autopilot's passing health failures.

        PX4 answers TEMPORARILY_REJECTED while a health check flaps (seen on PX4 SITL at
        14 s: "Preflight Fail: heading estimate not stable" for a few seconds after its
        SYS_STATUS pre-arm bit had been set; four of six back-to-back flights failed on it).
        Once ``_command``'s quick retries are spent, the node waits for the pre-arm bit and
        ``ARM_RETRY_S`` of autopilot time, moves the mission's t = 0 to the next whole second
        that leaves ``arm_lead_s`` (so the reference never runs while the vehicle waits on
        the ground) and asks again, for at most ``ready_timeout_s`` of wall time. Any other
        answer (DENIED, FAILED, ...) ends the flight at once."""
        cfg = self.cfg
        deadline = time.monotonic() + cfg.ready_timeout_s
        rejections = 0
        while True:
            try:
                self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,),
                              FlightStatus.ARMING_DENIED, "arming denied")
                if rejections and self.start_usec > 0:
                    # accepted after more quick retries: keep at least half the lead
                    lead = int(round(cfg.arm_lead_s * 1e6))
                    if self.last_sample.time_usec + lead // 2 > self.start_usec:
                        self._plan_start(self.start_usec)
                return
            except FlightAbortError as exc:
                temporary = (self.acks.get(M.MAV_CMD_COMPONENT_ARM_DISARM)
                             == M.MAV_RESULT_TEMPORARILY_REJECTED)
                rejections += 1
                if not temporary:
                    raise
                if time.monotonic() >= deadline:
                    raise FlightAbortError(exc.status, f"{exc.reason}; temporarily rejected "
                                           f"{rejections} time(s) in {cfg.ready_timeout_s:g} "
                                           f"s") from None  # fmt: skip
                log.warning("arming temporarily rejected%s; asking again once the pre-arm "
                            "checks pass", self._last_text())
            remaining = max(0.1, deadline - time.monotonic())
            self._wait_for(lambda: not self.prearm_known or self.prearm_ok, remaining,
                           FlightStatus.ARMING_DENIED, f"arming denied: pre-arm checks not "
                           f"passing again{self._last_text()}")  # fmt: skip
            self._wait_sim(ARM_RETRY_S, FlightStatus.NO_AUTOPILOT,
                           "no state samples while waiting to arm")
            if self.start_usec > 0:
                self._plan_start(self.start_usec)

    def indices(self) -> dict[str, dict]:
        """SIL indices per tracked axis over the mission flown so far."""
        const = CONSTANT_AXES[self.cfg.mission]
        return {
            name: indices_result(self.acc[a], self.t_mission,
                                 name in const and self.acc[a][A_BAND] > 0.0)
            for a, name in enumerate(TRACKED_AXES)
        }


__all__ = [
    "FlightAbortError", "FlightResult", "FlightStatus", "NodeConfig", "OffboardNode", "ThrustModel",
    "paper_params_for", "state_from_odometry", "N_REF",
]
