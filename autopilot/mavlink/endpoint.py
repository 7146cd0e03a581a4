"""The MAVLink endpoint of the embedded autopilot: how it looks like PX4 on its UDP links.

:class:`MavlinkEndpoint` runs the GCS link (local UDP 18570+i -> 127.0.0.1:14550, PX4 mode
"normal" with the SITL rate overrides) and the API link (local 14580+i -> 14540+i, mode
"onboard"), see :mod:`quadsil.autopilot.mavlink.udp_link` for the addressing rules and several
clients per link. The flight core calls :meth:`MavlinkEndpoint.poll` once per step with its
own clock (simulated time in lockstep), so every stream rate and protocol timeout here is in
autopilot time and a run at 20x behaves like one at 1x.

What it implements, with the PX4 source each part follows (px4-mavlink.md part B/C):

* HEARTBEAT at 1 Hz per link (``streams/HEARTBEAT.hpp``), the default telemetry streams with
  PX4's per-mode rates (``mavlink_main.cpp``), SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
  AUTOPILOT_VERSION (REQUEST_MESSAGE 148 and the legacy command 520); GPS_GLOBAL_ORIGIN
  (``streams/GPS_GLOBAL_ORIGIN.hpp``) checked at 1 Hz on both links and sent only when the EKF
  origin is new or has moved (``streams.ON_CHANGE``), and at once on request (MAVSDK's
  ``telemetry.get_gps_global_origin``);
* COMMAND_LONG / COMMAND_INT with PX4's target checks, NaN = "not given", and COMMAND_ACKs
  (``mavlink_receiver.cpp``; commander results come from the flight core);
* SET_MODE and DO_SET_MODE decoded to PX4 custom modes (``Commander.cpp``, B3);
* the parameter protocol (``mavlink_parameters.cpp``, B5) over a :class:`ParamStore`;
* the mission protocol (:mod:`.mission_protocol`, B6), MISSION_CURRENT and
  MISSION_ITEM_REACHED;
* SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED decoded and validated (C2, C4);
* TIMESYNC answers, SYSTEM_TIME, STATUSTEXT from the core (<= 20 Hz, chunked);
* MAVLink FTP answered at once with ACK/NAK (no files), so that clients which see PX4's FTP
  capability fall back instead of timing out.

Offboard lockstep (``offboard_lockstep=True``, ``quadsil autopilot --offboard-lockstep``; off
by default, as PX4 has nothing like it): makes an offboard client on the API link part of the
vehicle <-> autopilot lockstep, so that a flight faster than real time is bit-for-bit
repeatable. After the API link has sent ODOMETRY stamped T, the next poll waits (on the wall
clock, at most ``lockstep_wait_s``) for an offboard setpoint (SET_ATTITUDE_TARGET or
SET_POSITION_TARGET_LOCAL_NED) whose time_boot_ms >= T/1000, i.e. the answer to that sample,
before the autopilot steps on. It waits only while the vehicle is disarmed or in OFFBOARD, and
only while offboard setpoints have been arriving on
the API link within the last ``LOCKSTEP_ACTIVE_USEC`` of autopilot time, so it costs nothing
before a client streams or after it stops. If the answer does not come in time the wait is
dropped (logged once per lapse) until setpoints arrive again; the autopilot then steps on
without the client, and a client that died or went quiet still trips the offboard-loss
failsafe (COM_OF_LOSS_T) in autopilot time after at most one bounded wall-clock wait. Each
answer takes effect at the step after its sample whatever the timing: a poll whose clock
has not moved since the ODOMETRY went out (a slow simulator) leaves the API link unread
until the next step (bounded by the same wait), and a setpoint older than the awaited
sample (a late answer) is not applied. The GCS link is then served every second step
(``GCS_LOCKSTEP_PERIOD_USEC``), as without the lockstep. It
is meant for lockstep only (``quadsil fly --speed max|N``): with a free-running clock a
wait would stall the vehicle's real time.

Deliberate differences from PX4, each for robustness or for several clients: a client that
talks first does not stop the output to the default remote port (see ``udp_link``);
parameter values outside the ranges given in :mod:`.params` are refused (PX4 accepts them);
offboard setpoints are also range-checked (NaN/inf, |rate| <= 35 rad/s, thrust 0..1, unit
quaternion); when the autopilot clock goes back (a restarted simulator) the stream schedules
restart instead of waiting for the old time. Not implemented: message forwarding between
links (PX4 ``-f``), SETUP_SIGNING, PROTOCOL_VERSION (not in pymavlink's bundled dialect;
REQUEST_PROTOCOL_VERSION is answered UNSUPPORTED), RC_CHANNELS/VIBRATION/ESC streams.

Why not MAVSDK's server plugins (issue 4 asks to weigh them): they would put a second
MAVLink stack (C++ with its own threads and wall-clock timers) between the core and the
sockets, so streams and protocol timeouts would run on wall-clock time and break lockstep
faster than real time; and they answer as a generic MAVSDK component, not with PX4's
addressing, rates and quirks. pymavlink provides the message layouts, parsing, CRC and
signing (unsigned telemetry frames are assembled in ``udp_link.frame_v2``, byte-identical and
about three times cheaper than pymavlink's ``pack``; the frequent streams are packed straight
from the snapshot, ``StreamBuilder.packer``; each poll's frames leave as one datagram per link,
``UdpLink.begin_batch``; the offboard setpoints are decoded by ``udp_link.decode_v2``); the
small state machines here follow PX4's.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import math
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.core_api import (
    AutopilotCore,
    Snapshot,
)
from quadsil.autopilot.flight.params import (
    HASH_CHECK_NAME,
    ParamStore,
    ParamType,
    decode_wire,
    encode_wire,
)
from quadsil.autopilot.mavlink.mission_protocol import MissionProtocol
from quadsil.autopilot.mavlink.streams import (
    DEFAULT_RATES_HZ,
    MSG_ID,
    ON_CHANGE,
    LinkMode,
    StreamBuilder,
)
from quadsil.autopilot.mavlink.udp_link import (
    Address,
    UdpLink,
)
from quadsil.bridge.frames import body_ned_to_local_ned
from quadsil.bridge.mavlink.px4_enums import (
    MavResult,
    Px4Mode,
)
from quadsil.bridge.mavlink.signing import (
    RejectionAnnouncer,
    px4_allow_unsigned,
)

log = logging.getLogger(__name__)
M = mavlink2

GCS_LOCAL_PORT = 18570
GCS_REMOTE_PORT = 14550
API_LOCAL_PORT = 14580
API_REMOTE_PORT = 14540

COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1
ARM_FORCE_MAGIC = 21196
PARAMS_PER_POLL = 5  # PX4 sends 5 parameters per receive-loop tick on UDP
STATUSTEXT_INTERVAL_USEC = 50_000  # <= 20 Hz (mavlink_main.cpp)
STATUSTEXT_QUEUE = 64
REJECT_REPEAT_USEC = 10_000_000  # the same offboard rejection reason at most every 10 s
REACHED_REPEATS = 10  # MISSION_ITEM_REACHED repeated up to 10 more times, slowly
REACHED_REPEAT_USEC = 1_000_000
HEARTBEAT_INTERVAL_USEC = 1_000_000
MISSION_CHECK_USEC = 50_000  # how often the mission sequence is checked for changes
CLOCK_JUMP_BACK_USEC = 1_000_000  # a larger step back in autopilot time restarts the schedules
INT32_MAX = 2**31 - 1
NAN_AS_INT = 0x7FF80000
MAX_RATE_RAD_S = 35.0  # 2000 deg/s, the IMU range
MAX_POS_M = 1.0e6
MAX_VEL_M_S = 100.0
MAX_ACC_M_S2 = 100.0
#: Offboard lockstep: the wait for the answer to the last ODOMETRY is only made while offboard
#: setpoints have arrived on the API link within this much autopilot time.
LOCKSTEP_ACTIVE_USEC = 100_000
#: Offboard lockstep: the longest wall-clock wait for one answer (seconds).
LOCKSTEP_WAIT_S = 1.0
#: Offboard lockstep: the GCS link is served at most this often (autopilot time), as the
#: process polls an endpoint without the lockstep (autopilot/process.py).
GCS_LOCKSTEP_PERIOD_USEC = 7500
_ODOMETRY_ID = M.MAVLINK_MSG_ID_ODOMETRY
_OFFBOARD_SETPOINTS = ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED")
_UNBUILT = object()  # a stream payload not packed (yet, or the packer failed)

# MAVLink FTP opcodes and errors (mavlink-devguide en/services/ftp.md)
_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS = 1, 2
_FTP_FILE_OPCODES = {3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15}  # list, open, read, ..., crc
_FTP_ACK, _FTP_NAK = 128, 129
_FTP_ERR_UNKNOWN_COMMAND, _FTP_ERR_FILE_NOT_FOUND = 7, 10

#: COMMAND_INT frames whose z is relative to home (GLOBAL_RELATIVE_ALT and its _INT twin).
#: common.xml: COMMAND_INT.z is "relative or absolute, depending on frame"; the core's
#: command methods take AMSL. (Whether PX4 itself converts here was not confirmed; MAVSDK
#: and QGC send AMSL in MAV_FRAME_GLOBAL(_INT), which is unaffected.)
_RELATIVE_ALT_FRAMES = (3, 6)

_PX4_MAIN_MODES = {1, 2, 3, 4, 5, 6, 7}
_PX4_AUTO_SUBS = {2, 3, 4, 5, 6, 8, 9}


def instance_ports(instance: int) -> dict[str, tuple[int, int]]:
    """(local, remote) UDP ports of the GCS and API links of vehicle ``instance`` (RCMAV)."""
    api_remote = API_REMOTE_PORT + instance if instance <= 9 else API_REMOTE_PORT + 9
    return {
        "gcs": (GCS_LOCAL_PORT + instance, GCS_REMOTE_PORT),
        "api": (API_LOCAL_PORT + instance, api_remote),
    }


def decode_px4_mode(base_mode: int, main_mode: int, sub_mode: int) -> int | None:
    """DO_SET_MODE (base_mode, custom main, custom sub) -> PX4 custom_mode, None if unsupported.

    Commander.cpp: with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED the main/sub pair is used (AUTO with
    sub 0 means MISSION); without it AUTO -> MISSION, MANUAL_INPUT+GUIDED -> POSCTL,
    MANUAL_INPUT+STABILIZE -> STABILIZED, otherwise MANUAL.
    """
    if base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        if main_mode not in _PX4_MAIN_MODES:
            return None
        if main_mode == 4:
            sub = 4 if sub_mode == 0 else sub_mode
            if sub not in _PX4_AUTO_SUBS:
                return None
            return (4 << 16) | (sub << 24)
        return main_mode << 16
    if base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED:
        return int(Px4Mode.AUTO_MISSION)
    if base_mode & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
        if base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED:
            return int(Px4Mode.POSCTL)
        if base_mode & M.MAV_MODE_FLAG_STABILIZE_ENABLED:
            return int(Px4Mode.STABILIZED)
    return int(Px4Mode.MANUAL)


def _given(v: float) -> bool:
    return math.isfinite(v)


def _content(msg: Any) -> tuple:
    """A message's field values (what an ON_CHANGE stream compares)."""
    return tuple(getattr(msg, name) for name in msg.fieldnames)


@dataclass
class _Link:
    """One UDP link plus its PX4 link state (stream intervals, parameter list queue)."""

    link: UdpLink
    mode: LinkMode
    intervals_usec: dict[int, int] = field(default_factory=dict)  # -1 disabled
    next_due: dict[int, int] = field(default_factory=dict)
    param_queue: deque[int] = field(default_factory=deque)  # -1 = _HASH_CHECK
    next_heartbeat_usec: int = 0
    #: (due, msg_id) of every enabled stream; an entry whose due differs from
    #: next_due[msg_id] is stale (the interval changed) and is dropped when popped
    schedule: list[tuple[int, int]] = field(default_factory=list)
    #: the content last sent of each ON_CHANGE stream on this link
    on_change_sent: dict[int, tuple] = field(default_factory=dict)

    def send(self, msg: Any) -> None:
        self.link.send(msg)

    def default_interval_usec(self, msg_id: int) -> int:
        hz = DEFAULT_RATES_HZ[self.mode].get(msg_id, 0.0)
        return int(round(1e6 / hz)) if hz > 0 else -1

    def reset_streams(self, now_usec: int) -> None:
        self.intervals_usec = {
            m: self.default_interval_usec(m) for m in DEFAULT_RATES_HZ[self.mode]
        }
        # spread first sends over one interval so that streams do not all fire in one step
        self.next_due = {
            m: now_usec + (i * 997) % max(iv, 1)
            for i, (m, iv) in enumerate(self.intervals_usec.items())
            if iv > 0
        }
        self.schedule = [(due, m) for m, due in self.next_due.items()]
        heapq.heapify(self.schedule)
        self.on_change_sent.clear()  # a (re)started link gets them once more

    def reschedule(self, msg_id: int, due: int) -> None:
        self.next_due[msg_id] = due
        heapq.heappush(self.schedule, (due, msg_id))


class MavlinkEndpoint:
    """PX4-compatible GCS and API MAVLink links for one autopilot instance."""

    def __init__(
        self,
        core: AutopilotCore,
        params: ParamStore,
        instance: int,
        bind_host: str = "127.0.0.1",
        signing_key: bytes | None = None,
        offboard_lockstep: bool = False,
        lockstep_wait_s: float = LOCKSTEP_WAIT_S,
    ) -> None:
        """``offboard_lockstep``: wait (at most ``lockstep_wait_s`` wall seconds per sample)
        for the offboard client's answer to each ODOMETRY on the API link (module doc)."""
        self.core = core
        self.params = params
        self.instance = instance
        self.system_id = int(core.system_id)
        ports = instance_ports(instance)
        self.links: list[_Link] = []
        try:
            for name, mode in (("gcs", LinkMode.NORMAL), ("api", LinkMode.ONBOARD)):
                local, remote = ports[name]
                udp = UdpLink(name, local, remote, self.system_id, COMPONENT_ID, host=bind_host)
                self.links.append(_Link(udp, mode))
        except OSError:
            self.close()
            raise
        self.gcs, self.api = self.links
        # MAVLink 2 signing (issue 8): both links sign and require signed input (PX4's
        # MAV_SIGN_CFG=2, see quadsil.bridge.mavlink.signing); link ids 0 (GCS) and 1 (API)
        self.signing = False
        self._sign_announcer = RejectionAnnouncer()
        if signing_key is not None:
            self.setup_signing(signing_key)
        self.streams = StreamBuilder(
            uid_base=0x5153494C00000000 + self.system_id,  # "QSIL" + sysid: differs per instance
            unix_epoch_start_usec=int(time.time() * 1e6),
        )
        self.missions = MissionProtocol(core, self.statustext, self.system_id, COMPONENT_ID)
        self.missions.on_current_changed = self._on_mission_current_changed
        self.missions.on_mission_stored = self._mission_restarted
        self._started = False
        self._now_usec = 0
        self._snap: Snapshot | None = None
        #: the core's ``odometry_view()`` of this poll, when it has one (FlightCore does)
        self._odo_view: Any = None
        self._odo_view_fn = getattr(core, "odometry_view", None)
        self._built: dict[int, Any] = {}
        self._payloads: dict[int, Any] = {}
        self._statustexts: deque[tuple[int, str]] = deque()
        self._statustext_dropped = 0
        self._statustext_id = 0
        self._next_statustext_usec = 0
        self._reject_last: dict[str, int] = {}
        self._last_mission_seq: int | None = None
        self._last_reached: int | None = None
        self._finished_count: int | None = None  # mission_count when its last item was reached
        self._next_mission_check_usec = 0
        self._reached_repeats = 0
        self._next_reached_usec = 0
        self.handler_errors = 0
        self.offboard_lockstep = bool(offboard_lockstep)
        self.lockstep_wait_s = float(lockstep_wait_s)
        #: time_boot_ms of the last ODOMETRY sent on the API link, awaiting its answer
        self._await_ms: int | None = None
        self._await_sent_usec = 0  # autopilot time when that ODOMETRY was sent
        self._stall_deadline: float | None = None  # wall deadline of a stalled-clock hold
        self._gcs_polled_usec: int | None = None  # offboard lockstep: last GCS link poll
        self._last_setpoint_usec: int | None = None  # last offboard setpoint on the API link
        self.lockstep_waits = 0  # polls that had to wait for the answer
        self.lockstep_timeouts = 0  # waits given up after lockstep_wait_s
        self.lockstep_late = 0  # setpoints older than the awaited sample, not applied
        self._handlers = {
            "HEARTBEAT": self._on_ignore,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "TIMESYNC": self._on_timesync,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }

    # ================================================================== main loop
    def poll(self, now_usec: int) -> None:
        """Receive, answer and stream; never blocks, never raises for bad input.

        What a poll sends on a link goes out at its end, as few datagrams as the frames fit
        in (``UdpLink.begin_batch``; PX4 sends one turn of its loop the same way): the
        API link first, whose ODOMETRY the offboard client is waiting for.
        """
        for ls in self.links:
            ls.link.begin_batch()
        try:
            self._poll(int(now_usec))
        finally:
            for ls in reversed(self.links):
                ls.link.flush()

    def _poll(self, now_usec: int) -> None:
        if not self._started or now_usec < self._now_usec - CLOCK_JUMP_BACK_USEC:
            if self._started:  # e.g. the simulator restarted: reschedule on the new clock
                log.warning("autopilot clock went back %.1f s: streams rescheduled",
                            (self._now_usec - now_usec) * 1e-6)  # fmt: skip
            self._started = True
            for ls in self.links:
                ls.reset_streams(now_usec)
                ls.next_heartbeat_usec = now_usec
            self._next_statustext_usec = now_usec
            self._next_mission_check_usec = now_usec
            self._next_reached_usec = now_usec
            self._reject_last.clear()
            self.missions.clock_reset(now_usec)
        self._now_usec = now_usec
        self._snap = None
        self._odo_view = None
        self._built: dict[int, Any] = {}  # stream messages built this poll, shared by links
        self._payloads: dict[int, Any] = {}  # stream payloads packed this poll, likewise
        links = self.links
        if self.offboard_lockstep:
            # Polled on every 250 Hz step for the API link's ODOMETRY; the GCS link keeps the
            # 125 Hz of an endpoint without the lockstep (its fastest stream is 50 Hz).
            last = self._gcs_polled_usec
            if last is not None and 0 <= now_usec - last < GCS_LOCKSTEP_PERIOD_USEC:
                links = [self.api]
            else:
                self._gcs_polled_usec = now_usec
        for ls in links:
            if ls is self.api and self.offboard_lockstep:
                self._receive_lockstep(ls, now_usec)
                continue
            for msg, addr in ls.link.poll(now_usec):
                self._dispatch(ls, addr, msg)
        if self.signing:
            self._announce_signature_rejections(now_usec)
        try:
            for sev, text in self.core.pop_statustext():
                self.statustext(sev, text)
        except Exception:
            log.exception("core.pop_statustext failed")
        self._mission_progress(now_usec)
        self.missions.poll(now_usec)
        self._flush_statustext(now_usec)
        for ls in links:
            self._send_params(ls)
            self._stream(ls, now_usec)

    def _receive_lockstep(self, ls: _Link, now_usec: int) -> None:
        """The API link's receive with the offboard lockstep (module doc): dispatch what has
        come and, while a client streams setpoints, wait (bounded) for the answer to the last
        ODOMETRY sent.

        Two rules keep the step at which an answer takes effect independent of timing:

        * a poll whose clock has not moved since that ODOMETRY went out (the simulator is
          slow: the process loop polls the endpoint while no sensor data comes) leaves the
          API link unread, so the answer and the commands sent with it are dispatched by the
          poll of the next step, as when the simulator is quick; for at most
          ``lockstep_wait_s`` of wall time, then the link is served again (a lapse, logged);
        * a setpoint older than the sample awaited (time_boot_ms before it: the answer to an
          earlier sample, come after its wait was given up) is not applied, so that a late
          answer never steers a later step than the one it was computed for; it still counts
          as a streaming client.
        """
        await_ms = self._await_ms
        last = self._last_setpoint_usec
        active = last is not None and now_usec - last <= LOCKSTEP_ACTIVE_USEC
        if await_ms is not None and active and now_usec <= self._await_sent_usec:
            now = time.monotonic()
            if self._stall_deadline is None:
                self._stall_deadline = now + self.lockstep_wait_s
            if now < self._stall_deadline:
                return  # the clock stands still: the answer belongs to the next step
            self._lapse(await_ms)
        self._stall_deadline = None
        answered = await_ms is None
        deadline: float | None = None
        while True:
            for msg, addr in ls.link.poll(now_usec):
                # only a setpoint for this autopilot answers (one for another system on
                # the link, a flood's, must not step the lockstep on without the client)
                if msg.get_type() in _OFFBOARD_SETPOINTS and self._offboard_target_ok(msg):
                    self._last_setpoint_usec = now_usec
                    if await_ms is not None:
                        late = (int(msg.time_boot_ms) - await_ms) % 2**32 >= 2**31
                        if late:  # time_boot_ms < await_ms (modulo the uint32 wrap)
                            self.lockstep_late += 1
                            continue
                        answered = True
                self._dispatch(ls, addr, msg)
            last = self._last_setpoint_usec
            if answered or last is None or now_usec - last > LOCKSTEP_ACTIVE_USEC:
                break
            now = time.monotonic()
            if deadline is None:
                deadline = now + self.lockstep_wait_s
                self.lockstep_waits += 1
            elif now >= deadline:
                self._lapse(await_ms)
                break
            if not ls.link.wait_readable(min(deadline - now, 0.05)):
                break  # the socket is closed
        self._await_ms = None

    def _lapse(self, await_ms: int) -> None:
        """Offboard lockstep: the answer to the sample at ``await_ms`` did not come within
        ``lockstep_wait_s``; step on without the client until it streams again."""
        self.lockstep_timeouts += 1
        n = self.lockstep_timeouts
        if n <= 5 or n % 100 == 0:
            log.warning("offboard lockstep: no answer to the sample at %d ms within %.1f s;"
                        " stepping on without the client until it streams again (%d"
                        " time(s))", await_ms, self.lockstep_wait_s, n)  # fmt: skip
        self._last_setpoint_usec = None  # not waited for until setpoints come again
        self._stall_deadline = None

    def setup_signing(self, key: bytes) -> None:
        """Sign both links with ``key`` (32 bytes) and require signed input from then on."""
        for link_id, ls in enumerate(self.links):
            ls.link.setup_signing(key, px4_allow_unsigned, link_id)
        self.signing = True

    def _announce_signature_rejections(self, now_usec: int) -> None:
        """One STATUSTEXT at a link's first signature rejection, then a periodic count."""
        for ls in self.links:
            text = self._sign_announcer.update(
                ls.link.name, ls.link.stats.rx_signature_rejected, now_usec
            )
            if text is not None:
                log.warning("%s", text)
                self.statustext(M.MAV_SEVERITY_WARNING, text)

    def close(self) -> None:
        """Close both sockets (idempotent)."""
        for ls in self.links:
            ls.link.close()

    def snapshot(self) -> Snapshot:
        """The core's snapshot, fetched at most once per poll."""
        if self._snap is None:
            self._snap = self.core.snapshot()
        return self._snap

    def _odometry_source(self) -> Any:
        """What ODOMETRY and :meth:`_expect_answer` read: this poll's snapshot if one was
        built, else the core's cheaper ``odometry_view()`` (the same fields and values) when
        it offers one."""
        if self._snap is None and self._odo_view_fn is not None:
            if self._odo_view is None:
                self._odo_view = self._odo_view_fn()
            return self._odo_view
        return self.snapshot()

    # ================================================================== dispatch
    def _dispatch(self, ls: _Link, addr: Address, msg: Any) -> None:
        if msg.get_srcSystem() == self.system_id and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own messages echoed back (PX4 drops them too)
        mtype = msg.get_type()
        try:
            handler = self._handlers.get(mtype)
            if handler is not None:
                handler(ls, addr, msg)
            else:
                self.missions.handle(ls, addr, msg, self._now_usec)
        except Exception as exc:  # malformed field values must not stop the autopilot
            self.handler_errors += 1
            if self.handler_errors <= 10 or self.handler_errors % 1000 == 0:
                log.warning("error handling %s from %s:%d: %r", mtype, addr[0], addr[1], exc)
            if mtype in ("COMMAND_LONG", "COMMAND_INT"):
                with contextlib.suppress(Exception):  # the client gets an answer anyway
                    self._ack(ls, msg, int(msg.command), MavResult.FAILED)

    def _on_ignore(self, ls: _Link, addr: Address, msg: Any) -> None:
        pass

    # ================================================================== streams
    def _stream(self, ls: _Link, now_usec: int) -> None:
        if now_usec >= ls.next_heartbeat_usec:
            ls.send(self.streams.heartbeat(self.snapshot(), self.params.get_int("MAV_TYPE")))
            ls.next_heartbeat_usec += HEARTBEAT_INTERVAL_USEC
            if ls.next_heartbeat_usec <= now_usec:
                ls.next_heartbeat_usec = now_usec + HEARTBEAT_INTERVAL_USEC
        schedule = ls.schedule
        while schedule and schedule[0][0] <= now_usec:
            due, msg_id = heapq.heappop(schedule)
            if ls.next_due.get(msg_id) != due:
                continue  # stale entry
            interval = ls.intervals_usec.get(msg_id, -1)
            if interval <= 0:
                ls.next_due.pop(msg_id, None)
                continue
            sent = self._send_stream(ls, msg_id)
            if sent and msg_id == _ODOMETRY_ID and ls is self.api and self.offboard_lockstep:
                self._expect_answer()
            due += interval
            if due <= now_usec:
                due = now_usec + interval
            ls.reschedule(msg_id, due)

    def _send_stream(self, ls: _Link, msg_id: int) -> bool:
        """Send stream ``msg_id`` of this poll's snapshot on ``ls``; False if there is nothing
        to send (e.g. no position yet). Each message is built once per poll for both links;
        the frequent ones are packed straight into their payload on unsigned links
        (``StreamBuilder.packer``: the same bytes, without pymavlink's message object)."""
        packer = self.streams.packer(msg_id)
        if packer is not None and not ls.link.signed:
            payload = self._payloads.get(msg_id, _UNBUILT)
            if payload is _UNBUILT:
                source = self._odometry_source() if msg_id == _ODOMETRY_ID else self.snapshot()
                try:
                    payload = self._payloads[msg_id] = packer(source)
                except Exception:  # e.g. a value struct cannot pack: the message path reports
                    payload = self._payloads[msg_id] = _UNBUILT
            if payload is None:
                return False
            if payload is not _UNBUILT:
                ls.link.send_payload(msg_id, self.streams.crc_extra(msg_id), payload)
                return True
        msg = self._built.get(msg_id)
        if msg is None:
            msg = self._built[msg_id] = self._build(msg_id)
        if msg is None:
            return False
        if msg_id in ON_CHANGE and ls.on_change_sent.get(msg_id) == _content(msg):
            return False
        self._send_message(ls, msg_id, msg)
        return True

    @staticmethod
    def _send_message(ls: _Link, msg_id: int, msg: Any) -> None:
        ls.send(msg)
        if msg_id in ON_CHANGE:
            ls.on_change_sent[msg_id] = _content(msg)

    def _expect_answer(self) -> None:
        """Offboard lockstep: the next poll waits for the answer to the ODOMETRY just sent
        (stamped with the snapshot's time), unless the vehicle is armed in a mode other than
        OFFBOARD (e.g. landing after the client's NAV_LAND): then the client flies nothing
        and need not answer."""
        snap = self._odometry_source()
        if snap.armed and snap.custom_mode != Px4Mode.OFFBOARD:
            self._await_ms = None
        else:
            self._await_ms = (int(snap.time_usec) // 1000) & 0xFFFFFFFF
            self._await_sent_usec = self._now_usec

    def _build(self, msg_id: int) -> Any:
        snap = self.snapshot()
        if msg_id == MSG_ID["MISSION_CURRENT"]:
            return self.streams.mission_current(snap, self._mission_finished(snap))
        return self.streams.build(msg_id, snap)

    def _streamable(self, msg_id: int) -> bool:
        return self.streams.known(msg_id) or msg_id == MSG_ID["MISSION_CURRENT"]

    def set_message_interval(self, ls: _Link, msg_id: int, interval_usec: int) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 disable, 0 default, > 0 microseconds."""
        if not self._streamable(msg_id):
            return False
        if interval_usec == 0:
            interval_usec = ls.default_interval_usec(msg_id)
        elif interval_usec < 0:
            interval_usec = -1
        ls.intervals_usec[msg_id] = interval_usec
        if interval_usec > 0:
            ls.reschedule(msg_id, self._now_usec)
        else:
            ls.next_due.pop(msg_id, None)
        return True

    # ================================================================== STATUSTEXT
    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for both links (sent at <= 20 Hz, long texts chunked)."""
        if len(self._statustexts) >= STATUSTEXT_QUEUE:
            self._statustexts.popleft()
            self._statustext_dropped += 1
        self._statustexts.append((int(severity), str(text)))

    def _flush_statustext(self, now_usec: int) -> None:
        if not self._statustexts or now_usec < self._next_statustext_usec:
            return
        severity, text = self._statustexts.popleft()
        self._next_statustext_usec = now_usec + STATUSTEXT_INTERVAL_USEC
        raw = text.encode("utf-8", errors="replace")
        chunks = [raw[i : i + 50] for i in range(0, max(len(raw), 1), 50)] or [b""]
        msg_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 65535 + 1
            msg_id = self._statustext_id
        for seq, chunk in enumerate(chunks[:256]):
            msg = M.MAVLink_statustext_message(severity, chunk, msg_id, seq)
            for ls in self.links:
                ls.send(msg)

    def _reject(self, reason: str) -> None:
        """STATUSTEXT for a rejected input, once per reason per REJECT_REPEAT_USEC."""
        last = self._reject_last.get(reason)
        if last is not None and self._now_usec - last < REJECT_REPEAT_USEC:
            return
        if len(self._reject_last) > 256:
            self._reject_last.clear()
        self._reject_last[reason] = self._now_usec
        log.warning("rejected: %s", reason)
        self.statustext(M.MAV_SEVERITY_WARNING, reason)

    # ================================================================== missions
    def _on_mission_current_changed(self) -> None:
        self._mission_restarted()
        self._send_mission_current_now()

    def _send_mission_current_now(self) -> None:
        self._snap = None
        self._odo_view = None
        snap = self.snapshot()
        msg = self.streams.mission_current(snap, self._mission_finished(snap))
        for ls in self.links:
            ls.send(msg)

    def _mission_finished(self, snap: Snapshot) -> bool:
        """The core's ``extra["mission_finished"]`` if it reports one; else: the last item of
        the current mission was reported reached and nothing restarted it since."""
        if "mission_finished" in snap.extra:
            return bool(snap.extra["mission_finished"])
        return self._finished_count is not None and self._finished_count == snap.mission_count

    def _mission_restarted(self) -> None:
        """A new mission, a new current item or a mission start: not finished any more."""
        self._finished_count = None

    def _mission_progress(self, now_usec: int) -> None:
        """MISSION_ITEM_REACHED (+ repeats) and MISSION_CURRENT on change; the snapshot is
        only looked at when items were reached or every MISSION_CHECK_USEC."""
        reached: list[int] = []
        pop = getattr(self.core, "pop_mission_reached", None)
        if pop is not None:
            reached = list(pop())
        if self._reached_repeats > 0 and now_usec >= self._next_reached_usec:
            self._send_reached(self._last_reached or 0)
            self._reached_repeats -= 1
            self._next_reached_usec = now_usec + REACHED_REPEAT_USEC
        if not reached and now_usec < self._next_mission_check_usec:
            return
        self._next_mission_check_usec = now_usec + MISSION_CHECK_USEC
        snap = self.snapshot()
        seq = snap.mission_seq
        if pop is None and (
            self._last_mission_seq is not None
            and seq > self._last_mission_seq
            and (snap.custom_mode == Px4Mode.AUTO_MISSION)
        ):
            reached = list(range(self._last_mission_seq, seq))
        changed = self._last_mission_seq is not None and seq != self._last_mission_seq
        if changed and seq < snap.mission_count - 1:
            self._finished_count = None  # restarted or moved back
        self._last_mission_seq = seq
        for r in reached:
            self._send_reached(int(r))
            self._last_reached = int(r)
            self._reached_repeats = REACHED_REPEATS
            self._next_reached_usec = now_usec + REACHED_REPEAT_USEC
            if snap.mission_count > 0 and int(r) == snap.mission_count - 1:
                self._finished_count = snap.mission_count
                changed = True
        if changed:
            self._send_mission_current_now()

    def _send_reached(self, seq: int) -> None:
        msg = M.MAVLink_mission_item_reached_message(min(max(seq, 0), 65535))
        for ls in self.links:
            ls.send(msg)

    # ================================================================== commands
    def _on_command_long(self, ls: _Link, addr: Address, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        if not self._command_target_ok(msg.command, msg.target_system, msg.target_component):
            return
        if abs(p[4] - INT32_MAX) < 1.0 and abs(p[5] - INT32_MAX) < 1.0:
            self._ack(ls, msg, msg.command, MavResult.DENIED)  # INT32_MAX meant as "unset"
            return
        self._command(ls, msg, int(msg.command), p, None)

    def _on_command_int(self, ls: _Link, addr: Address, msg: Any) -> None:
        if not self._command_target_ok(msg.command, msg.target_system, msg.target_component):
            return
        if msg.x == NAN_AS_INT and msg.y == NAN_AS_INT:
            self._ack(ls, msg, msg.command, MavResult.DENIED)
            return
        if msg.x == INT32_MAX and msg.y == INT32_MAX:
            x = y = math.nan
        else:
            x, y = msg.x / 1e7, msg.y / 1e7
        z = float(msg.z)
        if msg.frame in _RELATIVE_ALT_FRAMES and math.isfinite(z):
            snap = self.snapshot()  # relative altitude -> AMSL, as the command params expect
            if not snap.home_valid:
                self._ack(ls, msg, msg.command, MavResult.DENIED, "No home for relative altitude")
                return
            z += snap.home_alt_amsl_m
        p = [msg.param1, msg.param2, msg.param3, msg.param4, x, y, z]
        self._command(ls, msg, int(msg.command), p, int(msg.frame))

    def _command_target_ok(self, command: int, target_system: int, target_component: int) -> bool:
        if command in (
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            M.MAV_CMD_REQUEST_PROTOCOL_VERSION,
        ):
            return target_system in (0, self.system_id)
        return target_system == self.system_id and target_component in (COMPONENT_ID, 0)

    def _ack(self, ls: _Link, req: Any, command: int, result: int, reason: str = "") -> None:
        ls.send(
            M.MAVLink_command_ack_message(
                command & 0xFFFF, int(result), 0, 0, req.get_srcSystem(), req.get_srcComponent()
            )
        )
        if reason:
            severity = (
                M.MAV_SEVERITY_INFO if result == MavResult.ACCEPTED else M.MAV_SEVERITY_CRITICAL
            )
            self.statustext(severity, reason)

    def _core_result(self, ls: _Link, req: Any, command: int, res: tuple[Any, str]) -> None:
        result, reason = res
        self._snap = None  # the core's state may have changed
        self._odo_view = None
        self._built = {}
        self._payloads = {}
        self._ack(ls, req, command, int(result), reason)

    def _command(
        self, ls: _Link, req: Any, command: int, p: list[float], frame: int | None
    ) -> None:
        C = M
        if command == C.MAV_CMD_COMPONENT_ARM_DISARM:
            if not _given(p[0]) or round(p[0]) not in (0, 1):
                self._ack(ls, req, command, MavResult.DENIED, "Unsupported ARM_DISARM param")
                return
            force = _given(p[1]) and round(p[1]) == ARM_FORCE_MAGIC
            self._core_result(ls, req, command, self.core.arm(round(p[0]) == 1, force))
        elif command == C.MAV_CMD_DO_SET_MODE:
            self._set_mode(ls, req, p[0], p[1], p[2])
        elif command == C.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] if _given(p[6]) else None
            self._core_result(ls, req, command, self.core.takeoff(alt))
        elif command == C.MAV_CMD_NAV_LAND:
            self._core_result(ls, req, command, self.core.land())
        elif command == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._core_result(ls, req, command, self.core.return_to_launch())
        elif command == C.MAV_CMD_MISSION_START:
            first = int(p[0]) if _given(p[0]) and 0 <= p[0] < 65536 else -1
            res = self.core.mission_start(first)
            if res[0] == MavResult.ACCEPTED:
                self._mission_restarted()
            self._core_result(ls, req, command, res)
        elif command == C.MAV_CMD_DO_REPOSITION:
            self._reposition(ls, req, command, p)
        elif command == C.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = _given(p[0]) and 0 <= p[0] < 65536 and self.core.set_mission_current(int(p[0]))
            self._ack(ls, req, command, MavResult.ACCEPTED if ok else MavResult.DENIED)
            if ok:
                self._on_mission_current_changed()
        elif command == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = (
                _given(p[0])
                and _given(p[1])
                and 0 <= p[0] < 2**24
                and self.set_message_interval(ls, int(p[0]), int(max(min(p[1], 2**31 - 1), -1)))
            )
            self._ack(ls, req, command, MavResult.ACCEPTED if ok else MavResult.FAILED)
        elif command == C.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not (_given(p[0]) and 0 <= p[0] < 2**24):
                self._ack(ls, req, command, MavResult.DENIED)
                return
            msg_id = int(p[0])
            interval = ls.intervals_usec.get(msg_id, -1) if self._streamable(msg_id) else 0
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                interval = HEARTBEAT_INTERVAL_USEC
            ls.send(M.MAVLink_message_interval_message(msg_id, interval))
            self._ack(ls, req, command, MavResult.ACCEPTED)
        elif command == C.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if _given(p[0]) and 0 <= p[0] < 2**24 else -1
            self._ack(ls, req, command, self._emit_once(ls, msg_id))
        elif command == C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            ls.send(self.streams.autopilot_version())
            self._ack(ls, req, command, MavResult.ACCEPTED)
        elif command == C.MAV_CMD_GET_HOME_POSITION:
            self._ack(ls, req, command, self._emit_once(ls, MSG_ID["HOME_POSITION"]))
        else:
            # includes REQUEST_PROTOCOL_VERSION: the bundled dialect has no PROTOCOL_VERSION
            self._ack(ls, req, command, MavResult.UNSUPPORTED)

    def _emit_once(self, ls: _Link, msg_id: int) -> MavResult:
        """REQUEST_MESSAGE: send one ``msg_id`` now on this link; DENIED if nothing to send."""
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            ls.send(self.streams.autopilot_version())
            return MavResult.ACCEPTED
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            ls.send(self.streams.heartbeat(self.snapshot(), self.params.get_int("MAV_TYPE")))
            return MavResult.ACCEPTED
        if not self._streamable(msg_id):
            return MavResult.DENIED
        msg = self._build(msg_id)
        if msg is None:
            return MavResult.DENIED
        self._send_message(ls, msg_id, msg)
        return MavResult.ACCEPTED

    def _set_mode(self, ls: _Link, req: Any, p1: float, p2: float, p3: float) -> None:
        command = M.MAV_CMD_DO_SET_MODE
        if not _given(p1) or not (0 <= p1 < 256):
            self._ack(ls, req, command, MavResult.DENIED)
            return
        main = int(p2) if _given(p2) and 0 <= p2 < 256 else 0
        sub = int(p3) if _given(p3) and 0 <= p3 < 256 else 0
        custom = decode_px4_mode(int(p1), main, sub)
        if custom is None:
            self._ack(
                ls, req, command, MavResult.TEMPORARILY_REJECTED,
                "Unsupported auto mode" if main == 4 else f"Unsupported mode {main}",
            )  # fmt: skip
            return
        self._core_result(ls, req, command, self.core.set_mode(custom))

    def _on_set_mode(self, ls: _Link, addr: Address, msg: Any) -> None:
        # SET_MODE (11) is converted into DO_SET_MODE (mavlink_receiver.cpp)
        if msg.target_system != self.system_id:
            return
        custom = int(msg.custom_mode)
        self._set_mode(ls, msg, float(msg.base_mode), (custom >> 16) & 0xFF, (custom >> 24) & 0xFF)

    def _reposition(self, ls: _Link, req: Any, command: int, p: list[float]) -> None:
        snap = self.snapshot()
        lat = p[4] if _given(p[4]) else snap.lat_deg
        lon = p[5] if _given(p[5]) else snap.lon_deg
        alt = p[6] if _given(p[6]) else snap.alt_amsl_m
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 < alt < 100000.0):
            self._ack(ls, req, command, MavResult.DENIED, "Reposition: position out of range")
            return
        self._core_result(ls, req, command, self.core.reposition(lat, lon, alt))

    # ================================================================== parameters
    def _param_value(self, index: int) -> Any:
        if index < 0:
            value = encode_wire(ParamType.UINT32, self.params.hash_value())
            return M.MAVLink_param_value_message(
                HASH_CHECK_NAME.encode(), value, ParamType.UINT32, len(self.params), 65535
            )  # param_index -1 as uint16
        name = self.params.name_at(index)
        assert name is not None
        ptype = self.params.type_of(name)
        return M.MAVLink_param_value_message(
            name.encode(), encode_wire(ptype, self.params.get(name)), int(ptype),
            len(self.params), index,
        )  # fmt: skip

    def _params_target_ok(self, msg: Any) -> bool:
        return msg.target_system == self.system_id and msg.target_component in (COMPONENT_ID, 0)

    def _on_param_request_list(self, ls: _Link, addr: Address, msg: Any) -> None:
        if not self._params_target_ok(msg):
            return
        ls.param_queue.clear()
        if self.params.get_int("MAV_HASH_CHK_EN"):
            ls.param_queue.append(-1)
        ls.param_queue.extend(range(len(self.params)))

    def _send_params(self, ls: _Link) -> None:
        for _ in range(min(PARAMS_PER_POLL, len(ls.param_queue))):
            ls.send(self._param_value(ls.param_queue.popleft()))

    @staticmethod
    def _param_name(raw: Any) -> str:
        if isinstance(raw, bytes):
            raw = raw.split(b"\0", 1)[0].decode("ascii", errors="replace")
        return str(raw).split("\0", 1)[0]

    def _on_param_request_read(self, ls: _Link, addr: Address, msg: Any) -> None:
        if not self._params_target_ok(msg):
            return
        name = self._param_name(msg.param_id)
        if msg.param_index >= 0:
            if self.params.name_at(msg.param_index) is None:
                self.statustext(
                    M.MAV_SEVERITY_WARNING, f"[pm] unknown param index {msg.param_index}"
                )
                return
            ls.send(self._param_value(msg.param_index))
        elif name == HASH_CHECK_NAME:
            ls.send(self._param_value(-1))
        elif name in self.params:
            ls.send(self._param_value(self.params.index_of(name)))
        else:
            self.statustext(M.MAV_SEVERITY_WARNING, f"[pm] unknown param: {name}")

    def _on_param_set(self, ls: _Link, addr: Address, msg: Any) -> None:
        if not self._params_target_ok(msg):
            return
        name = self._param_name(msg.param_id)
        if name == HASH_CHECK_NAME:
            ls.param_queue.clear()  # the GCS's cache matches: stop the list
            return
        if name not in self.params:
            self.statustext(M.MAV_SEVERITY_WARNING, f"[pm] unknown param: {name}")
            return
        ptype = self.params.type_of(name)
        wire_type = int(msg.param_type)
        if ptype == ParamType.INT32 and wire_type == ParamType.REAL32:
            value = float(msg.param_value)  # a client that sends ints as floats (C cast)
        elif ptype == ParamType.REAL32 and wire_type not in (ParamType.REAL32, 10):
            value = decode_wire(wire_type, msg.param_value)
        else:
            value = decode_wire(int(ptype), msg.param_value)
        if self.params.set(name, value):
            try:
                self.core.param_changed(name, self.params.get(name))
            except Exception:
                log.exception("core.param_changed(%s) failed", name)
        else:
            self.statustext(
                M.MAV_SEVERITY_ERROR, self.params.check(name, value) or f"[pm] {name} rejected"
            )
        echo = self._param_value(self.params.index_of(name))
        for other in self.links:  # PX4 announces parameter changes on every link
            other.send(echo)

    # ================================================================== offboard
    def _offboard_target_ok(self, msg: Any) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (
            0,
            COMPONENT_ID,
        )

    def _on_set_attitude_target(self, ls: _Link, addr: Address, msg: Any) -> None:
        """SET_ATTITUDE_TARGET per px4-mavlink.md C2 (mavlink_receiver.cpp)."""
        if not self._offboard_target_ok(msg):
            return
        mask = int(msg.type_mask)
        ign_att = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        ign_thr = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        thrust_body_set = bool(mask & 32)
        q = None
        if not ign_att:
            qv = tuple(float(v) for v in msg.q)
            if not all(math.isfinite(v) for v in qv):
                self._reject("Offboard: attitude quaternion not finite")
                return
            norm = math.sqrt(sum(v * v for v in qv))
            if not 0.9 < norm < 1.1:
                self._reject("Offboard: attitude quaternion not unit length")
                return
            q = (qv[0] / norm, qv[1] / norm, qv[2] / norm, qv[3] / norm)
        rates: list[float | None] = []
        for bit, v in ((1, msg.body_roll_rate), (2, msg.body_pitch_rate), (4, msg.body_yaw_rate)):
            if mask & bit:
                rates.append(None)
                continue
            if not math.isfinite(v) or abs(v) > MAX_RATE_RAD_S:
                self._reject("Offboard: body rate not finite or out of range")
                return
            rates.append(float(v))
        thrust: float | None = None
        if thrust_body_set:
            tb = self._thrust_body(msg)
            if not all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in tb):
                self._reject("Offboard: thrust_body not finite or out of [-1, 1]")
                return
            thrust = -tb[2]
        elif not ign_thr:
            thrust = float(msg.thrust)
        if thrust is not None and not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            self._reject("Offboard: thrust not finite or out of [0, 1]")
            return
        if q is None and all(r is None for r in rates):
            self._reject("Offboard: no attitude or rate in target")
            return
        ok, reason = self.core.offboard_attitude(
            self._now_usec, q, (rates[0], rates[1], rates[2]), thrust
        )
        if not ok and reason:
            self._reject(reason)

    @staticmethod
    def _thrust_body(msg: Any) -> tuple[float, float, float]:
        """thrust_body[3] (upstream common.xml extension, payload bytes 39-50) from the frame.

        pymavlink 2.4.50's bundled dialect lacks the field (px4-mavlink.md C2).
        """
        buf = bytes(msg.get_msgbuf())
        if len(buf) < 10 or buf[0] != 0xFD:
            return (0.0, 0.0, 0.0)
        payload = buf[10 : 10 + buf[1]]
        ext = (payload[39:51] + b"\0" * 12)[:12]
        return struct.unpack("<3f", ext)

    def _on_set_position_target_local_ned(self, ls: _Link, addr: Address, msg: Any) -> None:
        """SET_POSITION_TARGET_LOCAL_NED per px4-mavlink.md C4 (LOCAL_NED and BODY_NED)."""
        if not self._offboard_target_ok(msg):
            return
        frame = int(msg.coordinate_frame)
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
            self._reject(f"Offboard: unsupported coordinate frame {frame}")
            return
        mask = int(msg.type_mask)
        if mask & 512 and (mask & (64 | 128 | 256)) != (64 | 128 | 256):
            self._reject("Offboard: force setpoints are not supported")
            return

        def group(
            values: tuple[float, float, float], bits: tuple[int, int, int], limit: float, what: str
        ) -> tuple[float | None, ...] | None:
            out: list[float | None] = []
            for v, bit in zip(values, bits, strict=True):
                if mask & bit:
                    out.append(None)
                elif not math.isfinite(v) or abs(v) > limit:
                    self._reject(f"Offboard: {what} not finite or out of range")
                    return None
                else:
                    out.append(float(v))
            return tuple(out)

        pos = group((msg.x, msg.y, msg.z), (1, 2, 4), MAX_POS_M, "position")
        vel = group((msg.vx, msg.vy, msg.vz), (8, 16, 32), MAX_VEL_M_S, "velocity")
        acc = group((msg.afx, msg.afy, msg.afz), (64, 128, 256), MAX_ACC_M_S2, "acceleration")
        if pos is None or vel is None or acc is None:
            return
        if all(v is None for v in pos + vel + acc):
            self._reject("Offboard: no position, velocity or acceleration")
            return
        yaw = None
        if not mask & 1024:
            if not math.isfinite(msg.yaw) or abs(msg.yaw) > 4 * math.pi:
                self._reject("Offboard: yaw not finite or out of range")
                return
            yaw = float(msg.yaw)
        yaw_rate = None
        if not mask & 2048:
            if not math.isfinite(msg.yaw_rate) or abs(msg.yaw_rate) > MAX_RATE_RAD_S:
                self._reject("Offboard: yaw rate not finite or out of range")
                return
            yaw_rate = float(msg.yaw_rate)
        if frame == M.MAV_FRAME_BODY_NED:
            if any(v is not None for v in pos):
                self._reject("Offboard: position in BODY_NED is ignored")
            yaw_now = self.snapshot().yaw_rad
            pos = (None, None, None)
            vel = self._rotate_group(vel, yaw_now)
            acc = self._rotate_group(acc, yaw_now)
        ok, reason = self.core.offboard_position(
            self._now_usec,
            pos,
            vel,
            acc,
            yaw,
            yaw_rate,  # type: ignore[arg-type]
        )
        if not ok and reason:
            self._reject(reason)

    @staticmethod
    def _rotate_group(g: tuple[float | None, ...], yaw: float) -> tuple[float | None, ...]:
        if g[0] is None and g[1] is None:
            return g
        x, y = g[0] or 0.0, g[1] or 0.0
        rx, ry, _ = body_ned_to_local_ned((x, y, 0.0), yaw)
        return (rx, ry, g[2])

    # ================================================================== FTP
    def _on_ftp(self, ls: _Link, addr: Address, msg: Any) -> None:
        """MAVLink FTP: no file system here. PX4 announces the FTP capability and QGC/MAVSDK
        try it (component metadata, logs); answer at once so that they fall back instead of
        waiting for timeouts: ACK for TerminateSession/ResetSessions, otherwise NAK
        FileNotFound (for open/list/remove ...) or UnknownCommand. Payload layout per the
        MAVLink FTP spec (seq u16, session, opcode, size, req_opcode, burst_complete,
        padding, offset u32, data[239])."""
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (
            0,
            COMPONENT_ID,
        ):
            return
        req = bytes(msg.payload)
        if len(req) < 12:
            return
        seq, session, opcode = struct.unpack_from("<HBB", req)
        if opcode in (_FTP_ACK, _FTP_NAK):
            return
        if opcode in (_FTP_TERMINATE_SESSION, _FTP_RESET_SESSIONS):
            reply_opcode, size, data = _FTP_ACK, 0, b""
        elif opcode in _FTP_FILE_OPCODES:
            reply_opcode, size, data = _FTP_NAK, 1, bytes((_FTP_ERR_FILE_NOT_FOUND,))
        else:
            reply_opcode, size, data = _FTP_NAK, 1, bytes((_FTP_ERR_UNKNOWN_COMMAND,))
        header = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, reply_opcode, size,
                             opcode, 0, 0, 0)  # fmt: skip
        payload = (header + data).ljust(251, b"\0")
        ls.send(
            M.MAVLink_file_transfer_protocol_message(
                0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)
            )
        )

    # ================================================================== time
    def _on_timesync(self, ls: _Link, addr: Address, msg: Any) -> None:
        if msg.tc1 == 0:  # a request: answer with our time in ns (mavlink_timesync.cpp)
            ls.send(M.MAVLink_timesync_message(self._now_usec * 1000, msg.ts1))
