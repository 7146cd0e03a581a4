"""The MAVLink endpoint of the embedded autopilot: how it looks like PX4 on its UDP links.

:class:`MavlinkEndpoint` owns the GCS link (local UDP 18570+i -> 127.0.0.1:14550, PX4 mode
"normal") and the API link (14580+i -> 14540+i, mode "onboard"); addressing and several
clients per link are in :mod:`.udp_link`. The flight core calls :meth:`MavlinkEndpoint.poll`
once per step with its own clock, so every stream rate and protocol timeout is in autopilot
time. A poll receives (:mod:`.receiver`, which hands messages to :mod:`.commands`,
:mod:`.parameters`, :mod:`.offboard`, :mod:`.ftp` and :mod:`.mission_protocol`), then sends
HEARTBEAT at 1 Hz, STATUSTEXT at <= 20 Hz (chunked), mission progress
(:mod:`.mission_progress`), queued parameters and the telemetry streams at PX4's per-mode rates
(PX4 ``mavlink_main.cpp``, :mod:`.streams`; ON_CHANGE streams only when their content changed).
A step back of the autopilot clock (a restarted simulator) restarts the stream schedules.
MAVLink 2 signing as PX4's MAV_SIGN_CFG=2 (:mod:`quadsil.bridge.mavlink.signing`).
Not implemented: forwarding between links (PX4 ``-f``), SETUP_SIGNING, PROTOCOL_VERSION,
RC_CHANNELS/VIBRATION/ESC streams.
"""

from __future__ import annotations

import heapq
import logging
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.core_api import (
    AutopilotCore,
    Snapshot,
)
from quadsil.autopilot.flight.params import ParamStore
from quadsil.autopilot.mavlink.commands import CommandHandler
from quadsil.autopilot.mavlink.link_state import (
    COMPONENT_ID,
    HEARTBEAT_INTERVAL_USEC,
    LinkState,
)
from quadsil.autopilot.mavlink.mission_progress import MissionProgress
from quadsil.autopilot.mavlink.mission_protocol import MissionProtocol
from quadsil.autopilot.mavlink.offboard import (
    LOCKSTEP_WAIT_S,
    OffboardLockstep,
    OffboardSetpoints,
)
from quadsil.autopilot.mavlink.parameters import ParameterProtocol
from quadsil.autopilot.mavlink.receiver import Receiver
from quadsil.autopilot.mavlink.streams import (
    MSG_ID,
    ON_CHANGE,
    VIEW_STREAMS,
    LinkMode,
    StreamBuilder,
)
from quadsil.autopilot.mavlink.udp_link import UdpLink
from quadsil.bridge.mavlink.signing import (
    RejectionAnnouncer,
    px4_allow_unsigned,
)
from quadsil.bridge.simulator_link.lockstep_gate import LockstepGate
from quadsil.bridge.simulator_link.lockstep_participant import participant_port
from quadsil.bridge.simulator_link.lockstep_rules import participant_key
from quadsil.model.port_layout import (
    GCS_REMOTE_PORT,
    api_local_port,
    api_remote_port,
    gcs_local_port,
)

log = logging.getLogger(__name__)
M = mavlink2

#: The step of the lockstep the participant port tells joining participants (the HIL_SENSOR
#: period of the vehicle, 250 Hz)
PARTICIPANT_STEP_US = 4000

STATUSTEXT_INTERVAL_USEC = 50_000  # <= 20 Hz (mavlink_main.cpp)
STATUSTEXT_QUEUE = 64
CLOCK_JUMP_BACK_USEC = 1_000_000  # a larger step back in autopilot time restarts the schedules
#: Offboard lockstep: the GCS link is served at most this often (autopilot time), as the
#: process polls an endpoint without the lockstep (autopilot/process.py).
GCS_LOCKSTEP_PERIOD_USEC = 7500
_ODOMETRY_ID = M.MAVLINK_MSG_ID_ODOMETRY
_UNBUILT = object()  # a stream payload not packed (yet, or the packer failed)


def _never() -> bool:
    return False


def instance_ports(instance: int) -> dict[str, tuple[int, int]]:
    """(local, remote) UDP ports of the GCS and API links of vehicle ``instance`` (RCMAV)."""
    return {
        "gcs": (gcs_local_port(instance), GCS_REMOTE_PORT),
        "api": (api_local_port(instance), api_remote_port(instance)),
    }


def _content(msg: Any) -> tuple:
    """A message's field values (what an ON_CHANGE stream compares)."""
    return tuple(getattr(msg, name) for name in msg.fieldnames)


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
        participants: bool = False,
    ) -> None:
        """``offboard_lockstep``: wait (at most ``lockstep_wait_s`` wall seconds per sample)
        for the offboard client's answer to each ODOMETRY on the API link (:mod:`.offboard`).
        ``participants``: take lockstep participants on UDP 4560+``instance`` and hold each
        step, before the API link is read, for those that owe an answer
        (docs/lockstep-participants.md)."""
        self.core = core
        self.params = params
        self.instance = instance
        self.system_id = int(core.system_id)
        ports = instance_ports(instance)
        self.links: list[LinkState] = []
        self.gate: LockstepGate | None = None  # the participant port (``participants``)
        try:
            for name, mode in (("gcs", LinkMode.NORMAL), ("api", LinkMode.ONBOARD)):
                local, remote = ports[name]
                udp = UdpLink(name, local, remote, self.system_id, COMPONENT_ID, host=bind_host)
                self.links.append(LinkState(udp, mode))
        except OSError:
            self.close()
            raise
        self.gcs, self.api = self.links
        if participants:
            try:
                self.gate = LockstepGate(participant_port(instance), PARTICIPANT_STEP_US,
                                         host=bind_host)
            except OSError:
                self.close()
                raise
        #: True once the process stops: a participant's hold ends at once
        self.stopped: Callable[[], bool] = _never
        #: what a hold serves meanwhile: the API link's socket and its reader
        self._serve_api_link = (self.api.link.sock, self._serve_api)
        # MAVLink 2 signing: both links sign and require signed input (PX4's MAV_SIGN_CFG=2,
        # see quadsil.bridge.mavlink.signing); link ids 0 (GCS) and 1 (API)
        self.signing = False
        self._sign_announcer = RejectionAnnouncer()
        if signing_key is not None:
            self.setup_signing(signing_key)
        self.streams = StreamBuilder(
            uid_base=0x5153494C00000000 + self.system_id,  # "QSIL" + sysid: differs per instance
            unix_epoch_start_usec=int(time.time() * 1e6),
        )
        self.mission_progress = MissionProgress(self)
        self.missions = MissionProtocol(core, self.statustext, self.system_id, COMPONENT_ID)
        self.missions.on_current_changed = self.on_mission_current_changed
        self.missions.on_mission_stored = self.mission_restarted
        self.parameters = ParameterProtocol(core, params, self.system_id, self.links,
                                            self.statustext)  # fmt: skip
        self.offboard = OffboardSetpoints(self)
        self.receiver = Receiver(self, CommandHandler(self))
        self._started = False
        self.now_usec = 0
        self._snap: Snapshot | None = None
        #: the core's ``odometry_view()`` of this poll, when it has one (FlightCore does)
        self._odo_view: Any = None
        self._odo_view_fn = getattr(core, "odometry_view", None)
        #: the core's ``stream_view()`` of this poll, when it has one (FlightCore does)
        self._stream_view: Any = None
        self._stream_view_fn = getattr(core, "stream_view", None)
        #: the core's ``mission_view()`` (FlightCore has it), read by the mission check
        self._mission_view_fn = getattr(core, "mission_view", None)
        self._built: dict[int, Any] = {}
        self._payloads: dict[int, Any] = {}
        self._statustexts: deque[tuple[int, str]] = deque()
        self._statustext_dropped = 0
        self._statustext_id = 0
        self._next_statustext_usec = 0
        self.offboard_lockstep = bool(offboard_lockstep)
        self.lockstep = OffboardLockstep(self.offboard.target_ok, lockstep_wait_s,
                                         self.gate.stats if self.gate is not None else None)
        self._gcs_polled_usec: int | None = None  # offboard lockstep: last GCS link poll

    @property
    def lockstep_waits(self) -> int:
        """Offboard lockstep: polls that had to wait for the answer."""
        return self.lockstep.client.holds

    @property
    def lockstep_timeouts(self) -> int:
        """Offboard lockstep: waits given up after ``lockstep_wait_s``."""
        return self.lockstep.client.misses

    @property
    def lockstep_late(self) -> int:
        """Offboard lockstep: setpoints older than the awaited sample, not applied."""
        return self.lockstep.client.late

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
        if not self._started or now_usec < self.now_usec - CLOCK_JUMP_BACK_USEC:
            if self._started:  # e.g. the simulator restarted: reschedule on the new clock
                log.warning("autopilot clock went back %.1f s: streams rescheduled",
                            (self.now_usec - now_usec) * 1e-6)  # fmt: skip
            self._started = True
            for ls in self.links:
                ls.reset_streams(now_usec)
                ls.next_heartbeat_usec = now_usec
            self._next_statustext_usec = now_usec
            self.mission_progress.clock_reset(now_usec)
            self.offboard.clock_reset()
            self.lockstep.clock_reset()
            self.missions.clock_reset(now_usec)
        self.now_usec = now_usec
        self.forget_poll_state()
        links = self.links
        if self.offboard_lockstep or self.gate is not None:
            # Polled on every 250 Hz step for the API link's ODOMETRY; the GCS link keeps the
            # 125 Hz of an endpoint without the lockstep (its fastest stream is 50 Hz).
            last = self._gcs_polled_usec
            if last is not None and 0 <= now_usec - last < GCS_LOCKSTEP_PERIOD_USEC:
                links = [self.api]
            else:
                self._gcs_polled_usec = now_usec
        dispatch = self.receiver.dispatch
        for ls in links:
            if ls is self.api and self.gate is not None:
                self.gate.hold(now_usec, self.stopped, self._serve_api_link)
            if ls is self.api and self.offboard_lockstep:
                self.lockstep.receive(ls, now_usec, dispatch)
                continue
            for msg, addr in ls.link.poll(now_usec):
                dispatch(ls, addr, msg)
        if self.signing:
            self._announce_signature_rejections(now_usec)
        try:
            for sev, text in self.core.pop_statustext():
                self.statustext(sev, text)
        except Exception:
            log.exception("core.pop_statustext failed")
        self.mission_progress.poll(now_usec)
        self.missions.poll(now_usec)
        self._flush_statustext(now_usec)
        for ls in links:
            self.parameters.send_queued(ls)
            self._stream(ls, now_usec)

    @property
    def handler_errors(self) -> int:
        """Messages whose handler raised (malformed field values), see :mod:`.receiver`."""
        return self.receiver.handler_errors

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

    def _serve_api(self) -> None:
        """While a participant is held for: what the API link has now (its answer, the PING
        that proves it), and what that asks for out at once (the PING's echo)."""
        ls, now_usec = self.api, self.now_usec
        if self.offboard_lockstep:
            self.lockstep.take(ls, now_usec, self.receiver.dispatch)
        else:
            for msg, addr in ls.link.poll(now_usec):
                self.receiver.dispatch(ls, addr, msg)
        ls.link.flush()
        ls.link.begin_batch()

    def lockstep_summary(self) -> dict:
        """The lockstep's account: the participants of the participant port and the
        offboard client (as the vehicle's manifest ``lockstep_participants`` under PX4)."""
        held = {} if self.gate is None else {participant_key(a): p
                                               for a, p in self.gate.participants.items()}
        if self.offboard_lockstep:
            client = self.lockstep.client
            held[participant_key(client.address)] = client
        return self.lockstep.account.summary(held)  # the gate's account when there is one

    def close(self) -> None:
        """Close the sockets (idempotent)."""
        for ls in self.links:
            ls.link.close()
        if self.gate is not None:
            self.gate.close()

    def snapshot(self) -> Snapshot:
        """The core's snapshot, fetched at most once per poll."""
        if self._snap is None:
            self._snap = self.core.snapshot()
        return self._snap

    def forget_snapshot(self) -> None:
        """Fetch the core's snapshot anew at its next use (the core's state changed)."""
        self._snap = None
        self._odo_view = None
        self._stream_view = None

    def forget_poll_state(self) -> None:
        """Forget the snapshot and the stream messages built from it this poll."""
        self._snap = None
        self._odo_view = None
        self._stream_view = None
        self._built = {}  # stream messages built this poll, shared by links
        self._payloads = {}  # stream payloads packed this poll, likewise

    def _odometry_source(self) -> Any:
        """What ODOMETRY and the offboard lockstep read: this poll's snapshot if one was
        built, else the core's cheaper ``odometry_view()`` (the same fields and values) when
        it offers one."""
        if self._snap is None and self._odo_view_fn is not None:
            if self._odo_view is None:
                self._odo_view = self._odo_view_fn()
            return self._odo_view
        return self.snapshot()

    def mission_source(self) -> Any:
        """What the mission-progress check reads (mode, mission sequence and count): this
        poll's snapshot if one was built, else the core's cheaper ``mission_view()`` (the same
        fields and values) when it offers one."""
        if self._snap is None and self._mission_view_fn is not None:
            return self._mission_view_fn()
        return self.snapshot()

    def _view_source(self) -> Any:
        """What the :data:`VIEW_STREAMS` packers read: this poll's snapshot if one was built,
        else the core's cheaper ``stream_view()`` (the same fields and values) when it offers
        one."""
        if self._snap is None and self._stream_view_fn is not None:
            if self._stream_view is None:
                self._stream_view = self._stream_view_fn()
            return self._stream_view
        return self.snapshot()

    # ================================================================== missions
    def on_mission_current_changed(self) -> None:
        """The current mission item was set (by a command or the mission protocol)."""
        self.mission_progress.current_changed()

    def mission_restarted(self) -> None:
        """A new mission was stored or started: it is not finished."""
        self.mission_progress.restarted()

    # ================================================================== streams
    def _stream(self, ls: LinkState, now_usec: int) -> None:
        if now_usec >= ls.next_heartbeat_usec:
            self._send_heartbeat(ls)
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
                self.lockstep.expect_answer(self._odometry_source(), self.now_usec)
            due += interval
            if due <= now_usec:
                due = now_usec + interval
            ls.reschedule(msg_id, due)

    def _send_stream(self, ls: LinkState, msg_id: int) -> bool:
        """Send stream ``msg_id`` of this poll's snapshot on ``ls``; False if there is nothing
        to send (e.g. no position yet). Each message is built once per poll for both links;
        the frequent ones are packed straight into their payload on unsigned links
        (``StreamBuilder.packer``: the same bytes, without pymavlink's message object)."""
        packer = self.streams.packer(msg_id)
        if packer is not None and not ls.link.signed:
            payload = self._payloads.get(msg_id, _UNBUILT)
            if payload is _UNBUILT:
                source = (self._odometry_source() if msg_id == _ODOMETRY_ID
                          else self._view_source() if msg_id in VIEW_STREAMS
                          else self.snapshot())  # fmt: skip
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
            msg = self._built[msg_id] = self.build_stream(msg_id)
        if msg is None:
            return False
        if msg_id in ON_CHANGE and ls.on_change_sent.get(msg_id) == _content(msg):
            return False
        self.send_message(ls, msg_id, msg)
        return True

    @staticmethod
    def send_message(ls: LinkState, msg_id: int, msg: Any) -> None:
        """Send stream message ``msg`` on ``ls``, noting the content of an ON_CHANGE one."""
        ls.send(msg)
        if msg_id in ON_CHANGE:
            ls.on_change_sent[msg_id] = _content(msg)

    def build_stream(self, msg_id: int) -> Any:
        """Stream message ``msg_id`` of this poll's snapshot (None: nothing to send)."""
        snap = self.snapshot()
        if msg_id == MSG_ID["MISSION_CURRENT"]:
            return self.streams.mission_current(snap, self.mission_progress.finished(snap))
        return self.streams.build(msg_id, snap)

    def streamable(self, msg_id: int) -> bool:
        """Whether ``msg_id`` is a stream this endpoint can send."""
        return self.streams.known(msg_id) or msg_id == MSG_ID["MISSION_CURRENT"]

    def set_message_interval(self, ls: LinkState, msg_id: int, interval_usec: int) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 disable, 0 default, > 0 microseconds."""
        if not self.streamable(msg_id):
            return False
        if interval_usec == 0:
            interval_usec = ls.default_interval_usec(msg_id)
        elif interval_usec < 0:
            interval_usec = -1
        ls.intervals_usec[msg_id] = interval_usec
        if interval_usec > 0:
            ls.reschedule(msg_id, self.now_usec)
        else:
            ls.next_due.pop(msg_id, None)
        return True

    def heartbeat_now(self, ls: LinkState) -> None:
        """A HEARTBEAT on ``ls`` at once, whatever the clock: while it has not started (before
        the vehicle's first sample) the streams' 1 Hz heartbeat would not come again, and a
        client such as the offboard node says nothing until it has heard one."""
        self.forget_snapshot()
        self._send_heartbeat(ls)

    def _send_heartbeat(self, ls: LinkState) -> None:
        ls.send(self.streams.heartbeat(self.snapshot(), self.params.get_int("MAV_TYPE")))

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
