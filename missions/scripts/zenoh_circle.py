"""Fly the paper's circle mission over Zenoh (the mission queryable of the offboard node).

    python -m quadsil.missions.scripts.zenoh_circle [--vehicle v0]
        [--zenoh-connect tcp/127.0.0.1:7447]
"""

from __future__ import annotations

from quadsil.bridge.zenoh.session import DEFAULT_ENDPOINT
from quadsil.missions.scripts.zenoh_common import fly_mission, main

MISSION = "circle"


def run(vehicle: str = "v0", connect: str = DEFAULT_ENDPOINT, duration_s: float | None = None,
        session=None) -> dict:
    """Fly the mission; the final status (state "completed")."""
    return fly_mission(MISSION, vehicle, connect, duration_s, session=session)


if __name__ == "__main__":
    raise SystemExit(main(MISSION))
