"""What the MAVSDK example scripts share: fly a paper mission with offboard position setpoints.

This is the baseline to RFBL: the autopilot's own position controller tracks the mission
reference, sent as MAVSDK offboard position + velocity setpoints (NED). The skeleton is
MAVSDK-Python's: connect -> wait for health -> arm -> initial setpoint -> start offboard ->
loop -> stop offboard -> land -> wait for disarm, with explicit error handling around
offboard start and stop.

Pacing is on telemetry time, never on wall-clock sleeps: mission time is the autopilot's
ODOMETRY ``time_usec`` since offboard began, and one setpoint goes out per new odometry
sample, so the flight is the same at any lockstep speed (``quadsil up --speed N``). The short
sleeps below only yield while waiting for the next telemetry sample; a stalled simulation
raises after ``stall_timeout_s`` of wall time.

Each ``mavsdk_<mission>.py`` is a thin wrapper around :func:`fly_mission`; copy one and
change the mission. Start the vehicle first, e.g. ``quadsil up --speed 5``.
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import sys
import time
from collections.abc import Callable

import numpy as np

from quadsil.bridge.frames import enu_to_ned, ned_to_enu, wrap_pi
from quadsil.control.indices import indices_of_signal
from quadsil.control.number_text import format_value
from quadsil.missions.references import Reference
from quadsil.model.reference_layout import mission_from_name

log = logging.getLogger(__name__)

DEFAULT_CONNECTION = "udpin://127.0.0.1:14540"
#: The connection URLs MAVSDK opens (checked before MAVSDK starts, so a typo is one line).
CONNECTION_URL = re.compile(r"^(udpin|udpout|tcpin|tcpout|serial)://\S+$")


class MavsdkMissionError(RuntimeError):
    """The mission could not start or complete; the message says why."""


def _wait(cond: Callable[[], object], timeout_s: float, what: str) -> object:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.01)
    raise MavsdkMissionError(f"timed out waiting for {what}")


def _yaw_ned_deg(yaw_enu_rad: float) -> float:
    """ENU yaw (from east, counter-clockwise) as MAVSDK's NED yaw in degrees."""
    return math.degrees(wrap_pi(math.pi / 2 - yaw_enu_rad))


def fly_mission(
    mission: str,
    connection: str = DEFAULT_CONNECTION,
    duration_s: float | None = None,
    stall_timeout_s: float = 20.0,
) -> dict:
    """Fly a paper mission through MAVSDK offboard position setpoints; the tracking indices.

    Returns ``{"mission", "t_s", "samples", "axes": {"x"|"y"|"z"|"yaw": indices}}``; raises
    MavsdkMissionError if the vehicle cannot be armed, offboard cannot start, or telemetry stops.
    """
    import mavsdk
    from mavsdk.plugins.action import Action, ActionError
    from mavsdk.plugins.offboard import Offboard, OffboardError, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    reference = Reference(mission_from_name(mission))
    duration = reference.duration_s if duration_s is None else float(duration_s)
    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    sdk = mavsdk.Mavsdk(cfg)
    try:
        if sdk.add_any_connection(connection) != mavsdk.ConnectionResult.SUCCESS:
            raise MavsdkMissionError(f"cannot open {connection}")
        system = sdk.first_autopilot(30.0)
        if system is None:
            raise MavsdkMissionError(f"no autopilot on {connection}")
        tel, action, offboard = Telemetry(system), Action(system), Offboard(system)
        _wait(tel.health_all_ok, 60.0, "health (position, home, armable)")

        def setpoint(t: float) -> tuple:
            ref = reference.at(t)
            n, e, d = enu_to_ned(ref.pos_enu_m)
            vn, ve, vd = enu_to_ned(ref.vel_enu_m_s)
            yaw = _yaw_ned_deg(ref.yaw_rad)
            return PositionNedYaw(n, e, d, yaw), VelocityNedYaw(vn, ve, vd, yaw)

        try:
            action.arm()
        except ActionError as exc:
            raise MavsdkMissionError(f"arming refused: {exc}") from None
        offboard.set_position_velocity_ned(*setpoint(0.0))  # initial setpoint before start
        try:
            offboard.start()
        except OffboardError as exc:
            action.disarm()
            raise MavsdkMissionError(f"offboard start refused: {exc}") from None
        _wait(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0, "offboard mode")

        t0_usec = tel.odometry().time_usec
        last_usec = t0_usec
        times, errors = [], []
        stall_deadline = time.monotonic() + stall_timeout_s
        while True:
            odo = tel.odometry()
            if odo.time_usec == last_usec:
                if time.monotonic() > stall_deadline:
                    raise MavsdkMissionError("telemetry stopped (no new odometry)")
                time.sleep(0.001)
                continue
            last_usec = odo.time_usec
            stall_deadline = time.monotonic() + stall_timeout_s
            t = (odo.time_usec - t0_usec) * 1e-6
            if t > duration:
                break
            mode = tel.flight_mode()
            if mode != FlightMode.OFFBOARD:
                raise MavsdkMissionError(f"left offboard at t = {t:.2f} s (now {mode.name}): "
                                         "setpoints too slow for the lockstep speed?")
            offboard.set_position_velocity_ned(*setpoint(t))
            ref = reference.at(t)
            pos_enu = ned_to_enu((odo.position_body.x_m, odo.position_body.y_m,
                                  odo.position_body.z_m))
            q = odo.q
            yaw_ned = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
            yaw_enu = wrap_pi(math.pi / 2 - yaw_ned)
            times.append(t)
            errors.append((*(pos_enu - ref.pos_enu_m), wrap_pi(yaw_enu - ref.yaw_rad)))
        try:
            offboard.stop()
        except OffboardError as exc:
            log.warning("offboard stop: %s", exc)
        action.land()
        _wait(lambda: not tel.in_air(), 600.0, "landed")
        _wait(lambda: not tel.armed(), 30.0, "disarmed")
    finally:
        sdk.destroy()
    t_arr, e_arr = np.array(times), np.array(errors)
    if t_arr.size < 2:
        raise MavsdkMissionError("too few telemetry samples")
    axes = {name: indices_of_signal(t_arr, e_arr[:, k]) for k, name in
            enumerate(("x", "y", "z", "yaw"))}
    return {"mission": mission, "t_s": float(t_arr[-1]), "samples": int(t_arr.size),
            "axes": axes}


def main(mission: str, argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=f"Fly the {mission} mission through MAVSDK.")
    ap.add_argument("--connection", default=DEFAULT_CONNECTION,
                    help=f"MAVSDK connection URL (default {DEFAULT_CONNECTION})")
    ap.add_argument("--duration", type=float, default=None, help="mission seconds")
    args = ap.parse_args(argv)
    if not CONNECTION_URL.match(args.connection):
        print(f"{mission}: --connection {args.connection!r} is not a MAVSDK connection URL "
              f"(e.g. {DEFAULT_CONNECTION})", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO)
    try:
        result = fly_mission(mission, args.connection, args.duration)
    except MavsdkMissionError as exc:
        print(f"{mission}: {exc}", file=sys.stderr)
        return 1
    print(f"{mission}: flown for {result['t_s']:.2f} s ({result['samples']} samples)")
    for axis, idx in result["axes"].items():
        print(f"  {axis}: IAE {format_value(idx['iae'])}  ISE {format_value(idx['ise'])}  "
              f"max {format_value(idx['max'])}")
    return 0
