"""The offboard node's way into flight: the planned start, OFFBOARD, then arming.

:func:`offboard_and_arm` fixes the mission's t = 0 at ``NodeConfig.start_at_s`` of autopilot
time (:func:`plan_start`), asks for OFFBOARD (COMMAND_LONG DO_SET_MODE, PX4 custom main mode
6, px4_custom_mode.h) and arms (COMPONENT_ARM_DISARM) ``arm_lead_s`` before t = 0
(:func:`arm`). The node's own setpoint stream runs meanwhile: every state sample is answered,
so the stream PX4 needs before OFFBOARD (at least 2 Hz, PX4
src/modules/commander/HealthAndArmingChecks/checks/offboardCheck.cpp) is there.
Times are the autopilot's time_usec; the wall clock only bounds the waits.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.mavlink.px4_enums import Px4Mode
from quadsil.bridge.offboard.status import FlightAbortError, FlightStatus

if TYPE_CHECKING:
    from quadsil.bridge.offboard.offboard_node import OffboardNode

log = logging.getLogger(__name__)
M = mavlink2

PX4_MAIN_OFFBOARD = Px4Mode.OFFBOARD >> 16
#: Autopilot seconds between arming requests after a temporary rejection (:func:`arm`).
ARM_RETRY_S = 1.0


def offboard_and_arm(node: OffboardNode) -> None:
    """Plan t = 0 (if ``start_at_s``), switch to OFFBOARD and arm; FlightAbortError if denied."""
    cfg = node.cfg
    if cfg.start_at_s is not None:
        plan_start(node, int(round(cfg.start_at_s * 1e6)))
    node.command(M.MAV_CMD_DO_SET_MODE,
                 (float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_MAIN_OFFBOARD), 0.0),
                 FlightStatus.OFFBOARD_DENIED, "OFFBOARD denied")  # fmt: skip
    arm(node)


def plan_start(node: OffboardNode, planned_usec: int) -> None:
    """Mission t = 0 at ``planned_usec`` of autopilot time, or at the next whole second
    if the autopilot gets there less than ``arm_lead_s`` before it; then wait until
    ``arm_lead_s`` before it."""
    now = node.last_sample.time_usec
    start = planned_usec
    lead = int(round(node.cfg.arm_lead_s * 1e6))
    if now + lead > start:
        start = (now + lead) // 1_000_000 * 1_000_000 + 1_000_000
        log.warning("autopilot ready at %.3f s, after the planned start %.3f s - lead: "
                    "the mission starts at %.3f s instead", now * 1e-6,
                    planned_usec * 1e-6, start * 1e-6)  # fmt: skip
    node.start_usec = start
    node.wait_for(lambda: node.last_sample.time_usec >= start - lead, None,
                  FlightStatus.NO_AUTOPILOT, "waiting for the start time")


def arm(node: OffboardNode) -> None:
    """Arm, riding out an autopilot's passing health failures.

    PX4 answers TEMPORARILY_REJECTED while a health check flaps (e.g. "Preflight Fail:
    heading estimate not stable" for a few seconds after its SYS_STATUS pre-arm bit is set).
    Once the node's quick command retries are spent, this waits for the pre-arm bit and
    ``ARM_RETRY_S`` of autopilot time, moves t = 0 to the next whole second that leaves
    ``arm_lead_s`` (so the reference never runs while the vehicle waits on the ground) and
    asks again, for at most ``ready_timeout_s`` of wall time. Any other answer (DENIED,
    FAILED, ...) ends the flight at once."""
    cfg = node.cfg
    deadline = time.monotonic() + cfg.ready_timeout_s
    rejections = 0
    while True:
        try:
            node.command(M.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,),
                         FlightStatus.ARMING_DENIED, "arming denied")
            if rejections and node.start_usec > 0:
                # accepted after more quick retries: keep at least half the lead
                lead = int(round(cfg.arm_lead_s * 1e6))
                if node.last_sample.time_usec + lead // 2 > node.start_usec:
                    plan_start(node, node.start_usec)
            return
        except FlightAbortError as exc:
            temporary = (node.acks.get(M.MAV_CMD_COMPONENT_ARM_DISARM)
                         == M.MAV_RESULT_TEMPORARILY_REJECTED)
            rejections += 1
            if not temporary:
                raise
            if time.monotonic() >= deadline:
                raise FlightAbortError(exc.status, f"{exc.reason}; temporarily rejected "
                                       f"{rejections} time(s) in {cfg.ready_timeout_s:g} "
                                       f"s") from None  # fmt: skip
            log.warning("arming temporarily rejected%s; asking again once the pre-arm "
                        "checks pass", node.last_text())
        remaining = max(0.1, deadline - time.monotonic())
        node.wait_for(lambda: not node.prearm_known or node.prearm_ok, remaining,
                      FlightStatus.ARMING_DENIED, f"arming denied: pre-arm checks not "
                      f"passing again{node.last_text()}")  # fmt: skip
        node.wait_sim(ARM_RETRY_S, FlightStatus.NO_AUTOPILOT,
                      "no state samples while waiting to arm")
        if node.start_usec > 0:
            plan_start(node, node.start_usec)


__all__ = ["ARM_RETRY_S", "arm", "offboard_and_arm", "plan_start"]
