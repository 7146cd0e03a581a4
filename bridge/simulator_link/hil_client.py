"""The autopilot's side of the simulator link: a TCP client of the vehicle's HIL server, as
PX4 src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp is (docs/hil-step.md).

* Connects to 127.0.0.1:4560+instance, retrying every ``retry_s`` until the simulator listens
  (the caller keeps its GCS links alive meanwhile).
* MAVLink 2 (``pymavlink.dialects.v20.common``), system id instance+1, component 1.
* On connect: one HEARTBEAT (autopilot PX4) and one COMMAND_LONG SET_MESSAGE_INTERVAL
  (HIL_STATE_QUATERNION, 5000 us), then one HIL_ACTUATOR_CONTROLS per sensor step
  (time_usec echoing the sensor's, mode 1 or 129, flags 1 = lockstep, controls[0..3] =
  motors 1..4 in [0, 1], zero while disarmed).
* Malformed frames (bad CRC, garbage) are logged (rate-limited) and ignored.
"""

from __future__ import annotations

import errno
import logging
import socket
import time

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.hil_codec import (
    HilEncoder,
    HilParser,
)
from quadsil.bridge.socket_timeouts import timeval
from quadsil.model.port_layout import hil_port

log = logging.getLogger(__name__)

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP = 1
HIL_STATE_QUATERNION_INTERVAL_US = 5000
SEND_TIMEOUT_S = 1.0  # a simulator that takes nothing for this long counts as gone


class HilClient:
    """One TCP connection to a vehicle's HIL server."""

    def __init__(
        self,
        instance: int = 0,
        host: str = "127.0.0.1",
        port: int | None = None,
        want_groundtruth: bool = True,
    ) -> None:
        self.instance = instance
        self.host = host
        self.port = hil_port(instance) if port is None else port
        self.system_id = instance + 1
        self.sock: socket.socket | None = None
        self._mav = self._new_mav()
        wanted = {mavlink2.MAVLINK_MSG_ID_HIL_SENSOR, mavlink2.MAVLINK_MSG_ID_HIL_GPS}
        self._want_groundtruth = want_groundtruth
        if want_groundtruth:
            wanted.add(mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)
        self._wanted = wanted
        self._parser = HilParser(wanted)
        self._enc = HilEncoder(self.system_id)
        self.bad_frames = 0
        self._bad_logged = 0.0
        self.sent_actuators = 0

    def _new_mav(self) -> mavlink2.MAVLink:
        mav = mavlink2.MAVLink(None, srcSystem=self.system_id, srcComponent=1)
        mav.robust_parsing = True
        return mav

    @property
    def connected(self) -> bool:
        return self.sock is not None

    def try_connect(self) -> bool:
        """One connection attempt; True when connected (then HEARTBEAT + interval request sent)."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.settimeout(0.5)
        try:
            s.connect((self.host, self.port))
        except OSError:
            s.close()
            return False
        # Blocking, with the receive timeout kept by the kernel (SO_RCVTIMEO, see poll) and a
        # send timeout of 1 s: a receive or a send is then one system call per step.
        s.settimeout(None)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, timeval(SEND_TIMEOUT_S))
        self._rcvtimeo = None
        self.sock = s
        self._mav = self._new_mav()
        self._parser = HilParser(self._wanted)
        log.info("connected to simulator on %s:%d", self.host, self.port)
        self._send(
            self._mav.heartbeat_encode(
                mavlink2.MAV_TYPE_GENERIC, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0
            )
        )
        self._send(
            self._mav.command_long_encode(
                0,
                0,
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                float(mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
                # as PX4 asks for the truth; -1 (MAVLink: off) where nothing here reads it
                float(HIL_STATE_QUATERNION_INTERVAL_US if self._want_groundtruth else -1),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            )
        )
        return self.sock is not None

    def connect(self, keep_going, on_wait=None, retry_s: float = 0.05) -> bool:
        """Retry until connected or ``keep_going()`` is False; ``on_wait()`` runs between tries."""
        logged = False
        while keep_going():
            if self.try_connect():
                return True
            if not logged:
                log.info("waiting for simulator to accept connection on TCP port %d", self.port)
                logged = True
            if on_wait is not None:
                on_wait()
            time.sleep(retry_s)
        return False

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            finally:
                self.sock = None

    def _lost(self, why: str) -> None:
        log.warning("simulator link lost (%s)", why)
        self.close()

    def _send(self, msg) -> None:
        self._send_bytes(msg.pack(self._mav))

    def _send_bytes(self, data: bytes) -> None:
        if self.sock is None:
            return
        try:
            # Blocks at most SEND_TIMEOUT_S while the kernel buffer is full (the simulator
            # not reading), then raises EAGAIN: the link counts as lost.
            self.sock.sendall(data)
        except OSError as exc:
            self._lost(str(exc))

    def poll(self, timeout_s: float) -> list:
        """Messages received within ``timeout_s`` (empty on timeout or when disconnected).

        One recv() on the blocking socket with the kernel's receive timeout set to
        ``timeout_s`` (changed only when the caller's timeout changes; 0 reads without
        waiting): the same wait as select() and a read, in one system call per step.
        """
        s = self.sock
        if s is None:
            return []
        try:
            if timeout_s > 0.0:
                if timeout_s != self._rcvtimeo:
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, timeval(timeout_s))
                    self._rcvtimeo = timeout_s
                data = s.recv(65536)
            else:
                data = s.recv(65536, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError, TimeoutError):
            return []
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                return []
            self._lost(str(exc))
            return []
        if not data:
            self._lost("closed by the simulator")
            return []
        p = self._parser
        before = p.bad_frames + p.bad_bytes
        msgs = p.feed(data)
        if p.bad_frames + p.bad_bytes != before:
            self._bad(p.last_error)
        return msgs

    def _bad(self, why: str) -> None:
        self.bad_frames = self._parser.bad_frames
        now = time.monotonic()
        if now - self._bad_logged > 1.0:
            self._bad_logged = now
            log.warning(
                "malformed data on the HIL link ignored (%s); %d bad frames, %d stray bytes",
                why,
                self._parser.bad_frames,
                self._parser.bad_bytes,
            )

    def send_actuators(self, time_usec: int, motors, armed: bool) -> None:
        """HIL_ACTUATOR_CONTROLS answering the sensor step at ``time_usec``: the four
        ``motors`` (each clamped to [0, 1]) when ``armed``, else zero controls."""
        mode = (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_SAFETY_ARMED if armed
                else MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)  # fmt: skip
        m0, m1, m2, m3 = motors  # floats, so the packer has one signature
        self._send_bytes(self._enc.actuator_frame(
            int(time_usec), (float(m0), float(m1), float(m2), float(m3)), bool(armed), mode,
            HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP))  # fmt: skip
        self.sent_actuators += 1
