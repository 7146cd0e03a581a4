"""The offboard node: a controller flying a paper mission through an autopilot's API link.

A MAVLink 2 participant on UDP 127.0.0.1:14540+i, where PX4 SITL's API link and quadsil's
embedded autopilot send. :class:`OffboardNode` waits for the autopilot's HEARTBEAT, asks for
ODOMETRY at 250 Hz (odometry.py), waits for a valid position and the pre-arm bit, streams level
zero-thrust setpoints, switches to OFFBOARD and arms (arming.py), flies the mission from
t = ``start_at_s`` of autopilot time, then sends NAV_LAND and waits for the disarm. Each mission
sample (NED/FRD -> ENU/FLU) goes to the controller (the built-in, or the plug-in
``NodeConfig.plugin`` built here by control/registry.py) through control/flight_setpoint.py,
and one SET_ATTITUDE_TARGET (attitude_target.py) answers it. A controller that misbehaves
(raises, answers no finite Command, breaks controller_budget.py's rule in real time) ends the
flight: setpoints stop, the autopilot's offboard-loss failsafe takes over, and the result is
CONTROLLER_FAILED once the autopilot has left OFFBOARD (or ``failsafe_wait_s`` passed). Every
time is the autopilot's time_usec; the wall clock only bounds waits. Messages are handled one
at a time and commands leave just before the setpoint answering a sample, so the embedded
autopilot's offboard lockstep repeats bit for bit. Logs: logs.py; bridge/offboard/README.md.
"""

from __future__ import annotations

import enum
import logging
import math
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge import frames
from quadsil.bridge.mavlink.px4_enums import Px4Mode
from quadsil.bridge.mavlink.signing import enable_signing
from quadsil.bridge.offboard.arming import offboard_and_arm
from quadsil.bridge.offboard.attitude_target import attitude_target_frame, attitude_target_message
from quadsil.bridge.offboard.controller_budget import UpdateBudget
from quadsil.bridge.offboard.csv_row_text import load_csv_row_g9
from quadsil.bridge.offboard.lockstep_proof import PingProof
from quadsil.bridge.offboard.logs import (
    NAN_AXES,
    NAN_CONTROLLER_STATE,
    NAN_INPUTS,
    NAN_OBSERVER_STATE,
    NAN_SETPOINT,
    CsvLog,
    Tlog,
    fill_log_row,
    log_columns,
    log_row,
)
from quadsil.bridge.offboard.odometry import (
    StateSample,
    fast_odometry,
    frames_v2,
    odometry_state12,
    state_from_odometry,
)
from quadsil.bridge.offboard.status import FlightAbortError, FlightStatus
from quadsil.bridge.simulator_link.lockstep_participant import LockstepParticipant
from quadsil.bridge.socket_timeouts import set_kernel_timeouts
from quadsil.control.builtin import BUILTIN_CLASSES, PaperController, PaperLawParams
from quadsil.control.discrete import DiscreteOutput
from quadsil.control.flight_setpoint import (
    FlightSetpointLaw,
    flight_options,
    flight_vehicle_model,
)
from quadsil.control.indices import (
    A_BAND,
    N_ACC,
    SETTLING_BAND,
    indices_add,
    indices_result,
    indices_start,
    tracking_errors,
)
from quadsil.control.laws import ControllerKind, ObserverKind
from quadsil.control.options import ControlOptions
from quadsil.control.plugin import Controller, ControllerError
from quadsil.control.registry import (
    ControllerChoice,
    ControllerLookupError,
    build,
    params_for,
    resolve,
)
from quadsil.missions.references import Reference
from quadsil.model.paper_model import (
    N_STATE,
    S_PHI,
    S_PSI,
    S_THETA,
    S_Z,
    ModelReading,
)
from quadsil.model.port_layout import api_remote_port
from quadsil.model.reference_layout import CONSTANT_AXES, TRACKED_AXES, Mission
from quadsil.vehicle.airframes.flight_airframe import FlightAirframe
from quadsil.vehicle.thrust_model import ThrustModel, paper_params_for

log = logging.getLogger(__name__)
M = mavlink2

SYSTEM_ID = 255
COMPONENT_ID = M.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
AUTOPILOT_COMPONENT = M.MAV_COMP_ID_AUTOPILOT1
PREARM_BIT = M.MAV_SYS_STATUS_PREARM_CHECK
#: The longest a receive or a send on the API link waits (s): the node's loop checks its
#: timeouts and the outside abort at least this often.
API_WAIT_S = 0.05


def bind_api_port(host: str, port: int) -> socket.socket:
    """A UDP socket bound to ``host``:``port`` for the node (OSError if the port is taken)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    try:
        s.bind((host, port))
    except OSError:
        s.close()
        raise
    return s


class Phase(enum.IntEnum):
    CONNECT = 0
    PREFLIGHT = 1  # streaming proof-of-life setpoints, switching to OFFBOARD, arming
    MISSION = 2
    LANDING = 3
    FAILSAFE = 4  # the controller failed: no setpoints, the autopilot's failsafe flies


@dataclass
class NodeConfig:
    """Everything an offboard flight needs (what the run's manifest records)."""

    mission: Mission = Mission.CIRCLE
    controller: ControllerKind = ControllerKind.RFBL
    #: ``--controller`` as written when it is not a built-in's short name (an entry point or
    #: ``package.module:Class``; control/registry.py), resolved and built in the node's
    #: process. A subclass of the paper's controllers flies as the built-in ``controller``
    #: does (gains, options, observer); None: the built-in ``controller``.
    plugin: str | None = None
    plugin_params: tuple[tuple[str, str], ...] = ()  # ``--controller-param`` name=value
    plugin_params_file: Path | None = None  # ``--controller-params`` TOML
    #: Real time (the autopilot does not wait for answers): each update is held to the
    #: control period of wall time (controller_budget.py); lockstep flights are not checked.
    controller_deadline: bool = False
    #: Autopilot seconds to watch for the offboard-loss failsafe after the controller failed.
    failsafe_wait_s: float = 5.0
    observer: ObserverKind = ObserverKind.NHDO
    #: None: for RFBL the SIL configuration (control/sil_gains.py: gains, feed-forward and the
    #: 10 rad/s NHDO, what ``quadsil fly --gains auto`` flies), else the paper's table
    gains: object | None = None
    observer_gains: np.ndarray | None = None  # None: with gains, NHDO defaults
    options: ControlOptions | None = None  # flight_options() is applied on top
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
    #: Join the vehicle's lockstep as a participant (UDP port ``lockstep_port``, default the
    #: vehicle's: 4560 + instance): each sample counts as answered when the PING sent after
    #: its answer comes back from the autopilot (bridge/offboard/lockstep_proof.py)
    lockstep_participant: bool = False
    lockstep_port: int | None = None
    lockstep_timeout_s: float = 0.5  # wall: the vehicle's longest wait for one answer
    #: wall: how long the vehicle waits for a sample the node has not received (PX4 skipped
    #: it) before it owes none
    lockstep_seen_timeout_s: float = 0.05

    @property
    def duration(self) -> float:
        if self.duration_s is not None:
            return float(self.duration_s)
        return Reference(self.mission).duration_s

    def plugin_choice(self) -> ControllerChoice | None:
        """The plug-in ``plugin`` names with its parameters checked (None without one);
        ControllerLookupError, naming the cause and the fix, if it cannot be flown."""
        if self.plugin is None:
            return None
        choice = resolve(self.plugin)
        params = dict(self.plugin_params)
        if issubclass(choice.cls, PaperController):
            if params or self.plugin_params_file is not None:
                raise ControllerLookupError(
                    f"controller {self.plugin!r} is one of the paper's: choose its gains and "
                    "observer with --gains, --observer and --feedforward, not controller "
                    "parameters")
        else:
            params_for(choice.cls, params, self.plugin_params_file)
        return choice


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
            # the paper's Table 18 gains limit-cycle behind a real attitude loop
            # (control/sil_gains.py)
            gains, sil_options, sil_nhdo = sil_config()
            obs_gains = sil_nhdo.to_array() if obs_gains is None else obs_gains
            options = sil_options if options is None else options
        if gains is None:
            gains = default_gains(config.controller)
        if obs_gains is None:
            from quadsil.control.nhdo import NhdoGains

            obs_gains = NhdoGains().to_array()
        self.options = flight_options(options, *self.thrust_model.limits_n())
        self.choice = config.plugin_choice()
        if self.choice is None or issubclass(self.choice.cls, PaperController):
            cls = (BUILTIN_CLASSES[config.controller.name.lower()] if self.choice is None
                   else self.choice.cls)  # fmt: skip
            self.controller: Controller = cls(
                PaperLawParams(observer=config.observer.name.lower()), gains=gains,
                options=self.options, observer_gains=obs_gains,
            )  # fmt: skip
        else:
            self.controller = build(self.choice, dict(config.plugin_params),
                                    config.plugin_params_file)
        self.controller_name = self.controller.name or type(self.controller).__name__
        vehicle_model = flight_vehicle_model(self.params, *self.thrust_model.limits_n(),
                                             config.reading)  # fmt: skip
        self.law = FlightSetpointLaw(self.controller, vehicle_model,
                                     self.thrust_model.normalised, config.liftoff_height_m)
        self.reference = Reference(config.mission, config.printed_circle)
        self.budget = UpdateBudget(self.controller_name) if config.controller_deadline else None
        self.controller_error: str | None = None
        self.failed_usec = 0  # autopilot time of the sample the controller failed on
        self.texts_at_failure = 0  # STATUSTEXTs received before it
        # Load (or compile) the kernels now: the first call costs seconds, far more than the
        # autopilot's offboard-loss timeout if it happened at t = 0 of the mission. A plug-in
        # that misbehaves here does so again in flight, where it ends the flight.
        try:
            self._start_law(np.zeros(N_STATE))
            self.law.update(0.0, np.zeros(N_STATE), self.reference.vector(0.0))
        except Exception as exc:
            if self.choice is None:
                raise
            log.info("controller %s failed its warm-up: %s", self.controller_name, exc)
        scratch = np.zeros(N_ACC)
        indices_start(scratch, 0.0)
        indices_add(scratch, 0.0, 0.0)
        odometry_state12(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, True,
                         np.zeros(N_STATE))
        load_csv_row_g9()
        self._row = np.empty(len(log_columns()))  # one CSV row, filled by fill_log_row
        fill_log_row(self._row, 0.0, 0, 0, self.reference.vector(0.0), np.zeros(N_STATE),
                     (0.0,) * 4, NAN_SETPOINT, NAN_INPUTS, NAN_AXES, NAN_AXES,
                     NAN_CONTROLLER_STATE, NAN_OBSERVER_STATE)  # fmt: skip
        self.port = api_remote_port(config.instance)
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
        self.proof: PingProof | None = None  # lockstep participant (open)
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
        self.last_sample_in_mission: int | None = None

    # ------------------------------------------------------------------ sockets
    def open(self, sock: socket.socket | None = None) -> None:
        """Bind the API port (or take ``sock``, bound to it by :func:`bind_api_port`) and
        open the logs."""
        s = sock if sock is not None else bind_api_port(self.cfg.host, self.port)
        set_kernel_timeouts(s, API_WAIT_S, API_WAIT_S)
        self.sock = s
        if self.cfg.tlog_path is not None:
            self.tlog = Tlog(self.cfg.tlog_path)
        if self.cfg.log_path is not None:
            self.csv = CsvLog(self.cfg.log_path, log_columns())
        if self.cfg.lockstep_participant:
            self.proof = PingProof(
                LockstepParticipant(self.cfg.instance, "offboard node", self.cfg.lockstep_port,
                                    timeout_s=self.cfg.lockstep_timeout_s, release=True,
                                    seen_timeout_s=self.cfg.lockstep_seen_timeout_s),
                SYSTEM_ID, COMPONENT_ID, self._transmit)

    def close(self) -> None:
        if self.proof is not None:
            self.proof.close()
            self.proof = None
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        if self.tlog is not None:
            self.tlog.close()
        if self.csv is not None:
            self.csv.close()

    def _send_raw(self, buf: bytes) -> None:
        if self.proof is not None and self.proof.hold(buf):
            return  # leaves with the sample's other answers at the vehicle's release
        self._transmit(buf)

    def _transmit(self, buf: bytes) -> None:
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

        One message per call, so that :meth:`wait_for` checks its condition between any two
        messages: what the node does next (OFFBOARD, arming, landing, the phase it answers a
        sample in) then depends only on the messages before it, never on how many happened to
        be queued when the node looked.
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
        elif mtype == "PING" and self.proof is not None:
            self.proof.on_ping(msg)
        elif mtype == "SYS_STATUS":
            # PX4 sets the bit in health alone (PX4 src/modules/mavlink/streams/SYS_STATUS.hpp)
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
        if self.proof is not None and self.phase != Phase.CONNECT:
            self.proof.begin(sample.time_usec)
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
        elif self.phase == Phase.FAILSAFE:
            self._log_row(sample, None, None)  # no setpoints: the autopilot's failsafe flies
        elif self.phase == Phase.LANDING:
            if commanded and self.last_setpoint is not None:
                # NAV_LAND goes out with a setpoint too: an autopilot in offboard lockstep
                # waits for one answering this sample, and leaves OFFBOARD on the command
                self._send_attitude(sample.time_usec, *self.last_setpoint)
            self._log_row(sample, None, None)
        if self.proof is not None and self.phase != Phase.CONNECT:  # streams are set up
            self.proof.sent(self.mav, sample.time_usec)

    def _heartbeat(self, now_usec: int) -> None:
        if now_usec >= self.next_heartbeat_usec:
            self.next_heartbeat_usec = now_usec + 1_000_000
            self.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0,
                                    0, M.MAV_STATE_ACTIVE)

    # ------------------------------------------------------------------ setpoints
    def _send_attitude(self, time_usec: int, q_ned_frd, thrust: float) -> None:
        if self._fast_path:
            self._send_raw(attitude_target_frame(self.mav, time_usec, q_ned_frd, thrust,
                                                 self.target_system, AUTOPILOT_COMPONENT))
            return
        self.mav.send(attitude_target_message(time_usec, q_ned_frd, thrust, self.target_system,
                                              AUTOPILOT_COMPONENT))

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
            self.mission_wall_start = time.perf_counter()
            self._start_indices(sample)
            try:
                self._start_law(sample.x12)
            except ControllerError as exc:
                self._controller_failed(sample, str(exc))
                return
        t = (sample.time_usec - self.t0_usec) * 1e-6
        self.t_mission = t
        r = self.reference.vector(t)
        try:
            sp = self._update_law(sample, t, r)
        except ControllerError as exc:
            self._controller_failed(sample, str(exc))
            return
        out, thrust, att = sp.output, sp.thrust_norm, sp.attitude_rad
        self.last_output = out
        self.lifted_off = self.law.lifted_off
        q = frames.quat_enu_flu_to_ned_frd_wxyz(*frames.quat_from_euler_zyx_wxyz(*att))
        self._send_attitude(sample.time_usec, q, thrust)
        self.last_setpoint = (q, thrust)
        self.mission_samples += 1
        err = tracking_errors(sample.x12, r)
        for a in range(len(TRACKED_AXES)):
            indices_add(self.acc[a], t, err[a])
        self._log_row(sample, r, out, thrust, q, err, att)
        self._check_flight(sample, t, err)
        if t >= self.cfg.duration - 1e-9:
            self.mission_done = True
            self.mission_wall_end = time.perf_counter()

    def _start_law(self, x12: np.ndarray) -> None:
        """The law's start (the controller's reset), a plug-in's exception as ControllerError."""
        try:
            self.law.start(x12)
        except Exception as exc:
            if self.choice is None:
                raise
            raise ControllerError(f"controller {self.controller_name} raised "
                                  f"{type(exc).__name__} in reset: {exc}") from exc

    def _update_law(self, sample: StateSample, t: float, r: np.ndarray):
        """One setpoint from the law, its wall time held to the budget in real time; a
        plug-in's misbehaviour (also outside ``update``, e.g. its disturbance estimate) as
        ControllerError."""
        wall0 = time.perf_counter()
        try:
            sp = self.law.update(t, sample.x12, r)
        except ControllerError:
            raise
        except Exception as exc:
            if self.choice is None:
                raise
            raise ControllerError(f"controller {self.controller_name} failed at t = {t:.3f} s: "
                                  f"{type(exc).__name__}: {exc}") from exc
        if self.budget is not None:
            last = self.last_sample_in_mission or sample.time_usec - self.cfg.stream_interval_usec
            self.budget.check(t, time.perf_counter() - wall0, (sample.time_usec - last) * 1e-6)
        self.last_sample_in_mission = sample.time_usec
        return sp

    def _controller_failed(self, sample: StateSample, message: str) -> None:
        """Stop answering: the flight ends once the autopilot's failsafe has taken over."""
        self.controller_error = " ".join(message.split())  # one line
        self.failed_usec = sample.time_usec
        self.texts_at_failure = len(self.statustexts)
        self.mission_wall_end = time.perf_counter()
        self.phase = Phase.FAILSAFE
        log.info("%s; setpoints stopped", self.controller_error)
        self._log_row(sample, None, None)

    def _await_failsafe(self) -> None:
        """After a controller failure: watch the autopilot leave OFFBOARD (its offboard-loss
        failsafe) for ``failsafe_wait_s`` of autopilot time, then end the flight."""
        failed, end = self.failed_usec, self.failed_usec + int(self.cfg.failsafe_wait_s * 1e6)

        def left() -> bool:
            return self.hb_at_usec > failed and self.hb_mode != Px4Mode.OFFBOARD

        try:
            self.wait_for(lambda: left() or self.last_sample.time_usec > end, None,
                          FlightStatus.CONTROLLER_FAILED, self.controller_error)
        except FlightAbortError as exc:  # e.g. the vehicle crashed under the failsafe
            raise FlightAbortError(FlightStatus.CONTROLLER_FAILED,
                                   f"{self.controller_error}; then {exc.reason}") from None
        if left():
            texts = [t for t in self.statustexts[self.texts_at_failure:] if "ailsafe" in t]
            mode = (Px4Mode(self.hb_mode).name if self.hb_mode in Px4Mode.__members__.values()
                    else f"custom mode 0x{self.hb_mode:08x}")  # fmt: skip
            how = f"{mode}: {texts[-1]}" if texts else mode
            after = f"the autopilot's failsafe took over ({how})"
        else:
            after = (f"the autopilot stayed in OFFBOARD {self.cfg.failsafe_wait_s:g} s "
                     "without setpoints")
        raise FlightAbortError(FlightStatus.CONTROLLER_FAILED,
                               f"{self.controller_error}; {after}")

    def _start_indices(self, sample: StateSample) -> None:
        r0 = self.reference.vector(0.0)
        err = tracking_errors(sample.x12, r0)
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
            if self.hb_mode != Px4Mode.OFFBOARD:
                raise FlightAbortError(FlightStatus.LEFT_OFFBOARD,
                                  f"autopilot left OFFBOARD (custom mode 0x{self.hb_mode:08x}) "
                                  f"at t = {t:.2f} s{self.last_text()}")

    def last_text(self) -> str:
        return f" ({self.statustexts[-1]})" if self.statustexts else ""

    def _disturbance_at(self, time_usec: int) -> np.ndarray:
        spec = self.cfg.disturbance
        if spec is None:
            return NAN_AXES
        return spec.at(time_usec * 1e-6)

    def _log_row(self, sample: StateSample, r, out: DiscreteOutput | None, thrust=math.nan,
                 q=None, err=None, att=None) -> None:
        if self.csv is None:
            return
        t = (sample.time_usec - (self.t0_usec or sample.time_usec)) * 1e-6
        if r is None:
            r = self.reference.vector(min(t, self.cfg.duration))
        if err is None:
            err = tracking_errors(sample.x12, r)
        d = self._disturbance_at(sample.time_usec)
        if out is None:
            sp, u, d_hat = NAN_SETPOINT, NAN_INPUTS, NAN_AXES
            cs, ob = NAN_CONTROLLER_STATE, NAN_OBSERVER_STATE
        else:
            sp = (out.thrust_n, thrust, *att, *q)
            u, d_hat, cs, ob = out.u, out.d_hat, out.controller_state, out.observer_state
            if not self.law.paper_update:  # a plug-in's: as fresh flat float64 arrays
                u, d_hat, cs, ob = (np.array(a, dtype=float).ravel() for a in (u, d_hat, cs, ob))
        if fill_log_row(self._row, t, sample.time_usec, int(self.phase), r, sample.x12, err,
                        sp, u, d_hat, d, cs, ob):
            self.csv.add_array(self._row)
        else:  # values that do not fill the row: the general path
            self.csv.add(log_row(t, sample.time_usec, int(self.phase), r, sample.x12, err, d,
                                 out, thrust, q, att))

    # ------------------------------------------------------------------ waiting
    def wait_for(self, cond: Callable[[], bool], wall_timeout_s: float | None,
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

    def wait_sim(self, seconds: float, status: FlightStatus, what: str) -> None:
        """Wait for ``seconds`` of autopilot time (counted on state samples)."""
        start = self.last_sample.time_usec if self.last_sample else None
        if start is None:
            self.wait_for(lambda: self.last_sample is not None, self.cfg.connect_timeout_s,
                           status, what)
            start = self.last_sample.time_usec
        end = start + int(seconds * 1e6)
        self.wait_for(lambda: self.last_sample.time_usec >= end, None, status, what)

    def command(self, command: int, params: tuple[float, ...], status: FlightStatus,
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
            answered = self.wait_for(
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
                self.wait_sim(0.2, status, what)
                continue
            raise FlightAbortError(status, f"{what}: result {result}{self.last_text()}")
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
                   "statustexts": self.statustexts[-20:],
                   **(self.budget.stats() if self.budget is not None else {})},
        )

    def _fly(self) -> None:
        cfg = self.cfg
        self.wait_for(lambda: self.hb_seen, cfg.connect_timeout_s, FlightStatus.NO_AUTOPILOT,
                       f"no HEARTBEAT from an autopilot on 127.0.0.1:{self.port} within "
                       f"{cfg.connect_timeout_s:g} s")
        self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                      (float(M.MAVLINK_MSG_ID_ODOMETRY), float(cfg.stream_interval_usec)),
                      FlightStatus.NO_AUTOPILOT, "SET_MESSAGE_INTERVAL ODOMETRY refused")
        for msg_id in cfg.disable_streams:
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), -1.0),
                          FlightStatus.NO_AUTOPILOT, f"SET_MESSAGE_INTERVAL {msg_id} refused",
                          required=False)
        self.wait_for(lambda: self.last_sample is not None, cfg.connect_timeout_s,
                       FlightStatus.NOT_READY,
                       "no valid position (ODOMETRY) from the autopilot")
        self.wait_for(lambda: not self.prearm_known or self.prearm_ok, cfg.ready_timeout_s,
                       FlightStatus.NOT_READY, f"pre-arm checks not passing{self.last_text()}")
        self.phase = Phase.PREFLIGHT
        self.wait_sim(cfg.preflight_stream_s, FlightStatus.NO_AUTOPILOT,
                       "no state samples while streaming setpoints")
        offboard_and_arm(self)
        self.phase = Phase.MISSION
        self.wait_for(lambda: self.mission_done or self.controller_error is not None, None,
                      FlightStatus.LINK_LOST, "mission")
        if self.controller_error is not None:
            self._await_failsafe()
        self.phase = Phase.LANDING
        self.command(M.MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, math.nan, math.nan, math.nan,
                                           math.nan), FlightStatus.LAND_FAILED, "land refused")
        land_start = self.last_sample.time_usec
        land_end = land_start + int(cfg.land_timeout_s * 1e6)
        self.wait_for(lambda: (not self.hb_armed and self.hb_at_usec > land_start)
                       or self.last_sample.time_usec > land_end, None,
                       FlightStatus.LAND_FAILED, "landing")
        if self.hb_armed:
            raise FlightAbortError(FlightStatus.LAND_FAILED,
                                   f"still armed {cfg.land_timeout_s:g} s after NAV_LAND")

    def indices(self) -> dict[str, dict]:
        """SIL indices per tracked axis over the mission flown so far."""
        const = CONSTANT_AXES[self.cfg.mission]
        return {
            name: indices_result(self.acc[a], self.t_mission,
                                 name in const and self.acc[a][A_BAND] > 0.0)
            for a, name in enumerate(TRACKED_AXES)
        }


__all__ = ["FlightResult", "NodeConfig", "OffboardNode", "Phase", "bind_api_port"]
