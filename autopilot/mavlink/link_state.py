"""The per-link state of the MAVLink endpoint (PX4 ``mavlink_main.cpp``, one ``Mavlink`` instance).

:class:`LinkState` pairs one :class:`~quadsil.autopilot.mavlink.udp_link.UdpLink` with what PX4
keeps per instance: the link mode, each stream's interval and next due time (a heap of
``(due, msg_id)``; an entry whose due differs from ``next_due`` is stale), the queue of a
parameter list being sent, and the content last sent of each ON_CHANGE stream.
"""

from __future__ import annotations

import heapq
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.streams import DEFAULT_RATES_HZ, LinkMode
from quadsil.autopilot.mavlink.udp_link import UdpLink

#: The component id the autopilot sends from and answers to.
COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
#: HEARTBEAT on every link at 1 Hz (PX4 ``streams/HEARTBEAT.hpp``).
HEARTBEAT_INTERVAL_USEC = 1_000_000


@dataclass
class LinkState:
    """One UDP link plus its PX4 link state (stream intervals, parameter list queue)."""

    link: UdpLink
    mode: LinkMode
    intervals_usec: dict[int, int] = field(default_factory=dict)  # -1 disabled
    next_due: dict[int, int] = field(default_factory=dict)
    param_queue: deque[int] = field(default_factory=deque)  # -1 = _HASH_CHECK
    next_heartbeat_usec: int = 0
    #: (due, msg_id) of every enabled stream; an entry whose due differs from
    #: next_due[msg_id] is stale (the interval changed) and is dropped when popped
    schedule: list[tuple[int, int]] = field(default_factory=list)
    #: the content last sent of each ON_CHANGE stream on this link
    on_change_sent: dict[int, tuple] = field(default_factory=dict)

    def send(self, msg: Any) -> None:
        self.link.send(msg)

    def default_interval_usec(self, msg_id: int) -> int:
        hz = DEFAULT_RATES_HZ[self.mode].get(msg_id, 0.0)
        return int(round(1e6 / hz)) if hz > 0 else -1

    def reset_streams(self, now_usec: int) -> None:
        self.intervals_usec = {
            m: self.default_interval_usec(m) for m in DEFAULT_RATES_HZ[self.mode]
        }
        # spread first sends over one interval so that streams do not all fire in one step
        self.next_due = {
            m: now_usec + (i * 997) % max(iv, 1)
            for i, (m, iv) in enumerate(self.intervals_usec.items())
            if iv > 0
        }
        self.schedule = [(due, m) for m, due in self.next_due.items()]
        heapq.heapify(self.schedule)
        self.on_change_sent.clear()  # a (re)started link gets them once more

    def reschedule(self, msg_id: int, due: int) -> None:
        self.next_due[msg_id] = due
        heapq.heappush(self.schedule, (due, msg_id))
