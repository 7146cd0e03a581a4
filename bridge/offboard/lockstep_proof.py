"""The offboard node as a lockstep participant: a PING after each answer proves it is in PX4.

PX4's MAVLink receiver (src/modules/mavlink/mavlink_receiver.cpp) handles the messages of one
link in the order they arrive, in one thread, and answers a PING addressed to system 0,
component 0 from that thread at once (``handle_message_ping``). So a PING sent after the
setpoint (and the commands) answering the sample stamped T, carrying T, comes back only once
PX4 has taken all of them in: SET_ATTITUDE_TARGET is published to ``vehicle_attitude_setpoint``
while it is handled. The echo tells the vehicle that the sample is answered
(:class:`~quadsil.bridge.simulator_link.lockstep_participant.LockstepParticipant`). In release
mode the answer leaves only while the vehicle holds for it, between two of PX4's steps, so it
reaches PX4 at the same step at any speed; docs/lockstep-participants.md.

The proof does not care how messages leave: the node holds and transmits frames (bytes), a
MAVSDK script (missions/scripts/mavsdk_lockstep_circle.py) the calls that send them; ``mav``
is anything with pymavlink's ``ping_send``. Echoes of PINGs it did not send (MAVSDK pings
the autopilot by itself) are ignored.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.lockstep_participant import LockstepParticipant


class PingProof:
    """After each answered sample, a PING; its echo makes the sample answered. With a
    participant in release mode, what answers a sample is held (:meth:`begin`, :meth:`hold`)
    and goes out, PING last, when the vehicle releases it (:meth:`sent`)."""

    def __init__(self, participant: LockstepParticipant, system_id: int,
                 component_id: int, transmit: Callable[[Any], None]) -> None:
        self.participant = participant
        self.system_id = system_id
        self.component_id = component_id
        self.transmit = transmit
        self.seq = 0
        self.echoes = 0
        self._pending: list | None = None
        self._pinged: set[int] = set()  # sample times of PINGs sent and not yet echoed

    def begin(self, time_usec: int) -> None:
        """The sample stamped ``time_usec`` arrived and its answer starts: hold what is sent
        until :meth:`sent` (release mode)."""
        self.participant.seen(time_usec)
        if self.participant.releasing:
            self._pending = []

    def hold(self, buf: Any) -> bool:
        """Keep ``buf`` (what ``transmit`` takes) for the release; False when it should go
        out now."""
        if self._pending is None:
            return False
        self._pending.append(buf)
        return True

    def sent(self, mav: mavlink2.MAVLink, time_usec: int) -> None:
        """Everything answering the sample stamped ``time_usec`` has been sent on ``mav``:
        the PING follows, and in release mode all of it leaves at the vehicle's release."""
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        self._pinged.add(int(time_usec))
        mav.ping_send(int(time_usec), self.seq, 0, 0)
        pending, self._pending = self._pending, None
        if pending is not None:
            self.participant.wait_release(int(time_usec))
            for buf in pending:  # in order: PX4's receiver takes them in order
                self.transmit(buf)

    def on_ping(self, msg) -> None:
        """A PING from the autopilot: the echo of ours makes its sample answered."""
        if msg.target_system != self.system_id or msg.target_component != self.component_id:
            return
        t = int(msg.time_usec)
        if t not in self._pinged:
            return  # not ours
        self._pinged = {p for p in self._pinged if p > t}  # this one and any older are done
        self.echoes += 1
        self.participant.answered(t)

    def close(self) -> None:
        self.participant.close()
