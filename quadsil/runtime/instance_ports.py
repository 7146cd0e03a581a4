"""The loopback ports of a vehicle instance, checked before a command starts its processes.

Instance i: HIL tcp 4560+i (the vehicle listens), GCS udp 18570+i and API udp 14580+i (the
autopilot binds them), and for a command that flies through the offboard node in its own
process the node's API udp 14540+i (README.md, "Ports"). A taken port is one line naming the
instance, the link, the port and the option that picks other ports.
"""

from __future__ import annotations

import argparse
import socket

from quadsil.model.port_layout import api_local_port, api_remote_port, gcs_local_port, hil_port
from quadsil.runtime.errors import UsageError

#: Instances of every command: 0..MAX_INSTANCE (from 10 on the API link sends to UDP 14549,
#: as PX4's does).
MAX_INSTANCE = 99


def instance_number(text: str) -> int:
    """argparse type of ``--instance`` / ``--first-instance``: an integer 0..MAX_INSTANCE."""
    try:
        i = int(text)
    except ValueError:
        i = -1
    if not 0 <= i <= MAX_INSTANCE:
        raise argparse.ArgumentTypeError(f"an instance is 0..{MAX_INSTANCE}, got {text!r}")
    return i


def instance_ports(i: int, vehicle: bool = True, autopilot: bool = True,
                   node: bool = False, participants: bool = False) -> list[tuple[int, int, str]]:
    """(port, socket type, link) of instance ``i`` for the parts a command binds
    (``participants``: the lockstep participant port, UDP at the HIL port's number)."""
    out = []
    if vehicle:
        out.append((hil_port(i), socket.SOCK_STREAM, "HIL tcp"))
    if participants:
        out.append((hil_port(i), socket.SOCK_DGRAM, "lockstep participant udp"))
    if autopilot:
        out.append((gcs_local_port(i), socket.SOCK_DGRAM, "GCS udp"))
        out.append((api_local_port(i), socket.SOCK_DGRAM, "API udp"))
    if node:
        out.append((api_remote_port(i), socket.SOCK_DGRAM, "offboard node udp"))
    return out


def taken_port(i: int, **parts: bool) -> tuple[int, str] | None:
    """The first port of instance ``i`` (:func:`instance_ports`) that is in use, else None."""
    from quadsil.autopilot.process import port_free

    for port, kind, what in instance_ports(i, **parts):
        if not port_free(port, kind):
            return port, what
    return None


def check_instance_ports(first: int, n: int, option: str, **parts: bool) -> None:
    """UsageError naming the first taken port of instances ``first`` .. ``first + n - 1``."""
    for i in range(first, first + n):
        taken = taken_port(i, **parts)
        if taken is not None:
            raise UsageError(in_use_message(i, *taken, option))


def in_use_message(i: int, port: int, what: str, option: str) -> str:
    """The one line for a taken port, with the option that picks other ports."""
    return (f"instance {i}: {what} port {port} is in use (another quadsil up, fly, vehicle, "
            f"autopilot or PX4?); try another {option}")
