"""The MAVLink parameter protocol of the embedded autopilot (PX4 ``mavlink_parameters.cpp``).

:class:`ParameterProtocol` answers PARAM_REQUEST_LIST (queued per link, sent
:data:`PARAMS_PER_POLL` a poll, led by the ``_HASH_CHECK`` value when MAV_HASH_CHK_EN is set),
PARAM_REQUEST_READ (by index or name) and PARAM_SET over a
:class:`~quadsil.autopilot.flight.params.ParamStore`, echoing a PARAM_VALUE on every link as
PX4 does. A PARAM_SET of ``_HASH_CHECK`` stops the list; INT32 values sent as REAL32 (a C cast)
are taken as numbers. Values outside the ranges of :mod:`quadsil.autopilot.flight.params` are
refused with a STATUSTEXT (PX4 accepts them).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.core_api import AutopilotCore
from quadsil.autopilot.flight.params import (
    HASH_CHECK_NAME,
    ParamStore,
    ParamType,
    decode_wire,
    encode_wire,
)
from quadsil.autopilot.mavlink.link_state import COMPONENT_ID, LinkState
from quadsil.autopilot.mavlink.udp_link import Address

log = logging.getLogger(__name__)
M = mavlink2

PARAMS_PER_POLL = 5  # PX4 sends 5 parameters per receive-loop tick on UDP


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.split(b"\0", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0]


class ParameterProtocol:
    """PARAM_* requests of one autopilot instance, answered from ``params``."""

    def __init__(
        self,
        core: AutopilotCore,
        params: ParamStore,
        system_id: int,
        links: Sequence[LinkState],
        statustext: Callable[[int, str], None],
    ) -> None:
        self.core = core
        self.params = params
        self.system_id = system_id
        self.links = links
        self.statustext = statustext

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

    def _target_ok(self, msg: Any) -> bool:
        return msg.target_system == self.system_id and msg.target_component in (COMPONENT_ID, 0)

    def on_request_list(self, ls: LinkState, addr: Address, msg: Any) -> None:
        if not self._target_ok(msg):
            return
        ls.param_queue.clear()
        if self.params.get_int("MAV_HASH_CHK_EN"):
            ls.param_queue.append(-1)
        ls.param_queue.extend(range(len(self.params)))

    def send_queued(self, ls: LinkState) -> None:
        """Send the next :data:`PARAMS_PER_POLL` values of a list being sent on ``ls``."""
        for _ in range(min(PARAMS_PER_POLL, len(ls.param_queue))):
            ls.send(self._param_value(ls.param_queue.popleft()))

    def on_request_read(self, ls: LinkState, addr: Address, msg: Any) -> None:
        if not self._target_ok(msg):
            return
        name = _param_name(msg.param_id)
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

    def on_set(self, ls: LinkState, addr: Address, msg: Any) -> None:
        if not self._target_ok(msg):
            return
        name = _param_name(msg.param_id)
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
