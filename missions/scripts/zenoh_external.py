"""Fly a custom trajectory over Zenoh: the ``external`` mission fed through ``reference/in``.

    python -m quadsil.missions.scripts.zenoh_external [--vehicle v0] [--duration 20]

The trajectory (an ellipse with a gentle up-and-down, :func:`saddle`) is computed here and
streamed sample by sample, paced on the vehicle's telemetry time: the newest ``state`` message
at time t is answered with the reference for t + ``LEAD_S``, stamped with that time (the
vehicle's clock), so the offboard node always holds a sample for "now". Before the
mission runs, the start point is sent (the vehicle climbs to it).
"""

from __future__ import annotations

import argparse
import math

from quadsil.bridge.zenoh.client import (
    MissionError,
    Vehicle,
)
from quadsil.bridge.zenoh.session import DEFAULT_ENDPOINT
from quadsil.control.number_text import format_value
from quadsil.missions.scripts.zenoh_common import outcome_lines

LEAD_S = 0.04
W = 0.3  # rad/s
RX, RY, DZ = 1.0, 0.6, 0.15  # ellipse semi-axes and the height swing, m
Z0 = 1.0


def saddle(tau: float) -> dict:
    """Position, velocity, acceleration (ENU) of the trajectory at tau seconds: an ellipse
    through the start point with a gentle up-and-down, 1 m above the start."""
    c, s = math.cos(W * tau), math.sin(W * tau)
    c2, s2 = math.cos(2 * W * tau), math.sin(2 * W * tau)
    return {
        "pos_enu_m": [RX * (c - 1.0), RY * s, Z0 + DZ * s2],
        "vel_enu_m_s": [-RX * W * s, RY * W * c, 2 * DZ * W * c2],
        "acc_enu_m_s2": [-RX * W * W * c, -RY * W * W * s, -4 * DZ * W * W * s2],
        "yaw_rad": 0.0,
    }


def run(vehicle: str = "v0", connect: str = DEFAULT_ENDPOINT, duration_s: float = 20.0,
        session=None, poll_sim_s: float = 0.5, timeout_sim_s: float = 120.0) -> dict:
    """Fly :func:`saddle` for ``duration_s``; the final status (state "completed") with
    ``trajectory_t0``, the vehicle time of the trajectory's tau = 0."""
    with Vehicle(vehicle, connect=connect, session=session, timeout_s=10.0) as v:
        status = v.start_external(duration_s=duration_s)
        t_begin = float(status["t"])
        t0 = None  # vehicle time of the mission's t = 0
        next_poll = t_begin
        for msg in v.telemetry("state", timeout_s=30.0, latest=True):
            t = float(msg["t"])
            if t >= next_poll:
                next_poll = t + poll_sim_s
                status = v.status()
                if status["state"] in ("completed", "failed"):
                    break
                if t0 is None and status["state"] == "running":
                    t0 = float(status["t"]) - float(status.get("mission_t", 0.0))
            if t - t_begin > timeout_sim_s:
                raise TimeoutError(
                    f"external mission not over after {format_value(timeout_sim_s)} s")
            tau = 0.0 if t0 is None else max(t + LEAD_S - t0, 0.0)
            v.send_reference({"t": t + LEAD_S if t0 is not None else t, **saddle(tau)})
        if status["state"] == "failed":
            raise MissionError(f"external mission failed: {status.get('reason')}", status)
        return {**status, "trajectory_t0": t0}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="v0")
    ap.add_argument("--zenoh-connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                    help=f"the quadsil session (default {DEFAULT_ENDPOINT})")
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args()
    final = run(a.vehicle, a.zenoh_connect, a.duration)
    print("\n".join(outcome_lines("external", final)))
