"""The MAVLink mission protocol of the embedded autopilot (PX4 ``mavlink_mission.cpp``).

Upload: MISSION_COUNT -> we request every item with MISSION_REQUEST_INT (or MISSION_REQUEST
after a client answered UNSUPPORTED), re-requesting after ``RETRY_USEC`` of autopilot time
without an answer, and finish with MISSION_ACK. Download: MISSION_REQUEST_LIST -> MISSION_COUNT
-> the client requests each item (INT or float, answered in kind) -> client's MISSION_ACK.
MISSION_CLEAR_ALL clears one type (or all, type 255). Mission types 0 (mission, stored in the
flight core), 1 (fence) and 2 (rally, both kept here). One transfer at a time: a second one on
another link gets MISSION_ACK ERROR, as in PX4. Requests for anything
other than the expected item or the one before it abort the download with MISSION_ACK ERROR.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.core_api import (
    AutopilotCore,
    MissionItem,
)

log = logging.getLogger(__name__)
M = mavlink2

#: PX4 ``MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT`` (250 ms) and protocol timeout (5 s).
RETRY_USEC = 250_000
TIMEOUT_USEC = 5_000_000
MAX_ITEMS = {0: 1000, 1: 64, 2: 16}
MISSION_TYPES = (0, 1, 2)
_GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}  # terrain frames: the core flies them as relative
#: PX4 accepts the global frames and MAV_FRAME_MISSION; the embedded core also flies
#: MAV_FRAME_LOCAL_NED items (x, y in metres * 1e4), so they are accepted too.
_SUPPORTED_FRAMES = _GLOBAL_FRAMES | {M.MAV_FRAME_MISSION, M.MAV_FRAME_LOCAL_NED}
#: Commands PX4 accepts in MAV_FRAME_MISSION (mavlink_mission.cpp parse_mavlink_mission_item).
_MISSION_FRAME_COMMANDS = {
    16, 17, 18, 19, 20, 21, 22, 31, 93, 112, 177, 178, 179, 181, 183, 189, 195, 196, 197,
    198, 200, 201, 202, 203, 204, 205, 206, 214, 1000, 1001, 2000, 2001, 2003, 2004, 2500,
    2501, 3000, 5001, 5002, 5003, 5004, 5100,
}  # fmt: skip


class _Dir(enum.Enum):
    UPLOAD = "upload"
    DOWNLOAD = "download"


@dataclass
class _Transfer:
    direction: _Dir
    link: Any  # the endpoint's per-link state (has .send(msg))
    addr: tuple[str, int]
    sysid: int
    compid: int
    mission_type: int
    count: int
    next_seq: int = 0
    use_int: bool = True
    items: list[MissionItem] = field(default_factory=list)
    last_activity_usec: int = 0
    last_request_usec: int = 0


def _global(frame: int) -> bool:
    return frame in _GLOBAL_FRAMES


class MissionProtocol:
    """Mission upload/download/clear/set-current for all links of one autopilot."""

    def __init__(
        self,
        core: AutopilotCore,
        statustext: Callable[[int, str], None],
        system_id: int,
        component_id: int = 1,
    ) -> None:
        self.core = core
        self._statustext = statustext
        self.system_id = system_id
        self.component_id = component_id
        self._stored: dict[int, list[MissionItem]] = {1: [], 2: []}
        self._transfer: _Transfer | None = None
        self.on_current_changed: Callable[[], None] | None = None
        self.on_mission_stored: Callable[[], None] | None = None

    # ------------------------------------------------------------------ storage
    def items(self, mission_type: int) -> list[MissionItem]:
        if mission_type == 0:
            return list(self.core.mission_items())
        return list(self._stored.get(mission_type, []))

    def _store(self, mission_type: int, items: list[MissionItem]) -> None:
        if mission_type == 0:
            self.core.set_mission(items)
            if self.on_mission_stored is not None:
                self.on_mission_stored()
        else:
            self._stored[mission_type] = items

    # ------------------------------------------------------------------ helpers
    def _target_ok(self, msg: Any) -> bool:
        return msg.target_system == self.system_id and msg.target_component in (
            self.component_id,
            M.MAV_COMP_ID_MISSIONPLANNER,
            0,
        )

    def _ack(self, link: Any, msg: Any, result: int, mission_type: int) -> None:
        link.send(
            M.MAVLink_mission_ack_message(
                msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type & 0xFF
            )
        )

    def _busy_elsewhere(self, link: Any, addr: tuple[str, int]) -> bool:
        t = self._transfer
        return t is not None and (t.link is not link or t.addr != addr)

    def _may_start(self, link: Any, addr: tuple[str, int], msg: Any) -> bool:
        """Whether a transfer of ``msg.mission_type`` may start; if not, MISSION_ACK says why
        (UNSUPPORTED type, or ERROR while another link or client has one under way)."""
        mission_type = msg.mission_type
        if mission_type not in MISSION_TYPES:
            self._ack(link, msg, M.MAV_MISSION_UNSUPPORTED, mission_type)
            return False
        if self._busy_elsewhere(link, addr):
            self._ack(link, msg, M.MAV_MISSION_ERROR, mission_type)
            return False
        return True

    def _request(self, t: _Transfer, now_usec: int) -> None:
        cls = (
            M.MAVLink_mission_request_int_message
            if t.use_int
            else M.MAVLink_mission_request_message
        )
        t.link.send(cls(t.sysid, t.compid, t.next_seq, t.mission_type))
        t.last_request_usec = now_usec

    # ------------------------------------------------------------------ dispatch
    def handle(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> bool:
        """Handle one mission message; False if ``msg`` is not a mission-protocol message."""
        mtype = msg.get_type()
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear_all,
            "MISSION_SET_CURRENT": self._on_set_current,
        }.get(mtype)
        if handler is None:
            return False
        if not self._target_ok(msg):
            return True
        handler(link, addr, msg, now_usec)
        return True

    def clock_reset(self, now_usec: int) -> None:
        """The autopilot clock jumped back: restart a running transfer's timers."""
        if self._transfer is not None:
            self._transfer.last_activity_usec = now_usec
            self._transfer.last_request_usec = now_usec

    def poll(self, now_usec: int) -> None:
        """Retransmit item requests and drop stalled transfers (autopilot time)."""
        t = self._transfer
        if t is None:
            return
        if now_usec - t.last_activity_usec > TIMEOUT_USEC:
            log.warning(
                "mission %s timed out at item %d/%d", t.direction.value, t.next_seq, t.count
            )
            self._statustext(M.MAV_SEVERITY_WARNING, f"Mission {t.direction.value} timed out")
            self._transfer = None
            return
        if t.direction == _Dir.UPLOAD and now_usec - t.last_request_usec >= RETRY_USEC:
            self._request(t, now_usec)

    # ------------------------------------------------------------------ upload
    def _on_count(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> None:
        mission_type = msg.mission_type
        if not self._may_start(link, addr, msg):
            return
        if msg.count > MAX_ITEMS[mission_type]:
            self._transfer = None
            self._ack(link, msg, M.MAV_MISSION_NO_SPACE, mission_type)
            return
        if msg.count == 0:
            self._transfer = None
            self._store(mission_type, [])
            self._ack(link, msg, M.MAV_MISSION_ACCEPTED, mission_type)
            return
        self._transfer = _Transfer(
            _Dir.UPLOAD, link, addr, msg.get_srcSystem(), msg.get_srcComponent(),
            mission_type, msg.count, last_activity_usec=now_usec,
        )  # fmt: skip
        self._request(self._transfer, now_usec)

    def _on_item(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> None:
        t = self._transfer
        if t is None or t.direction != _Dir.UPLOAD or t.link is not link or t.addr != addr:
            # PX4 ignores items outside an upload (no ACK, a message in verbose mode)
            return
        if msg.mission_type != t.mission_type:
            self._ack(link, msg, M.MAV_MISSION_ERROR, t.mission_type)
            self._transfer = None
            return
        if msg.seq < t.next_seq:
            return  # a duplicate of an item we already have
        if msg.seq > t.next_seq:
            self._ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE, t.mission_type)
            return
        item, error = self._parse_item(msg)
        if item is None:
            self._ack(link, msg, error, t.mission_type)
            self._statustext(M.MAV_SEVERITY_CRITICAL, f"Mission item {msg.seq} rejected")
            self._transfer = None
            return
        t.items.append(item)
        t.next_seq += 1
        t.last_activity_usec = now_usec
        if t.next_seq < t.count:
            self._request(t, now_usec)
            return
        self._transfer = None
        self._store(t.mission_type, t.items)
        self._ack(link, msg, M.MAV_MISSION_ACCEPTED, t.mission_type)
        log.info("mission type %d uploaded: %d items", t.mission_type, len(t.items))

    def _parse_item(self, msg: Any) -> tuple[MissionItem | None, int]:
        frame, command = msg.frame, msg.command
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        if frame not in _SUPPORTED_FRAMES:
            return None, M.MAV_MISSION_UNSUPPORTED_FRAME
        if frame == M.MAV_FRAME_MISSION and command not in _MISSION_FRAME_COMMANDS:
            return None, M.MAV_MISSION_UNSUPPORTED
        if not math.isfinite(msg.z) and _global(frame):
            return None, M.MAV_MISSION_INVALID_PARAM7
        if msg.get_type() == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        else:
            fx, fy = float(msg.x), float(msg.y)
            if not (math.isfinite(fx) and math.isfinite(fy)):
                return None, M.MAV_MISSION_INVALID_PARAM5_X
            scale = 1e7 if _global(frame) else 1e4
            lim = 2**31 - 1
            x = int(round(min(max(fx * scale, -lim), lim)))
            y = int(round(min(max(fy * scale, -lim), lim)))
        if _global(frame) and (abs(x) > 900_000_000 or abs(y) > 1_800_000_000):
            return None, M.MAV_MISSION_INVALID_PARAM5_X
        return (
            MissionItem(
                seq=msg.seq, frame=frame, command=command, current=msg.current,
                autocontinue=msg.autocontinue, param1=params[0], param2=params[1],
                param3=params[2], param4=params[3], x=x, y=y, z=float(msg.z),
                mission_type=msg.mission_type,
            ),
            M.MAV_MISSION_ACCEPTED,
        )  # fmt: skip

    # ------------------------------------------------------------------ download
    def _on_request_list(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> None:
        mission_type = msg.mission_type
        if not self._may_start(link, addr, msg):
            return
        items = self.items(mission_type)
        link.send(
            M.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), len(items), mission_type
            )
        )
        self._transfer = None
        if items:
            self._transfer = _Transfer(
                _Dir.DOWNLOAD, link, addr, msg.get_srcSystem(), msg.get_srcComponent(),
                mission_type, len(items), items=items, last_activity_usec=now_usec,
            )  # fmt: skip

    def _on_request(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> None:
        t = self._transfer
        use_int = msg.get_type() == "MISSION_REQUEST_INT"
        if t is None or t.direction != _Dir.DOWNLOAD or t.link is not link or t.addr != addr:
            # Not in a download: answer a valid request anyway (lenient; PX4 logs "busy")
            items = self.items(msg.mission_type) if msg.mission_type in MISSION_TYPES else []
            if 0 <= msg.seq < len(items) and t is None:
                link.send(self._item_message(msg, items[msg.seq], use_int))
            else:
                self._ack(link, msg, M.MAV_MISSION_ERROR, msg.mission_type)
            return
        if (
            msg.mission_type != t.mission_type
            or not (msg.seq == t.next_seq or msg.seq == t.next_seq - 1)
            or msg.seq >= t.count
        ):
            self._ack(link, msg, M.MAV_MISSION_ERROR, t.mission_type)
            self._transfer = None
            return
        link.send(self._item_message(msg, t.items[msg.seq], use_int))
        t.next_seq = msg.seq + 1
        t.last_activity_usec = now_usec

    def _item_message(self, req: Any, it: MissionItem, use_int: bool) -> Any:
        current = 0
        if it.mission_type == 0:
            current = 1 if it.seq == self.core.snapshot().mission_seq else 0
        sysid, compid = req.get_srcSystem(), req.get_srcComponent()
        if use_int:
            return M.MAVLink_mission_item_int_message(
                sysid, compid, it.seq, it.frame, it.command, current, it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type,
            )  # fmt: skip
        scale = 1e-7 if _global(it.frame) else 1e-4
        return M.MAVLink_mission_item_message(
            sysid, compid, it.seq, it.frame, it.command, current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x * scale, it.y * scale, it.z,
            it.mission_type,
        )  # fmt: skip

    # ------------------------------------------------------------------ other
    def _on_ack(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> None:
        t = self._transfer
        if t is None or t.link is not link or t.addr != addr:
            return
        if t.direction == _Dir.DOWNLOAD:
            self._transfer = None  # the client is done (or gave up)
        elif msg.type == M.MAV_MISSION_UNSUPPORTED:
            t.use_int = not t.use_int  # PX4 toggles between int and float requests
            self._request(t, now_usec)
        else:
            log.info("mission upload ended by client ack %d", msg.type)
            self._transfer = None

    def _on_clear_all(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> None:
        mission_type = msg.mission_type
        if self._busy_elsewhere(link, addr):
            self._ack(link, msg, M.MAV_MISSION_ERROR, mission_type)
            return
        if mission_type == M.MAV_MISSION_TYPE_ALL:
            for mt in MISSION_TYPES:
                self._store(mt, [])
        elif mission_type in MISSION_TYPES:
            self._store(mission_type, [])
        else:
            self._ack(link, msg, M.MAV_MISSION_UNSUPPORTED, mission_type)
            return
        self._transfer = None
        self._ack(link, msg, M.MAV_MISSION_ACCEPTED, mission_type)

    def _on_set_current(self, link: Any, addr: tuple[str, int], msg: Any, now_usec: int) -> None:
        if self.core.set_mission_current(int(msg.seq)):
            if self.on_current_changed is not None:
                self.on_current_changed()
        else:
            self._statustext(M.MAV_SEVERITY_ERROR, f"WPM: set current {msg.seq} out of bounds")
            self._ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE, 0)
