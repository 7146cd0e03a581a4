"""A minimal scripted autopilot for the HIL link: connects to the vehicle's TCP port and
answers every HIL_SENSOR (id 0) with one HIL_ACTUATOR_CONTROLS echoing its time_usec, as PX4
SITL does in lockstep (mode 1 disarmed / 129 armed, flags 1; docs/hil-step.md).

Used by ``quadsil bench hil`` and the HIL tests; the command for each answer comes from a
policy ``(sensor_msg) -> (controls, armed)``. It is a real MAVLink peer over a real socket.
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.hil_messages import (
    HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
    MAV_MODE_FLAG_SAFETY_ARMED,
)

log = logging.getLogger(__name__)

MSG_HIL_SENSOR = mavlink2.MAVLINK_MSG_ID_HIL_SENSOR

#: A policy maps the HIL_SENSOR being answered to (controls[0..15 or fewer], armed).
Policy = Callable[[object], tuple[list[float], bool]]


def constant_policy(controls: list[float], armed: bool) -> Policy:
    """Always answer with the same command."""
    padded = (list(controls) + [0.0] * 16)[:16]

    def policy(_msg) -> tuple[list[float], bool]:
        return padded, armed

    return policy


@dataclass
class PeerResult:
    """What the peer saw."""

    answers: int = 0
    sensors: int = 0
    messages: dict = field(default_factory=dict)  # message type -> count
    raw: bytearray = field(default_factory=bytearray)  # everything received (if recorded)
    last_sensor_time_usec: int = -1
    elapsed_s: float = 0.0


class _Stamp:
    """Stands in for a decoded HIL_SENSOR where only time_usec is known (lean peer)."""

    __slots__ = ("time_usec",)

    def __init__(self, time_usec: int) -> None:
        self.time_usec = time_usec


class HilPeer:
    """Connects to 127.0.0.1:port and answers sensors until a limit or the link closes."""

    def __init__(
        self,
        port: int,
        policy: Policy | None = None,
        host: str = "127.0.0.1",
        record: bool = False,
        keep: Callable[[object], None] | None = None,
    ) -> None:
        self.port = port
        self.host = host
        self.policy = policy or constant_policy([0.0] * 4, False)
        self.record = record
        self.keep = keep  # called with every decoded message
        self.sock: socket.socket | None = None
        self._mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._mav.robust_parsing = True

    def connect(self, timeout_s: float = 10.0) -> None:
        """Connect, retrying until the server listens (as PX4 does)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                s = socket.create_connection((self.host, self.port), timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = s

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def answer(self, msg, controls=None, armed=None) -> bytes:
        """The packed HIL_ACTUATOR_CONTROLS answering ``msg`` (policy unless given)."""
        if controls is None:
            controls, armed = self.policy(msg)
        controls = (list(controls) + [0.0] * 16)[:16]
        mode = 1 | (MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        m = mavlink2.MAVLink_hil_actuator_controls_message(
            msg.time_usec, controls, mode, HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
        )
        buf = m.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return buf

    def run_lean(self, max_answers: int, timeout_s: float = 30.0) -> PeerResult:
        """As :meth:`run`, but without decoding anything except the MAVLink 2 framing and the
        time_usec and id of each HIL_SENSOR (no CRC check): the cheapest possible answering
        autopilot, so that a benchmark measures the vehicle rather than the peer. Answers are
        packed by pymavlink. ``messages`` counts message ids."""
        buf = bytearray()

        def on_data(data: bytes, res: PeerResult, out: list[bytes]) -> None:
            nonlocal buf
            counts = res.messages
            buf += data
            i = 0
            n = len(buf)
            while True:
                j = buf.find(b"\xfd", i)
                if j < 0 or n - j < 12:
                    break
                plen = buf[j + 1]
                flen = 12 + plen + (13 if buf[j + 2] & 1 else 0)
                if n - j < flen:
                    break
                mid = buf[j + 7] | (buf[j + 8] << 8) | (buf[j + 9] << 16)
                counts[mid] = counts.get(mid, 0) + 1
                # HIL_SENSOR: time_usec first; id (last byte) is trimmed away when 0.
                if mid == MSG_HIL_SENSOR and (plen <= 64 or buf[j + 74] == 0):
                    t = int.from_bytes(buf[j + 10 : j + 18], "little")
                    self._sensor(_Stamp(t), res, out, max_answers)
                i = j + flen
            del buf[:i]

        return self._answer_loop(max_answers, timeout_s, on_data)

    def run(self, max_answers: int, timeout_s: float = 30.0) -> PeerResult:
        """Answer up to ``max_answers`` sensors; returns early if the link closes or times out
        (``timeout_s`` of wall time without any data)."""
        parse = self._mav.parse_buffer

        def on_data(data: bytes, res: PeerResult, out: list[bytes]) -> None:
            if self.record:
                res.raw += data
            counts = res.messages
            for m in parse(data) or ():
                name = m.get_type()
                counts[name] = counts.get(name, 0) + 1
                if self.keep is not None:
                    self.keep(m)
                if m.get_msgId() == MSG_HIL_SENSOR and m.id == 0:
                    self._sensor(m, res, out, max_answers)

        return self._answer_loop(max_answers, timeout_s, on_data)

    def _sensor(self, msg, res: PeerResult, out: list[bytes], max_answers: int) -> None:
        """Count a HIL_SENSOR (id 0) and answer it while answers are due."""
        res.sensors += 1
        res.last_sensor_time_usec = msg.time_usec
        if res.answers < max_answers:
            out.append(self.answer(msg))
            res.answers += 1

    def _answer_loop(
        self,
        max_answers: int,
        timeout_s: float,
        on_data: Callable[[bytes, PeerResult, list[bytes]], None],
    ) -> PeerResult:
        """Receive until ``max_answers`` answers are sent, the link closes or ``timeout_s``
        passes without data; ``on_data`` handles each chunk and appends the answers to send."""
        if self.sock is None:
            self.connect()
        sock = self.sock
        sock.settimeout(timeout_s)
        res = PeerResult()
        t0 = time.perf_counter()
        try:
            while res.answers < max_answers:
                try:
                    data = sock.recv(65536)
                except (TimeoutError, OSError):
                    break
                if not data:
                    break
                out: list[bytes] = []
                on_data(data, res, out)
                if out:
                    sock.sendall(b"".join(out))
        finally:
            res.elapsed_s = time.perf_counter() - t0
        return res
