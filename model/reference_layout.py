"""The reference vector's layout (R_* slots), the paper's missions by name and duration, and
the tracked axes of each mission.

The missions themselves (section IV.B) are in ``missions/references.py``; the slots live here,
beside the state layout of ``model/paper_model.py``, so that control laws read references
without importing the missions.
"""

from __future__ import annotations

import enum

R_X, R_Y, R_Z, R_VX, R_VY, R_VZ, R_AX, R_AY, R_AZ, R_YAW, R_YAWD, R_YAWDD = range(12)
N_REF = 12


class Mission(enum.IntEnum):
    STEP = 0
    CIRCLE = 1
    EIGHT = 2
    SQUARE = 3
    SPIRAL = 4


#: Mission name -> duration in seconds (docs/paper-reading.md, "unstated conditions").
DURATION_S = {
    Mission.STEP: 20.0,
    Mission.CIRCLE: 20.0,
    Mission.EIGHT: 20.0,
    Mission.SQUARE: 20.0,
    Mission.SPIRAL: 60.0,
}
MISSION_NAMES = tuple(m.name.lower() for m in Mission)
#: Axes whose tracking error the indices measure, in the order of the index arrays.
TRACKED_AXES = ("x", "y", "z", "yaw")
#: Per mission, the tracked axes whose reference holds one value (settling time applies).
CONSTANT_AXES = {
    Mission.STEP: ("z", "yaw"),
    Mission.CIRCLE: ("z", "yaw"),
    Mission.EIGHT: ("z", "yaw"),
    Mission.SQUARE: ("z", "yaw"),
    Mission.SPIRAL: ("yaw",),
}


def mission_from_name(name: str) -> Mission:
    """Mission by its CLI name; ValueError naming the bad value otherwise."""
    try:
        return Mission[name.strip().upper()]
    except KeyError:
        raise ValueError(
            f"unknown mission {name!r} (choose from {', '.join(MISSION_NAMES)})"
        ) from None
