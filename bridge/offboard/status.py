"""How an offboard flight ends: :class:`FlightStatus`, and :class:`FlightAbortError`, which
ends one with a status and a one-line reason."""

from __future__ import annotations

import enum


class FlightStatus(enum.Enum):
    """How a flight ended."""

    COMPLETED = "completed"  # mission flown, landed and disarmed
    NO_AUTOPILOT = "no_autopilot"  # no heartbeat / no state within the connect timeout
    NOT_READY = "not_ready"  # no valid position or pre-arm check within the timeout
    OFFBOARD_DENIED = "offboard_denied"
    ARMING_DENIED = "arming_denied"
    LINK_LOST = "link_lost"  # the autopilot went silent (died or stalled)
    LEFT_OFFBOARD = "left_offboard"  # the autopilot switched away from OFFBOARD in flight
    DISARMED = "disarmed"  # disarmed during the mission
    CRASHED = "crashed"  # attitude beyond recovery
    DIVERGED = "diverged"  # tracking error beyond any sense
    LAND_FAILED = "land_failed"  # landing not accepted or no disarm after it
    ABORTED = "aborted"  # stopped from outside (a watched process died, Ctrl-C)
    #: the controller misbehaved in flight (raised, answered no finite Command, too slow in
    #: real time): setpoints stopped, the autopilot's offboard-loss failsafe took over
    CONTROLLER_FAILED = "controller_failed"


class FlightAbortError(Exception):
    """Ends a flight with a status and a one-line reason."""

    def __init__(self, status: FlightStatus, reason: str) -> None:
        super().__init__(reason)
        self.status = status
        self.reason = reason


__all__ = ["FlightAbortError", "FlightStatus"]
