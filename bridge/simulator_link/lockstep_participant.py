"""A lockstep participant: a program the lockstep waits for before it moves the clock on.

A participant (the offboard node, a MAVSDK script, a Zenoh client) joins on the participant
port, UDP 127.0.0.1:4560+i, served by the lockstep's holder (the vehicle under PX4, the
embedded autopilot otherwise), and says, for each state sample, when its answer is inside the
autopilot. The holder then never steps to ``T + period + deadline`` or later (the vehicle: the
sensors stamped so) before the sample after T is answered, waiting at most ``timeout_s`` of
wall time, counted. JSON datagrams (docs/lockstep-participants.md):

    -> {"op": "join", "name": "offboard", "period_us": 8000, "deadline_us": 8000, "timeout_s": 1}
    <- {"op": "joined", "step_us": 4000, "time_usec": 15004000}
    -> {"op": "seen", "t": 15008000}              (joined with "seen_timeout_s": on receipt)
    -> {"op": "answered", "t": 15008000}          (the sample's time_usec)
    -> {"op": "leave"}
    <- {"op": "release", "t": 15016000}           (joined with "release": true: the vehicle
                                                   holds the sensors stamped t for an answer)
    <- {"op": "lapsed", "t": 15016000}            (release mode: it stepped on without it)

    with LockstepParticipant(instance=0, name="my-script") as p:
        p.answered(odometry.time_usec)   # joins once the samples' spacing is steady
"""

from __future__ import annotations

import json
import logging
import socket
import time

from quadsil.model.port_layout import hil_port

log = logging.getLogger(__name__)

DEFAULT_TIMEOUT_S = 1.0
#: Equal sample spacings in a row that make a participant's period (when not given).
STEADY = 4


def participant_port(instance: int) -> int:
    """The participant port (UDP) of ``instance``: the number of its HIL TCP port."""
    return hil_port(instance)


def encode(op: str, **fields: object) -> bytes:
    """One protocol datagram."""
    return json.dumps({"op": op, **fields}, separators=(",", ":")).encode()


def decode(data: bytes) -> dict | None:
    """A protocol datagram as a dict with a string ``op``, None if it is not one."""
    try:
        msg = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    if not isinstance(msg, dict) or not isinstance(msg.get("op"), str):
        return None
    return msg


class LockstepParticipant:
    """The client end: join, say which sample is answered, leave. ``port`` overrides
    :func:`participant_port` (a vehicle on ``--port``: the same number)."""

    def __init__(self, instance: int = 0, name: str = "participant", port: int | None = None,
                 timeout_s: float = DEFAULT_TIMEOUT_S, host: str = "127.0.0.1",
                 release: bool = False, seen_timeout_s: float | None = None) -> None:
        self.name = name
        self.timeout_s = timeout_s
        self.release = release  # answers go out only when the vehicle holds for them
        #: Says "seen" on each sample's receipt (:meth:`seen`); a sample not seen within this
        #: many wall seconds of the vehicle's hold counts as never sent (the autopilot skipped it)
        self.seen_timeout_s = seen_timeout_s
        self.address = (host, participant_port(instance) if port is None else port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.joined: dict | None = None
        self.outside = False  # the join went unanswered: not retried
        self.period_us = 0
        self.answers = 0  # answered samples told to the vehicle
        self.late_releases = 0  # releases waited for in vain (timeout_s)
        #: A release did not come: the vehicle stepped on without this participant (it does
        #: after timeout_s) and will hold for it again only after its next answer, which
        #: therefore goes out at once.
        self.lapsed = False
        self._last_t: int | None = None
        self._spacing = 0
        self._same = 0

    def join(self, period_us: int, deadline_us: int | None = None,
             wait_s: float = 2.0) -> dict | None:
        """Join with samples every ``period_us``, each answer due ``deadline_us`` (default: one
        period) after the next sample; the vehicle's reply, None (logged) when none came."""
        msg = encode("join", name=self.name, period_us=int(period_us),
                     deadline_us=int(deadline_us if deadline_us is not None else period_us),
                     timeout_s=self.timeout_s, release=self.release,
                     seen_timeout_s=self.seen_timeout_s)
        self.sock.settimeout(0.1)
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            self.sock.sendto(msg, self.address)
            try:
                data, _ = self.sock.recvfrom(4096)
            except (TimeoutError, BlockingIOError):
                continue
            reply = decode(data)
            if reply is not None and reply["op"] == "joined":
                self.joined, self.period_us = reply, int(period_us)
                log.info("lockstep participant %r joined the vehicle at %s:%d (period %d us)",
                         self.name, *self.address, period_us)
                return reply
        log.warning("no vehicle answered the lockstep join on udp %s:%d within %.1f s: "
                    "%r runs outside the lockstep", *self.address, wait_s, self.name)
        return None

    def answered(self, time_usec: int, period_us: int | None = None) -> None:
        """The answer to the sample stamped ``time_usec`` is inside the autopilot. Joins first
        if not joined, with ``period_us`` or else the spacing of the samples once it has been
        the same STEADY times in a row (and joins again when a new spacing is steady: a
        stream whose rate was just set starts at its old rate)."""
        if self.outside:
            return
        period = period_us or self._steady_spacing(time_usec)
        rejoin = period and (self.joined is None or period != self.period_us)
        if rejoin and self.join(period) is None:
            self.outside = True
            return
        if self.joined is not None:
            self.sock.sendto(encode("answered", t=int(time_usec)), self.address)
            self.answers += 1
            self.lapsed = False

    def seen(self, time_usec: int) -> None:
        """The sample stamped ``time_usec`` has arrived (with ``seen_timeout_s``)."""
        if self.seen_timeout_s is not None and self.joined is not None:
            self.sock.sendto(encode("seen", t=int(time_usec)), self.address)

    @property
    def releasing(self) -> bool:
        """The vehicle holds for this participant's answers, which wait for its release."""
        return self.release and self.joined is not None and self.answers > 0 and not self.lapsed

    def wait_release(self, time_usec: int) -> bool:
        """Release mode: wait until the vehicle holds for the answer to the sample stamped
        ``time_usec`` (a release stamped later than it), at most ``timeout_s``. Sending the
        answer then puts it into the autopilot between two of its steps, at the same step
        whatever the speed. False (counted) when no release came."""
        if not self.releasing:
            return True
        end = time.monotonic() + self.timeout_s
        while (left := end - time.monotonic()) > 0:
            self.sock.settimeout(left)
            try:
                data, _ = self.sock.recvfrom(4096)
            except (TimeoutError, BlockingIOError):
                break
            msg = decode(data)
            if msg is None:
                continue
            if msg["op"] == "release" and int(msg.get("t", 0)) > time_usec:
                if not self._lapsed_since():
                    return True
                break
            if msg["op"] == "lapsed":  # the vehicle stepped on without this participant
                break
        self.late_releases += 1
        self.lapsed = True
        log.warning("no lockstep release for the answer to t=%d us within %.2f s: sent at once "
                    "until the vehicle holds for this participant again", time_usec,
                    self.timeout_s)
        return False

    def _steady_spacing(self, time_usec: int) -> int:
        last, self._last_t = self._last_t, time_usec
        spacing = time_usec - last if last is not None else 0
        self._same = self._same + 1 if spacing == self._spacing else 1
        self._spacing = spacing
        return spacing if spacing > 0 and self._same >= STEADY else 0

    def _lapsed_since(self) -> bool:
        """A ``lapsed`` queued right behind a release: that release has run out (consumed);
        anything else stays queued for the next wait."""
        self.sock.setblocking(False)
        try:
            msg = decode(self.sock.recv(4096, socket.MSG_PEEK))
            if msg is None or msg["op"] != "lapsed":
                return False
            self.sock.recv(4096)
            return True
        except (BlockingIOError, InterruptedError):
            return False

    def leave(self) -> None:
        """Stop being waited for (also when the program ends: :meth:`close`)."""
        if self.joined is not None:
            self.joined = None
            try:
                self.sock.sendto(encode("leave"), self.address)
            except OSError as exc:
                log.debug("lockstep leave not sent: %s", exc)

    def close(self) -> None:
        self.leave()
        self.sock.close()

    def __enter__(self) -> LockstepParticipant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
