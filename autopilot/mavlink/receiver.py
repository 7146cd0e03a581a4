"""Dispatch of incoming MAVLink messages of the embedded autopilot (PX4 ``mavlink_receiver.cpp``).

:class:`Receiver` drops the autopilot's own messages echoed back, hands each message to its
handler (commands, parameters, offboard setpoints, FTP; the mission protocol takes the rest)
and answers TIMESYNC requests with the autopilot time in ns (PX4 ``mavlink_timesync.cpp``) and
PINGs to every system with their echo (PX4 ``handle_message_ping``). A
handler that raises on malformed field values is counted and logged (rate-limited) and never
stops the autopilot; a command still gets a COMMAND_ACK FAILED.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.commands import CommandHandler
from quadsil.autopilot.mavlink.ftp import answer_ftp
from quadsil.autopilot.mavlink.link_state import COMPONENT_ID, LinkState
from quadsil.autopilot.mavlink.udp_link import Address
from quadsil.bridge.mavlink.px4_enums import MavResult

if TYPE_CHECKING:
    from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint

log = logging.getLogger(__name__)
M = mavlink2

Handler = Callable[[LinkState, Address, Any], None]


class Receiver:
    """Routes each message received on a link of ``ep`` to its handler."""

    def __init__(self, ep: MavlinkEndpoint, commands: CommandHandler) -> None:
        self.ep = ep
        self.commands = commands
        self.handler_errors = 0
        self._handlers: dict[str, Handler] = {
            "HEARTBEAT": self._on_ignore,
            "COMMAND_LONG": commands.on_command_long,
            "COMMAND_INT": commands.on_command_int,
            "SET_MODE": commands.on_set_mode,
            "PARAM_REQUEST_LIST": ep.parameters.on_request_list,
            "PARAM_REQUEST_READ": ep.parameters.on_request_read,
            "PARAM_SET": ep.parameters.on_set,
            "SET_ATTITUDE_TARGET": ep.offboard.on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": ep.offboard.on_set_position_target_local_ned,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
        }

    def dispatch(self, ls: LinkState, addr: Address, msg: Any) -> None:
        """Handle one message received on ``ls`` from ``addr``; never raises."""
        ep = self.ep
        if msg.get_srcSystem() == ep.system_id and msg.get_srcComponent() == COMPONENT_ID:
            return  # our own messages echoed back (PX4 drops them too)
        mtype = msg.get_type()
        try:
            handler = self._handlers.get(mtype)
            if handler is not None:
                handler(ls, addr, msg)
            else:
                ep.missions.handle(ls, addr, msg, ep.now_usec)
        except Exception as exc:  # malformed field values must not stop the autopilot
            self.handler_errors += 1
            if self.handler_errors <= 10 or self.handler_errors % 1000 == 0:
                log.warning("error handling %s from %s:%d: %r", mtype, addr[0], addr[1], exc)
            if mtype in ("COMMAND_LONG", "COMMAND_INT"):
                with contextlib.suppress(Exception):  # the client gets an answer anyway
                    self.commands.ack(ls, msg, int(msg.command), MavResult.FAILED)

    def _on_ignore(self, ls: LinkState, addr: Address, msg: Any) -> None:
        pass

    def _on_ftp(self, ls: LinkState, addr: Address, msg: Any) -> None:
        answer_ftp(ls, msg, self.ep.system_id)

    def _on_ping(self, ls: LinkState, addr: Address, msg: Any) -> None:
        """A PING to every system (target 0/0) is echoed to its sender with its time and
        sequence, as PX4's ``handle_message_ping`` does; a lockstep participant's proof
        (docs/lockstep-participants.md)."""
        if msg.target_system == 0 and msg.target_component == 0:
            ls.send(M.MAVLink_ping_message(int(msg.time_usec), int(msg.seq),
                                           msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_timesync(self, ls: LinkState, addr: Address, msg: Any) -> None:
        if msg.tc1 == 0:  # a request: answer with our time in ns (mavlink_timesync.cpp)
            ls.send(M.MAVLink_timesync_message(self.ep.now_usec * 1000, msg.ts1))
