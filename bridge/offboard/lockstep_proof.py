"""The offboard node as a lockstep participant: a PING after each answer proves it is in PX4.

PX4's MAVLink receiver (src/modules/mavlink/mavlink_receiver.cpp) handles the messages of one
link in the order they arrive, in one thread, and answers a PING addressed to system 0,
component 0 from that thread at once (``handle_message_ping``). So a PING sent after the
setpoint (and the commands) answering the sample stamped T, carrying T, comes back only once
PX4 has taken all of them in: SET_ATTITUDE_TARGET is published to ``vehicle_attitude_setpoint``
while it is handled. The echo tells the vehicle that the sample is answered
(:class:`~quadsil.bridge.simulator_link.lockstep_participant.LockstepParticipant`);
docs/lockstep-participants.md.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.lockstep_participant import LockstepParticipant


class PingProof:
    """After each answered sample, a PING; its echo makes the sample answered."""

    def __init__(self, participant: LockstepParticipant, system_id: int,
                 component_id: int) -> None:
        self.participant = participant
        self.system_id = system_id
        self.component_id = component_id
        self.seq = 0
        self.echoes = 0

    def sent(self, mav: mavlink2.MAVLink, time_usec: int) -> None:
        """Everything answering the sample stamped ``time_usec`` has gone out on ``mav``."""
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        mav.ping_send(int(time_usec), self.seq, 0, 0)

    def on_ping(self, msg) -> None:
        """A PING from the autopilot: the echo of ours makes its sample answered."""
        if msg.target_system == self.system_id and msg.target_component == self.component_id:
            self.echoes += 1
            self.participant.answered(int(msg.time_usec))

    def close(self) -> None:
        self.participant.close()
