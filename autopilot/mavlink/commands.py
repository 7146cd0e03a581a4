"""COMMAND_LONG / COMMAND_INT / SET_MODE of the embedded autopilot (PX4 ``mavlink_receiver.cpp``).

:class:`CommandHandler` checks the target as PX4 does, reads NaN params as "not given"
(COMMAND_INT: x = y = INT32_MAX), converts relative-altitude frames to AMSL, hands arm,
mode, takeoff, land, RTL, mission start/current and reposition to the flight core and answers
every command with one COMMAND_ACK (the core's result and reason). It also serves
SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, AUTOPILOT_VERSION (command 520) and
GET_HOME_POSITION. SET_MODE and DO_SET_MODE are decoded to PX4 custom modes as PX4
``Commander.cpp`` does (:func:`decode_px4_mode`). Anything else, REQUEST_PROTOCOL_VERSION
included (pymavlink's bundled dialect has no PROTOCOL_VERSION), is answered UNSUPPORTED.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.link_state import (
    COMPONENT_ID,
    HEARTBEAT_INTERVAL_USEC,
    LinkState,
)
from quadsil.autopilot.mavlink.streams import MSG_ID
from quadsil.autopilot.mavlink.udp_link import Address
from quadsil.bridge.mavlink.px4_enums import (
    MavResult,
    Px4Mode,
)

if TYPE_CHECKING:
    from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint

M = mavlink2

ARM_FORCE_MAGIC = 21196
INT32_MAX = 2**31 - 1
NAN_AS_INT = 0x7FF80000

#: COMMAND_INT frames whose z is relative to home (GLOBAL_RELATIVE_ALT and its _INT twin).
#: common.xml: COMMAND_INT.z is "relative or absolute, depending on frame"; the core's
#: command methods take AMSL. (Whether PX4 itself converts here was not confirmed; MAVSDK
#: and QGC send AMSL in MAV_FRAME_GLOBAL(_INT), which is unaffected.)
_RELATIVE_ALT_FRAMES = (3, 6)

_PX4_MAIN_MODES = {1, 2, 3, 4, 5, 6, 7}
_PX4_AUTO_SUBS = {2, 3, 4, 5, 6, 8, 9}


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


class CommandHandler:
    """The command side of one :class:`MavlinkEndpoint` (its core, links and streams)."""

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep

    def on_command_long(self, ls: LinkState, addr: Address, msg: Any) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
        if not self._target_ok(msg.command, msg.target_system, msg.target_component):
            return
        if abs(p[4] - INT32_MAX) < 1.0 and abs(p[5] - INT32_MAX) < 1.0:
            self.ack(ls, msg, msg.command, MavResult.DENIED)  # INT32_MAX meant as "unset"
            return
        self._command(ls, msg, int(msg.command), p, None)

    def on_command_int(self, ls: LinkState, addr: Address, msg: Any) -> None:
        if not self._target_ok(msg.command, msg.target_system, msg.target_component):
            return
        if msg.x == NAN_AS_INT and msg.y == NAN_AS_INT:
            self.ack(ls, msg, msg.command, MavResult.DENIED)
            return
        if msg.x == INT32_MAX and msg.y == INT32_MAX:
            x = y = math.nan
        else:
            x, y = msg.x / 1e7, msg.y / 1e7
        z = float(msg.z)
        if msg.frame in _RELATIVE_ALT_FRAMES and math.isfinite(z):
            snap = self.ep.snapshot()  # relative altitude -> AMSL, as the command params expect
            if not snap.home_valid:
                self.ack(ls, msg, msg.command, MavResult.DENIED, "No home for relative altitude")
                return
            z += snap.home_alt_amsl_m
        p = [msg.param1, msg.param2, msg.param3, msg.param4, x, y, z]
        self._command(ls, msg, int(msg.command), p, int(msg.frame))

    def _target_ok(self, command: int, target_system: int, target_component: int) -> bool:
        system_id = self.ep.system_id
        if command in (
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            M.MAV_CMD_REQUEST_PROTOCOL_VERSION,
        ):
            return target_system in (0, system_id)
        return target_system == system_id and target_component in (COMPONENT_ID, 0)

    def ack(self, ls: LinkState, req: Any, command: int, result: int, reason: str = "") -> None:
        """COMMAND_ACK ``result`` to the sender of ``req``; ``reason`` also as a STATUSTEXT."""
        ls.send(
            M.MAVLink_command_ack_message(
                command & 0xFFFF, int(result), 0, 0, req.get_srcSystem(), req.get_srcComponent()
            )
        )
        if reason:
            severity = (
                M.MAV_SEVERITY_INFO if result == MavResult.ACCEPTED else M.MAV_SEVERITY_CRITICAL
            )
            self.ep.statustext(severity, reason)

    def _core_result(self, ls: LinkState, req: Any, command: int, res: tuple[Any, str]) -> None:
        result, reason = res
        self.ep.forget_poll_state()  # the core's state may have changed
        self.ack(ls, req, command, int(result), reason)

    def _command(
        self, ls: LinkState, req: Any, command: int, p: list[float], frame: int | None
    ) -> None:
        C = M
        ep = self.ep
        core = ep.core
        if command == C.MAV_CMD_COMPONENT_ARM_DISARM:
            if not _given(p[0]) or round(p[0]) not in (0, 1):
                self.ack(ls, req, command, MavResult.DENIED, "Unsupported ARM_DISARM param")
                return
            force = _given(p[1]) and round(p[1]) == ARM_FORCE_MAGIC
            self._core_result(ls, req, command, core.arm(round(p[0]) == 1, force))
        elif command == C.MAV_CMD_DO_SET_MODE:
            self._set_mode(ls, req, p[0], p[1], p[2])
        elif command == C.MAV_CMD_NAV_TAKEOFF:
            alt = p[6] if _given(p[6]) else None
            self._core_result(ls, req, command, core.takeoff(alt))
        elif command == C.MAV_CMD_NAV_LAND:
            self._core_result(ls, req, command, core.land())
        elif command == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._core_result(ls, req, command, core.return_to_launch())
        elif command == C.MAV_CMD_MISSION_START:
            first = int(p[0]) if _given(p[0]) and 0 <= p[0] < 65536 else -1
            res = core.mission_start(first)
            if res[0] == MavResult.ACCEPTED:
                ep.mission_restarted()
            self._core_result(ls, req, command, res)
        elif command == C.MAV_CMD_DO_REPOSITION:
            self._reposition(ls, req, command, p)
        elif command == C.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = _given(p[0]) and 0 <= p[0] < 65536 and core.set_mission_current(int(p[0]))
            self.ack(ls, req, command, MavResult.ACCEPTED if ok else MavResult.DENIED)
            if ok:
                ep.on_mission_current_changed()
        elif command == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = (
                _given(p[0])
                and _given(p[1])
                and 0 <= p[0] < 2**24
                and ep.set_message_interval(ls, int(p[0]), int(max(min(p[1], 2**31 - 1), -1)))
            )
            self.ack(ls, req, command, MavResult.ACCEPTED if ok else MavResult.FAILED)
        elif command == C.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not (_given(p[0]) and 0 <= p[0] < 2**24):
                self.ack(ls, req, command, MavResult.DENIED)
                return
            msg_id = int(p[0])
            interval = ls.intervals_usec.get(msg_id, -1) if ep.streamable(msg_id) else 0
            if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                interval = HEARTBEAT_INTERVAL_USEC
            ls.send(M.MAVLink_message_interval_message(msg_id, interval))
            self.ack(ls, req, command, MavResult.ACCEPTED)
        elif command == C.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0]) if _given(p[0]) and 0 <= p[0] < 2**24 else -1
            self.ack(ls, req, command, self._emit_once(ls, msg_id))
        elif command == C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            ls.send(ep.streams.autopilot_version())
            self.ack(ls, req, command, MavResult.ACCEPTED)
        elif command == C.MAV_CMD_GET_HOME_POSITION:
            self.ack(ls, req, command, self._emit_once(ls, MSG_ID["HOME_POSITION"]))
        else:
            # includes REQUEST_PROTOCOL_VERSION: the bundled dialect has no PROTOCOL_VERSION
            self.ack(ls, req, command, MavResult.UNSUPPORTED)

    def _emit_once(self, ls: LinkState, msg_id: int) -> MavResult:
        """REQUEST_MESSAGE: send one ``msg_id`` now on this link; DENIED if nothing to send."""
        ep = self.ep
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            ls.send(ep.streams.autopilot_version())
            return MavResult.ACCEPTED
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            ls.send(ep.streams.heartbeat(ep.snapshot(), ep.params.get_int("MAV_TYPE")))
            return MavResult.ACCEPTED
        if not ep.streamable(msg_id):
            return MavResult.DENIED
        msg = ep.build_stream(msg_id)
        if msg is None:
            return MavResult.DENIED
        ep.send_message(ls, msg_id, msg)
        return MavResult.ACCEPTED

    def _set_mode(self, ls: LinkState, req: Any, p1: float, p2: float, p3: float) -> None:
        command = M.MAV_CMD_DO_SET_MODE
        if not _given(p1) or not (0 <= p1 < 256):
            self.ack(ls, req, command, MavResult.DENIED)
            return
        main = int(p2) if _given(p2) and 0 <= p2 < 256 else 0
        sub = int(p3) if _given(p3) and 0 <= p3 < 256 else 0
        custom = decode_px4_mode(int(p1), main, sub)
        if custom is None:
            self.ack(
                ls, req, command, MavResult.TEMPORARILY_REJECTED,
                "Unsupported auto mode" if main == 4 else f"Unsupported mode {main}",
            )  # fmt: skip
            return
        self._core_result(ls, req, command, self.ep.core.set_mode(custom))

    def on_set_mode(self, ls: LinkState, addr: Address, msg: Any) -> None:
        # SET_MODE (11) is converted into DO_SET_MODE (mavlink_receiver.cpp)
        if msg.target_system != self.ep.system_id:
            return
        custom = int(msg.custom_mode)
        self._set_mode(ls, msg, float(msg.base_mode), (custom >> 16) & 0xFF, (custom >> 24) & 0xFF)

    def _reposition(self, ls: LinkState, req: Any, command: int, p: list[float]) -> None:
        snap = self.ep.snapshot()
        lat = p[4] if _given(p[4]) else snap.lat_deg
        lon = p[5] if _given(p[5]) else snap.lon_deg
        alt = p[6] if _given(p[6]) else snap.alt_amsl_m
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and -1000.0 < alt < 100000.0):
            self.ack(ls, req, command, MavResult.DENIED, "Reposition: position out of range")
            return
        self._core_result(ls, req, command, self.ep.core.reposition(lat, lon, alt))
