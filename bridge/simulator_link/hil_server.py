"""The HIL server: the flight vehicle on PX4's simulator link (TCP 127.0.0.1:4560+i).

It is the vehicle end PX4 src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp
connects to (docs/hil-step.md): TCP server, TCP_NODELAY, MAVLink 2. Every step it sends
HIL_SENSOR, HIL_GPS when a fix is due, HIL_STATE_QUATERNION (truth; until the peer turns it
off with SET_MESSAGE_INTERVAL -1) and a 1 Hz HEARTBEAT, with ``time_usec`` the simulated
clock; it takes HIL_ACTUATOR_CONTROLS (armed = mode & 128,
controls[0..3] -> motors 1..4 clamped to [0, 1], non-finite ones ignored). On disconnect it
accepts the next autopilot; the vehicle keeps its state and time.

:class:`ClockMode` LOCKSTEP: sensors at real-time pace until the first answer (boot), then one
physics step per answer with time_usec >= the sensors' t_k; it never advances time on its own
(``lockstep_pace`` N caps it at N x real time; ``rejoin_wait_s`` for an autopilot joining an
armed vehicle; ``quiet_boot_usec``: a boot with the clock but no sensor data, so that PX4's
modules see their first sample at a fixed time). REALTIME: steps on the wall clock (``speed``
x) with the latest command, holding the last one after ``actuator_timeout_s``. Malformed input
is counted and ignored; in lockstep nothing of the wall clock reaches the stream (same seed and
answers, same bytes).
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.deadlines import DeadlineMonitor
from quadsil.bridge.simulator_link.hil_messages import (
    MAV_MODE_FLAG_SAFETY_ARMED,
    HilEncoder,
    decode_actuator_frame,
)
from quadsil.bridge.socket_timeouts import set_kernel_timeouts
from quadsil.bridge.wall_pace import WallPace
from quadsil.model.port_layout import hil_port
from quadsil.vehicle.flight_vehicle import FlightVehicle, SensorFrame
from quadsil.vehicle.ground import CrashReason

log = logging.getLogger(__name__)

SEND_TIMEOUT_S = 5.0
#: Lockstep: the longest single wait for the answer before the loop looks at stop/stall.
ANSWER_WAIT_S = 0.1
#: Realtime: a loop this far behind its clock re-anchors it (the skipped periods count missed).
REANCHOR_S = 0.5
#: What the vehicle sends in the quiet boot (``HilConfig.quiet_boot_usec``): no sensor at all,
#: one HIL_SENSOR per 100 ms, so that PX4's clock only takes multiples of 100 ms, which every
#: period of PX4's module loops (4, 10, 20, 50, 100 ms ...) divides.
_NO_SENSORS = SensorFrame(0, None, None, None, None)
QUIET_BOOT_STEP_US = 100_000
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux value; Python does not export it
_TIMESPEC = struct.Struct("qq")
_CMSG_SPACE_TIMESPEC = socket.CMSG_SPACE(_TIMESPEC.size)
#: UTC used for HIL_GPS in lockstep unless given: 2026-01-01T00:00:00Z (deterministic streams).
DEFAULT_LOCKSTEP_UTC_START_USEC = 1_767_225_600_000_000

MSG_HEARTBEAT = mavlink2.MAVLINK_MSG_ID_HEARTBEAT
MSG_COMMAND_LONG = mavlink2.MAVLINK_MSG_ID_COMMAND_LONG
MSG_HIL_STATE_QUATERNION = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
MSG_HIL_ACTUATOR_CONTROLS = mavlink2.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
MSG_BAD_DATA = mavlink2.MAVLINK_MSG_ID_BAD_DATA
MSG_UNKNOWN = mavlink2.MAVLINK_MSG_ID_UNKNOWN


class ClockMode(enum.Enum):
    """How simulated time advances."""

    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


class ServerStop(enum.Enum):
    """Why :meth:`HilServer.run` returned."""

    STOPPED = "stopped"  # stop() was called (signal, test)
    MAX_STEPS = "max_steps"  # the configured number of steps was reached


@dataclass(frozen=True)
class HilConfig:
    """HIL server settings (defaults follow PX4 SITL's expectations)."""

    instance: int = 0
    host: str = "127.0.0.1"
    port: int | None = None  # None: 4560 + instance
    mode: ClockMode = ClockMode.LOCKSTEP
    speed: float = 1.0  # real-time factor (REALTIME mode and lockstep boot pacing)
    stall_timeout_s: float = 1.0  # lockstep: wall time without an answer before a stall report
    actuator_timeout_s: float = 0.2  # realtime: answer age that counts as lost (hold + report)
    boot_pacing: bool = True  # lockstep: real-time pace until the first actuator answer
    #: lockstep: once answers come, at most this many times real time (0: as fast as the
    #: answers come). For PX4 SITL, whose lockstep has no pacing of its own (module doc).
    lockstep_pace: float = 0.0
    rejoin_wait_s: float = 2.0  # lockstep: wall time a new autopilot gets to answer while armed
    groundtruth: bool = True  # send HIL_STATE_QUATERNION every step
    heartbeat_period_s: float = 1.0  # simulated seconds between HEARTBEATs
    utc_start_usec: int | None = None  # None: fixed default in lockstep, wall clock in realtime
    system_id: int | None = None  # None: instance + 1
    component_id: int = 200
    max_steps: int | None = None  # stop after this many physics steps (tests, benchmarks)
    log_interval_s: float = 5.0  # minimum wall time between repeated warnings of one kind
    report_interval_s: float = 1.0  # realtime: wall time between deadline reports (on_report)
    # lockstep: stop stepping at a crash and hold the clock there until stop() (quadsil fly:
    # the flight, its logs and its indices end at the crash's simulated time, whatever the
    # wall time the watcher takes to read the crash report)
    hold_on_crash: bool = False
    #: lockstep: serve lockstep participants on UDP at the HIL port's number and hold each
    #: step until they answered (bridge/simulator_link/lockstep_gate.py)
    participants: bool = False
    #: lockstep: until this simulated time (us) the clock moves in QUIET_BOOT_STEP_US leaps
    #: of HIL_SENSORs with no sensor group (fields_updated 0) and no HIL_GPS goes out, at
    #: real-time pace: PX4's startup script starts its modules on the wall clock, but each one
    #: starts at a multiple of the leap (its timers in the same phase every run) and sees its
    #: first sample at this fixed time, whatever the wall time the boot took
    quiet_boot_usec: int = 0

    @property
    def tcp_port(self) -> int:
        return self.port if self.port is not None else hil_port(self.instance)


@dataclass
class HilStats:
    """Counters of one server's life (all connections)."""

    steps: int = 0
    connections: int = 0
    answers: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0
    nan_commands: int = 0
    clamped_commands: int = 0
    stalls: int = 0
    held_boot_steps: int = 0  # lockstep boot-paced steps taken on an armed, held command
    actuator_timeouts: int = 0  # realtime steps run on a held (stale) command
    other_messages: int = 0
    crashes: int = 0


#: on_step(time_usec, frame, commands, armed): called once per physics step, after the
#: sensors for time_usec were sent (frame = the readings sent, commands = those applied next).
StepHook = Callable[[int, SensorFrame, list, bool], None]


class _Limited:
    """Rate-limited warnings, one budget per key; suppressed counts are reported."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, msg: str, *args) -> None:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        n = self._suppressed.pop(key, 0)
        self._last[key] = now
        if n:
            log.warning(msg + " (%d more suppressed)", *args, n)
        else:
            log.warning(msg, *args)


#: Real time: the most one read at a deadline takes (a full read is followed by another).
_RT_READ_BYTES = 65536


class _LinkClosedError(Exception):
    """The autopilot's connection ended."""


class RealtimeClock:
    """The REALTIME loop's clock: step k released at r_0 + k P and due at r_0 + (k+1) P, on
    absolute monotonic times (one sleep a step, no drift, no busy wait)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.release = time.monotonic()
        self.deadline = self.release + period_s

    def wait(self) -> tuple[float, tuple[float, int] | None]:
        """Sleep until the current step's deadline; (woken at, None or (late s, periods
        skipped) when the loop was more than ``REANCHOR_S`` behind and re-anchored)."""
        deadline = self.release + self.period_s
        now = time.monotonic()
        if deadline > now:
            time.sleep(deadline - now)
            now = time.monotonic()
        late = now - deadline
        behind = None
        if late > REANCHOR_S:
            skipped = int(late / self.period_s)
            deadline += skipped * self.period_s
            behind = (late, skipped)
        self.deadline = deadline
        return now, behind

    def advance(self) -> None:
        """The next step is released at this one's deadline."""
        self.release = self.deadline


class HilServer:
    """Serves one flight vehicle to one autopilot at a time."""

    def __init__(
        self, vehicle: FlightVehicle, config: HilConfig, on_step: StepHook | None = None
    ) -> None:
        imu_period_us = int(round(1e6 / vehicle.config.imu.rate_hz))
        self.vehicle = vehicle
        self.config = config
        self.on_step = on_step
        self.step_us = imu_period_us  # one HIL step = one IMU sample (PX4 IMU_INTEG_RATE 250)
        self.step_s = imu_period_us * 1e-6
        self.stats = HilStats()
        self._warn = _Limited(config.log_interval_s)
        self._stop = threading.Event()
        self._listen: socket.socket | None = None
        self.gate = None  # LockstepGate, with config.participants (bind)
        self._conn: socket.socket | None = None
        self.listening = threading.Event()
        n = vehicle.rotors.n
        self.commands: list[float] = [0.0] * n
        self.armed = False
        self._reset_link()
        if config.utc_start_usec is not None:
            self.utc_start_usec = int(config.utc_start_usec)
        elif config.mode is ClockMode.LOCKSTEP:
            self.utc_start_usec = DEFAULT_LOCKSTEP_UTC_START_USEC
        else:
            self.utc_start_usec = int(time.time() * 1e6)
        self._next_heartbeat_us = 0
        self._crash_reported = False
        self.connected_at = 0.0  # perf_counter() at the latest accept (for benchmarks)
        #: Realtime deadline accounting (all connections), and its periodic report hook.
        self.deadlines = DeadlineMonitor(self.step_s / config.speed if config.speed > 0 else 0.0)
        self.on_deadline_report: Callable[[dict], None] | None = None
        self._stamped = False
        self._hb_period_us = int(round(config.heartbeat_period_s * 1e6))
        self._next_report = 0.0

    # ------------------------------------------------------------------ control
    @property
    def port(self) -> int:
        """The bound TCP port (after :meth:`bind`)."""
        if self._listen is None:
            return self.config.tcp_port
        return self._listen.getsockname()[1]

    @property
    def time_usec(self) -> int:
        """time_usec of the sensors for the current vehicle state."""
        return self.vehicle.time_us + self.step_us

    def bind(self) -> None:
        """Create the listening socket (idempotent); port 0 picks a free one."""
        if self._listen is not None:
            return
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.config.host, self.config.tcp_port))
        s.listen(8)
        self._listen = s
        log.info("HIL server listening on %s:%d (%s)", self.config.host, self.port,
                 self.config.mode.value)
        if self.config.participants and self.config.mode is ClockMode.LOCKSTEP:
            from quadsil.bridge.simulator_link.lockstep_gate import LockstepGate

            self.gate = LockstepGate(self.port, self.step_us, self.config.host)
            log.info("lockstep participants join on udp %s:%d", self.config.host,
                     self.gate.port)
        self.listening.set()

    def stop(self) -> None:
        """Ask :meth:`run` to return soon (thread- and signal-safe)."""
        self._stop.set()

    @property
    def stopping(self) -> bool:
        """:meth:`stop` was called."""
        return self._stop.is_set()

    def close(self) -> None:
        """Close the sockets."""
        for s in (self._conn, self._listen, self.gate):
            if s is not None:
                with contextlib.suppress(OSError):
                    s.close()
        self._conn = None
        self._listen = None

    def run(self) -> ServerStop:
        """Serve until stopped or ``max_steps`` is reached; accepts autopilots one by one."""
        self.bind()
        try:
            while not self._stop.is_set():
                conn = self._accept()
                if conn is None:
                    continue
                result = None
                try:
                    result = self._serve(conn)
                except _LinkClosedError:
                    pass
                finally:
                    self._drop(conn, expected=result is not None)
                if result is not None:
                    return result
            return ServerStop.STOPPED
        finally:
            self.close()

    # ------------------------------------------------------------------ connection
    def _accept(self, timeout_s: float = 0.2) -> socket.socket | None:
        assert self._listen is not None
        r, _, _ = select.select([self._listen], [], [], timeout_s)
        if not r:
            return None
        try:
            conn, addr = self._listen.accept()
        except OSError as exc:
            self._warn.warn("accept", "HIL accept failed: %s", exc)
            return None
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.stats.connections += 1
        self.connected_at = time.perf_counter()
        log.info("autopilot connected from %s:%d", *addr[:2])
        self._conn = conn
        self._reset_link()
        return conn

    def _drop(self, conn: socket.socket, expected: bool = False) -> None:
        with contextlib.suppress(OSError):
            conn.close()
        self._conn = None
        if not expected and not self._stop.is_set():
            log.warning(
                "autopilot link closed at t=%.3f s; waiting for an autopilot to reconnect",
                self.vehicle.time_s,
            )

    def _reset_link(self) -> None:
        """Fresh per-connection state: parser, encoder, lockstep handshake."""
        c = self.config
        sysid = c.system_id if c.system_id is not None else c.instance + 1
        self.encoder = HilEncoder(self.vehicle, sysid, c.component_id)
        self._rx = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=c.component_id)
        self._rx.robust_parsing = True
        self.engaged = False  # lockstep handshake seen (first actuator answer)
        self._kernel_timeouts = False  # see _use_kernel_timeouts
        self.last_answer_usec = -1
        self._last_answer_wall = 0.0
        self._answers_this_link = 0
        self._next_heartbeat_us = 0
        #: HIL_STATE_QUATERNION goes every step until the peer turns it off (_on_command_long)
        self.truth_wanted = True

    def _use_kernel_timeouts(self, conn: socket.socket) -> None:
        """Lockstep: a blocking socket whose timeouts the kernel keeps (SO_SNDTIMEO
        SEND_TIMEOUT_S, SO_RCVTIMEO ANSWER_WAIT_S), so that a send or the wait for the answer
        is one system call. With CPython's own timeouts every send and receive is a poll()
        and the call, and each settimeout() between them an ioctl(): 6 calls per step."""
        try:
            set_kernel_timeouts(conn, ANSWER_WAIT_S, SEND_TIMEOUT_S)
        except OSError as exc:
            log.debug("kernel socket timeouts not available (%s)", exc)
            return
        self._kernel_timeouts = True

    def _send(self, conn: socket.socket, data: bytes) -> None:
        # A peer that stops reading for SEND_TIMEOUT_S (full socket buffers) counts as gone.
        if not self._kernel_timeouts:
            conn.settimeout(SEND_TIMEOUT_S)
        try:
            conn.sendall(data)
        except OSError as exc:  # includes TimeoutError, and EAGAIN after SO_SNDTIMEO
            raise _LinkClosedError() from exc

    def _receive(self, conn: socket.socket, timeout_s: float) -> bool:
        """Wait up to timeout_s for data, then handle every complete message in it.

        One blocking recv with a timeout is the cheapest way to wait for the answer in the
        lockstep hot path (with kernel timeouts: one system call for the usual wait of
        ANSWER_WAIT_S; shorter waits poll first). Returns False on timeout.
        """
        try:
            if self._kernel_timeouts:
                if timeout_s < ANSWER_WAIT_S and not select.select(
                    [conn], [], [], max(timeout_s, 0.0)
                )[0]:
                    return False
            else:
                conn.settimeout(timeout_s if timeout_s > 0.0 else 0.0)
            data = conn.recv(65536)
        except (TimeoutError, BlockingIOError, InterruptedError):
            return False
        except ValueError as exc:  # select on a closed socket
            raise _LinkClosedError() from exc
        except OSError as exc:
            raise _LinkClosedError() from exc
        if not data:
            raise _LinkClosedError()
        self._consume(data)
        return True

    def _consume(self, data: bytes) -> None:
        """Handle every complete message in ``data`` (bytes read from the autopilot)."""
        if not self._rx.buf_len():  # no partial frame pending in pymavlink's parser
            fast = decode_actuator_frame(data)  # the usual case: exactly one answer
            if fast is not None:
                self._on_actuators(*fast)
                return
        msgs = self._rx.parse_buffer(data)
        if msgs:
            for m in msgs:
                self._handle(m)

    def _handle(self, m) -> None:
        mid = m.get_msgId()
        if mid == MSG_HIL_ACTUATOR_CONTROLS:
            self._on_actuators(m.time_usec, m.controls, m.mode)
        elif mid == MSG_BAD_DATA:
            self.stats.bad_frames += 1
            self._warn.warn("bad", "HIL link: ignoring bad data (%s)", m.reason)
        elif mid == MSG_UNKNOWN:
            self.stats.unknown_messages += 1
            self._warn.warn("unknown", "HIL link: ignoring unknown message %s", m.get_type())
        elif mid == MSG_HEARTBEAT:
            pass
        elif mid == MSG_COMMAND_LONG:
            self._on_command_long(m)
        else:
            self.stats.other_messages += 1

    def _on_command_long(self, m) -> None:
        """SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION: a negative interval (MAVLink: off)
        stops the truth on this link (the embedded autopilot with its EKF reads none), any
        other interval starts it again, every step (PX4 asks for 5000 us at connect); other
        commands are ignored."""
        if (m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
                and m.param1 == MSG_HIL_STATE_QUATERNION and math.isfinite(m.param2)):
            wanted = m.param2 >= 0
            if wanted != self.truth_wanted:
                log.info("HIL link: HIL_STATE_QUATERNION %s (asked by the autopilot)",
                         "on" if wanted else "off")
            self.truth_wanted = wanted
        else:
            log.debug("HIL link: COMMAND_LONG %d ignored", m.command)

    def _on_actuators(self, t: int, controls, mode: int) -> None:
        n = len(self.commands)
        vals = controls[:n]
        self.stats.answers += 1
        self._answers_this_link += 1
        if not math.isfinite(sum(vals)):  # NaN or inf anywhere (finite floats cannot overflow)
            self.stats.nan_commands += 1
            self._warn.warn(
                "nan", "HIL_ACTUATOR_CONTROLS with non-finite controls %s ignored", list(vals)
            )
        else:
            clamped = False
            cmds = self.commands
            for i, v in enumerate(vals):
                if v < 0.0:
                    v, clamped = 0.0, True
                elif v > 1.0:
                    v, clamped = 1.0, True
                cmds[i] = v
            if clamped:
                self.stats.clamped_commands += 1
            self.armed = bool(mode & MAV_MODE_FLAG_SAFETY_ARMED)
        if t > self.last_answer_usec:
            self.last_answer_usec = t
        self._last_answer_wall = time.monotonic()
        if not self.engaged:
            self.engaged = True
            log.info("first actuator answer (t=%d us): lockstep engaged", t)

    # ------------------------------------------------------------------ stepping
    def _serve(self, conn: socket.socket) -> ServerStop | None:
        c = self.config
        if c.mode is ClockMode.REALTIME:
            return self._serve_realtime(conn)
        period = self.step_s / c.speed if c.speed > 0 else 0.0
        wall_next = time.monotonic()
        vehicle = self.vehicle
        hb_period_us = int(round(c.heartbeat_period_s * 1e6))
        stop = self._stop
        max_steps = c.max_steps
        first_step = True
        pace = WallPace(c.lockstep_pace, self._stop.wait) if c.lockstep_pace > 0 else None
        self._use_kernel_timeouts(conn)
        gate = self.gate
        while not stop.is_set():
            t_us = vehicle.time_us + self.step_us
            frame = vehicle.frame
            if gate is not None and self.engaged:
                gate.hold(t_us, stop.is_set)  # the participants' answers are in
            quiet = t_us <= c.quiet_boot_usec
            sent = not quiet or t_us % QUIET_BOOT_STEP_US == 0
            if sent:
                self._send_step(conn, t_us, frame, hb_period_us)
            if self.on_step is not None:
                self.on_step(t_us, frame, self.commands, self.armed)
            if quiet or (not self.engaged and c.boot_pacing):
                if self.armed and first_step and not self.engaged:
                    self._rejoin_wait(conn, c.rejoin_wait_s)
                    wall_next = time.monotonic()
                wall_next += period
                self._boot_wait(conn, wall_next, quiet)
                if not self.engaged and self.armed:
                    self.stats.held_boot_steps += 1
            first_step = False
            if self.engaged and sent and not self._wait_answer(conn, t_us):
                return None
            if pace is not None and self.engaged:
                pace.hold(t_us)
            vehicle.step(self.step_s, self.commands, self.armed)
            self.stats.steps += 1
            self._after_step()
            if max_steps is not None and self.stats.steps >= max_steps:
                return ServerStop.MAX_STEPS
            if (c.hold_on_crash and self._crash_reported
                    and vehicle.crash_reason is not CrashReason.DIVERGED):  # that one stops
                log.warning("holding the clock at the crash (t=%.3f s) until stopped",
                            vehicle.time_s)  # fmt: skip
                while not stop.wait(0.2):  # bounded waits: a signal's stop() is seen
                    pass
                return ServerStop.STOPPED
        return None

    def _send_step(self, conn: socket.socket, t_us: int, frame, hb_period_us: int,
                   send: Callable[[socket.socket, bytes], None] | None = None) -> None:
        """One write per step (one wake-up of the autopilot): sensors first, then GPS, truth
        and the heartbeat; ``send``: default :meth:`_send`."""
        enc = self.encoder
        vehicle = self.vehicle
        if t_us <= self.config.quiet_boot_usec:
            frame = _NO_SENSORS
        enc.sensor(t_us, frame)
        if frame.gps is not None:
            enc.gps(self.utc_start_usec + vehicle.time_us, frame)
        if self.config.groundtruth and self.truth_wanted:
            enc.groundtruth(t_us)
        if vehicle.time_us >= self._next_heartbeat_us:
            enc.heartbeat()
            self._next_heartbeat_us = vehicle.time_us + hb_period_us
        (send or self._send)(conn, enc.take())

    def _after_step(self) -> None:
        vehicle = self.vehicle
        if vehicle.ground.crash_reason is not CrashReason.NONE and not self._crash_reported:
            self._crash_reported = True
            self.stats.crashes += 1
            log.warning("vehicle crashed (%s) at t=%.3f s",
                        vehicle.ground.crash_reason.value, vehicle.time_s)

    def _boot_wait(self, conn: socket.socket, wall_deadline: float, quiet: bool = False) -> None:
        """Before the first answer: wait until the wall deadline or the first answer (in the
        quiet boot until the deadline, answered or not)."""
        while (quiet or not self.engaged) and not self._stop.is_set():
            timeout = wall_deadline - time.monotonic()
            got = self._receive(conn, max(0.0, min(timeout, 0.1)))
            if not got and timeout <= 0:
                return

    def _rejoin_wait(self, conn: socket.socket, wait_s: float) -> None:
        """A new autopilot while armed: give it ``wait_s`` to answer before boot pacing."""
        deadline = time.monotonic() + wait_s
        while not self.engaged and not self._stop.is_set():
            timeout = deadline - time.monotonic()
            if timeout <= 0:
                log.warning(
                    "the new autopilot did not answer within %.1f s while the vehicle is armed: "
                    "boot pacing on the held command %s", wait_s,
                    [round(v, 3) for v in self.commands],
                )
                return
            self._receive(conn, min(timeout, 0.1))

    def _wait_answer(self, conn: socket.socket, t_us: int) -> bool:
        """Lockstep: block until an answer with time_usec >= t_us. False when stopped."""
        if self.last_answer_usec >= t_us:
            return True
        next_report = None
        stalled = False
        while True:
            got = self._receive(conn, ANSWER_WAIT_S)
            if self.last_answer_usec >= t_us:
                break
            if self._stop.is_set():
                return False
            now = time.monotonic()
            if next_report is None:  # the wait began one receive timeout ago (or just now)
                next_report = now - (0.0 if got else ANSWER_WAIT_S) + self.config.stall_timeout_s
            if now >= next_report:
                if not stalled:
                    self.stats.stalls += 1
                    stalled = True
                self._warn.warn(
                    "stall",
                    "lockstep stall: no actuator answer for t=%d us after %.1f s "
                    "(last answer t=%d us); simulated time is held",
                    t_us, self.config.stall_timeout_s, self.last_answer_usec,
                )
                next_report = now + self.config.stall_timeout_s
        if stalled:
            log.warning("lockstep resumed at t=%d us", t_us)
        return True

    # ------------------------------------------------------------------ real time
    def _serve_realtime(self, conn: socket.socket) -> ServerStop | None:
        """REALTIME: one step per period of :class:`RealtimeClock`, one wake-up each.

        At a step's release the loop sends the sensors (:meth:`rt_release`); at its deadline
        it takes every answer waiting in the socket (non-blocking; the kernel's receive
        timestamp, SO_TIMESTAMPNS, says when each arrived) and integrates the step with the
        latest command (:meth:`rt_due`). Deadlines are accounted in :attr:`deadlines`
        (:mod:`quadsil.bridge.deadlines`): a step whose answer is not in by its deadline is
        counted missed, and so are the periods a re-anchored clock skipped (:meth:`rt_skip`).
        :class:`~quadsil.bridge.simulator_link.realtime_host.RealtimeHost` drives several
        servers on one clock through :meth:`rt_connect` and :meth:`rt_step`.
        """
        self.rt_attach(conn)
        clock = RealtimeClock(self.step_s / self.config.speed)
        stop = self._stop
        while not stop.is_set():
            self.rt_release(conn, clock.release)
            self.rt_report(clock.release)
            now, behind = clock.wait()
            if behind is not None:
                self.rt_skip(*behind)
            if self.rt_due(conn, now, clock.deadline):
                return ServerStop.MAX_STEPS
            clock.advance()
        return None

    def rt_connect(self, release: float, report_offset_s: float = 0.0) -> socket.socket | None:
        """Realtime, for a host of several servers: accept a waiting autopilot (no wait),
        attach it and send its first sensors at ``release``; None when there is none. Its
        deadline reports come ``report_offset_s`` later than a lone server's (a host spreads
        its servers' reports over the interval, so that no step waits for several)."""
        conn = self._accept(0.0)
        if conn is None:
            return None
        self.rt_attach(conn)
        self._next_report += report_offset_s
        try:
            self.rt_release(conn, release)
        except _LinkClosedError:
            self._drop(conn)
            return None
        return conn

    def rt_step(self, conn: socket.socket, now: float, deadline: float) -> bool:
        """Realtime, for a host: the step due at ``deadline`` (:meth:`rt_due`), then the
        release of the next (:meth:`rt_release`) without its step hook, which the host runs
        once every vehicle's sensors are out (:meth:`rt_after_release`). False when the link
        closed (it is dropped)."""
        try:
            self.rt_due(conn, now, deadline)
            self.rt_release(conn, deadline, hook=False)
        except _LinkClosedError:
            self._drop(conn)
            return False
        return True

    def rt_after_release(self, now: float) -> None:
        """Realtime, for a host, after every vehicle's release: this one's step hook (logs,
        telemetry), then its deadline report when due (:meth:`rt_report`)."""
        if self.on_step is not None:
            self.on_step(self.time_usec, self.vehicle.frame, self.commands, self.armed)
        self.rt_report(now)

    def rt_attach(self, conn: socket.socket) -> None:
        """Realtime: a new connection (non-blocking, receive timestamps, fresh accounting)."""
        self.deadlines.reset_link()
        conn.setblocking(False)
        self._stamped = _enable_rx_timestamps(conn)
        self._hb_period_us = int(round(self.config.heartbeat_period_s * 1e6))
        self._next_report = time.monotonic() + self.config.report_interval_s

    def rt_release(self, conn: socket.socket, release: float, hook: bool = True) -> None:
        """Realtime, at the release of a step: send its sensors (and run the step hook,
        unless ``hook`` is False)."""
        vehicle = self.vehicle
        t_us = vehicle.time_us + self.step_us
        frame = vehicle.frame
        self._send_step(conn, t_us, frame, self._hb_period_us, self._send_nowait)
        if self.engaged:
            self.deadlines.sent(t_us, release)
        if hook and self.on_step is not None:
            self.on_step(t_us, frame, self.commands, self.armed)

    def rt_due(self, conn: socket.socket, now: float, deadline: float) -> bool:
        """Realtime, at the deadline (woken at ``now``): take the answers, integrate the step
        with the latest command. True when ``max_steps`` is reached."""
        self._take_answers(conn, self._stamped)
        self.deadlines.woke(now - deadline)
        self._check_actuator_age()
        self.vehicle.step(self.step_s, self.commands, self.armed)
        self.stats.steps += 1
        self._after_step()
        return self.config.max_steps is not None and self.stats.steps >= self.config.max_steps

    def rt_report(self, now: float) -> None:
        """Realtime, after a step's sensors went out: the deadline report hook, every
        ``report_interval_s`` on a fixed schedule (it then costs the autopilot's answer
        nothing; a host's servers keep the phases :meth:`rt_connect` gave them)."""
        if self.on_deadline_report is not None and now >= self._next_report:
            self._next_report += self.config.report_interval_s
            if self._next_report <= now:
                self._next_report = now + self.config.report_interval_s
            self.on_deadline_report(self.deadlines.to_json())

    def rt_skip(self, late_s: float, skipped: int) -> None:
        """Realtime, ``late_s`` behind: ``skipped`` periods are counted missed."""
        self.deadlines.skipped(skipped)
        self._warn.warn("rt_late", "real-time loop %.2f s behind: %d periods skipped (counted "
                        "missed), clock re-anchored", late_s, skipped)

    def _take_answers(self, conn: socket.socket, stamped: bool) -> None:
        """Read (without waiting) and handle everything the autopilot sent; account answers.
        One read takes all the socket holds (TCP hands over its whole queue, up to the
        buffer; a full buffer is read on), so a step costs one system call and no
        exception; what arrives after it is read at the next deadline, with its own kernel
        receive time."""
        while True:
            try:
                data, anc, _flags, _addr = conn.recvmsg(_RT_READ_BYTES, _CMSG_SPACE_TIMESPEC)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                raise _LinkClosedError() from exc
            if not data:
                raise _LinkClosedError()
            arrival = time.monotonic()
            if stamped and anc:
                sec, nsec = _TIMESPEC.unpack_from(anc[0][2])
                # CLOCK_REALTIME of the kernel's receive -> monotonic, via the current offset
                arrival = min(arrival, sec + nsec * 1e-9 - (time.time() - arrival))
            before = self.last_answer_usec
            self._consume(data)
            if self.last_answer_usec > before and self.engaged:
                self.deadlines.answered(self.last_answer_usec, arrival)
            if len(data) < _RT_READ_BYTES:
                return

    def _send_nowait(self, conn: socket.socket, data: bytes) -> None:
        """Realtime send on the non-blocking socket; a full buffer falls back to :meth:`_send`."""
        try:
            n = conn.send(data)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            raise _LinkClosedError() from exc
        if n < len(data):
            try:
                self._send(conn, data[n:])
            finally:
                conn.setblocking(False)

    def _check_actuator_age(self) -> None:
        if self._answers_this_link:
            age = time.monotonic() - self._last_answer_wall
            if age > self.config.actuator_timeout_s:
                self.stats.actuator_timeouts += 1
                self._warn.warn(
                    "rt_timeout",
                    "no actuator answer for %.2f s: holding the last command %s (armed=%s)",
                    age, [round(v, 3) for v in self.commands], self.armed,
                )


def _enable_rx_timestamps(conn: socket.socket) -> bool:
    """Kernel receive timestamps on the connection (Linux SO_TIMESTAMPNS); False if refused."""
    try:
        conn.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True
