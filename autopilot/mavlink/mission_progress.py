"""MISSION_ITEM_REACHED and MISSION_CURRENT of the embedded autopilot (PX4 ``mavlink_mission.cpp``).

:class:`MissionProgress` sends MISSION_ITEM_REACHED for each item the flight core reports
reached (``pop_mission_reached``; a core without it: the mission sequence moving on in
AUTO_MISSION), repeated :data:`REACHED_REPEATS` more times at 1 Hz, and MISSION_CURRENT on
both links at once when the current item changes or the mission finishes. The mission counts
as finished when its last item was reached and nothing restarted it, unless the core reports
``extra["mission_finished"]`` itself.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.core_api import Snapshot
from quadsil.bridge.mavlink.px4_enums import Px4Mode

if TYPE_CHECKING:
    from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint

M = mavlink2

REACHED_REPEATS = 10  # MISSION_ITEM_REACHED repeated up to 10 more times, slowly
REACHED_REPEAT_USEC = 1_000_000
MISSION_CHECK_USEC = 50_000  # how often the mission sequence is checked for changes


class MissionProgress:
    """Mission progress messages of one :class:`MavlinkEndpoint`."""

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep
        self._last_mission_seq: int | None = None
        self._last_reached: int | None = None
        self._finished_count: int | None = None  # mission_count when its last item was reached
        self._next_mission_check_usec = 0
        self._reached_repeats = 0
        self._next_reached_usec = 0

    def clock_reset(self, now_usec: int) -> None:
        self._next_mission_check_usec = now_usec
        self._next_reached_usec = now_usec

    def current_changed(self) -> None:
        """The current item was set: not finished, and MISSION_CURRENT now."""
        self.restarted()
        self.send_current_now()

    def send_current_now(self) -> None:
        ep = self.ep
        ep.forget_snapshot()
        snap = ep.snapshot()
        msg = ep.streams.mission_current(snap, self.finished(snap))
        for ls in ep.links:
            ls.send(msg)

    def finished(self, snap: Snapshot) -> bool:
        """The core's ``extra["mission_finished"]`` if it reports one; else: the last item of
        the current mission was reported reached and nothing restarted it since."""
        if "mission_finished" in snap.extra:
            return bool(snap.extra["mission_finished"])
        return self._finished_count is not None and self._finished_count == snap.mission_count

    def restarted(self) -> None:
        """A new mission, a new current item or a mission start: not finished any more."""
        self._finished_count = None

    def poll(self, now_usec: int) -> None:
        """MISSION_ITEM_REACHED (+ repeats) and MISSION_CURRENT on change; the mission's state
        (the core's cheaper ``mission_view()`` where it has one) is only looked at when items
        were reached or every MISSION_CHECK_USEC."""
        reached: list[int] = []
        pop = getattr(self.ep.core, "pop_mission_reached", None)
        if pop is not None:
            reached = list(pop())
        if self._reached_repeats > 0 and now_usec >= self._next_reached_usec:
            self._send_reached(self._last_reached or 0)
            self._reached_repeats -= 1
            self._next_reached_usec = now_usec + REACHED_REPEAT_USEC
        if not reached and now_usec < self._next_mission_check_usec:
            return
        self._next_mission_check_usec = now_usec + MISSION_CHECK_USEC
        snap = self.ep.mission_source()
        seq = snap.mission_seq
        if pop is None and (
            self._last_mission_seq is not None
            and seq > self._last_mission_seq
            and (snap.custom_mode == Px4Mode.AUTO_MISSION)
        ):
            reached = list(range(self._last_mission_seq, seq))
        changed = self._last_mission_seq is not None and seq != self._last_mission_seq
        if changed and seq < snap.mission_count - 1:
            self._finished_count = None  # restarted or moved back
        self._last_mission_seq = seq
        for r in reached:
            self._send_reached(int(r))
            self._last_reached = int(r)
            self._reached_repeats = REACHED_REPEATS
            self._next_reached_usec = now_usec + REACHED_REPEAT_USEC
            if snap.mission_count > 0 and int(r) == snap.mission_count - 1:
                self._finished_count = snap.mission_count
                changed = True
        if changed:
            self.send_current_now()

    def _send_reached(self, seq: int) -> None:
        msg = M.MAVLink_mission_item_reached_message(min(max(seq, 0), 65535))
        for ls in self.ep.links:
            ls.send(msg)
