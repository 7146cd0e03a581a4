"""The loopback ports of vehicle instance ``i``, numbered as PX4 SITL numbers them.

PX4's ``px4-rc.simulator`` connects its simulator link to TCP 4560+i, and ``px4-rc.mavlink``
opens a GCS link from UDP 18570+i to 14550 and an API (offboard) link from UDP 14580+i to
14540+i for instances 0-9 and to 14549 for every instance above (so that more than ten do not
run into the GCS port). The embedded autopilot and quadsil's vehicle keep the same numbers, and the
lockstep participants' UDP port shares the HIL port's number (docs/lockstep-participants.md).
"""

from __future__ import annotations

HIL_BASE_PORT = 4560  # TCP: the vehicle's HIL server; UDP: the lockstep participant port
GCS_LOCAL_BASE_PORT = 18570  # UDP: where the autopilot's GCS link sends from
GCS_REMOTE_PORT = 14550  # UDP: where ground stations listen
API_LOCAL_BASE_PORT = 14580  # UDP: where the autopilot's API link sends from
API_REMOTE_BASE_PORT = 14540  # UDP: where MAVSDK scripts and the offboard node listen
API_REMOTE_LAST_PORT = 14549  # the API link's port for every instance above 9


def hil_port(instance: int) -> int:
    """TCP port of instance ``instance``'s HIL server (and UDP port of its participants)."""
    return HIL_BASE_PORT + instance


def gcs_local_port(instance: int) -> int:
    """UDP port the autopilot's GCS link sends from."""
    return GCS_LOCAL_BASE_PORT + instance


def api_local_port(instance: int) -> int:
    """UDP port the autopilot's API link sends from."""
    return API_LOCAL_BASE_PORT + instance


def api_remote_port(instance: int) -> int:
    """UDP port the autopilot's API link sends to (14540+i, 14549 above instance 9)."""
    return API_REMOTE_BASE_PORT + instance if instance <= 9 else API_REMOTE_LAST_PORT


__all__ = [
    "API_LOCAL_BASE_PORT",
    "API_REMOTE_BASE_PORT",
    "API_REMOTE_LAST_PORT",
    "GCS_LOCAL_BASE_PORT",
    "GCS_REMOTE_PORT",
    "HIL_BASE_PORT",
    "api_local_port",
    "api_remote_port",
    "gcs_local_port",
    "hil_port",
]
