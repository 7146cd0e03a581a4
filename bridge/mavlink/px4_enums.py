"""PX4's and MAVLink's enumerations that every end of a MAVLink link reads: MAV_RESULT,
PX4's custom modes (px4_custom_mode.h) and MAV_LANDED_STATE.
"""

from __future__ import annotations

import enum


class MavResult(enum.IntEnum):
    """MAV_RESULT values used in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Px4Mode(enum.IntEnum):
    """PX4 custom_mode values: (main_mode << 16) | (sub_mode << 24) (px4_custom_mode.h)."""

    MANUAL = 1 << 16
    ALTCTL = 2 << 16
    POSCTL = 3 << 16
    AUTO_TAKEOFF = (4 << 16) | (2 << 24)
    AUTO_LOITER = (4 << 16) | (3 << 24)
    AUTO_MISSION = (4 << 16) | (4 << 24)
    AUTO_RTL = (4 << 16) | (5 << 24)
    AUTO_LAND = (4 << 16) | (6 << 24)
    ACRO = 5 << 16
    OFFBOARD = 6 << 16
    STABILIZED = 7 << 16


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4
