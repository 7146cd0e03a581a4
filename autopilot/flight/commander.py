"""Commander: arming, modes, land detection and failsafes (PX4 src/modules/commander,
src/modules/land_detector), timed in autopilot time (microseconds), never wall time.

* Arming: pre-arm checks (COM_ARMABLE as PX4's armPermissionCheck, attitude valid, local
  position for the modes that need it, battery above critical, no active failsafe; a failing
  check clears the SYS_STATUS pre-arm bit); param2 = 21196 forces; disarming in the air needs
  force. Arming sets home. Auto-disarm after COM_DISARM_PRFLT / COM_DISARM_LAND seconds.
* Modes: PX4 custom modes (:class:`Px4Mode`) with PX4 ``ModeUtil``'s requirements that apply
  without RC (local position, home for RTL, OFFBOARD setpoints at >= 2 Hz, a valid mission).
* Land detector (MulticopterLandDetector, simplified): in the air above LNDMC_ALT_GND; landed
  after LNDMC_TRIG_TIME below LNDMC_Z_VEL_MAX / LNDMC_XY_VEL_MAX while descending, or at
  minimum thrust and still.
* Failsafes (announced by STATUSTEXT): offboard lost for COM_OF_LOSS_T -> Hold, then land after
  COM_FAIL_ACT_T; battery low -> warning, critical -> COM_LOW_BAT_ACT, emergency -> land.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from quadsil.bridge.mavlink.px4_enums import (
    LandedState,
    MavResult,
    Px4Mode,
)

log = logging.getLogger(__name__)

FORCE_MAGIC = 21196


class Severity:
    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


MODE_NAMES = {
    Px4Mode.MANUAL: "Manual",
    Px4Mode.ALTCTL: "Altitude",
    Px4Mode.POSCTL: "Position",
    Px4Mode.AUTO_TAKEOFF: "Takeoff",
    Px4Mode.AUTO_LOITER: "Hold",
    Px4Mode.AUTO_MISSION: "Mission",
    Px4Mode.AUTO_RTL: "Return",
    Px4Mode.AUTO_LAND: "Land",
    Px4Mode.ACRO: "Acro",
    Px4Mode.OFFBOARD: "Offboard",
    Px4Mode.STABILIZED: "Stabilized",
}

#: Modes that need manual control input (no RC in SITL): rejected like PX4 does without RC.
MANUAL_MODES = (Px4Mode.MANUAL, Px4Mode.ALTCTL, Px4Mode.ACRO, Px4Mode.STABILIZED)
POSITION_MODES = (
    Px4Mode.POSCTL,
    Px4Mode.AUTO_TAKEOFF,
    Px4Mode.AUTO_LOITER,
    Px4Mode.AUTO_MISSION,
    Px4Mode.AUTO_RTL,
    Px4Mode.AUTO_LAND,
)


@dataclass
class CommanderParams:
    disarm_preflight_s: float = 10.0  # COM_DISARM_PRFLT
    disarm_land_s: float = 2.0  # COM_DISARM_LAND
    offboard_loss_s: float = 1.0  # COM_OF_LOSS_T
    failsafe_action_s: float = 5.0  # COM_FAIL_ACT_T (hold before landing)
    offboard_loss_act: int = 0  # COM_OBL_RC_ACT
    # COM_LOW_BAT_ACT: 0 warn, 1 return, 2 land, 3 return at critical / land at emergency
    low_bat_act: int = 3
    bat_low: float = 0.15  # BAT_LOW_THR
    bat_crit: float = 0.07  # BAT_CRIT_THR
    bat_emergency: float = 0.05  # BAT_EMERGEN_THR
    land_alt_gnd_m: float = 0.5  # height above the arming point that means "in the air"
    land_z_vel_max: float = 0.25  # LNDMC_Z_VEL_MAX (m/s)
    land_xy_vel_max: float = 1.5  # LNDMC_XY_VEL_MAX
    land_trig_s: float = 1.0  # LNDMC_TRIG_TIME
    offboard_min_rate_hz: float = 2.0
    armable: bool = True  # COM_ARMABLE


@dataclass
class InAirDetector:
    """The land detector's ground-to-air transition (PX4 src/modules/land_detector/
    MulticopterLandDetector.cpp): in the air once, for more than ``hold_usec``, the vehicle is
    ``alt_gnd_m`` above where it armed, or climbs faster than ``climb_m_s`` on more than
    ``thrust_min`` of normalised thrust. Shared by the commander and the offline flight runner."""

    alt_gnd_m: float
    climb_m_s: float = 0.5
    thrust_min: float = 0.2
    hold_usec: int = 100_000
    candidate_usec: int | None = None

    def reset(self) -> None:
        self.candidate_usec = None

    def update(self, now_usec: int, height_m: float, climb_m_s: float, thrust: float) -> bool:
        """True once the in-air condition has held for longer than ``hold_usec``."""
        if height_m > self.alt_gnd_m or (climb_m_s > self.climb_m_s and thrust > self.thrust_min):
            if self.candidate_usec is None:
                self.candidate_usec = now_usec
            elif now_usec - self.candidate_usec > self.hold_usec:
                return True
        else:
            self.candidate_usec = None
        return False


class Commander:
    def __init__(self, params: CommanderParams | None = None) -> None:
        self.p = params or CommanderParams()
        self.in_air = InAirDetector(self.p.land_alt_gnd_m)
        self.armed = False
        self.mode: int = int(Px4Mode.AUTO_LOITER)  # PX4 boots into Hold
        self.landed = True
        self.takeoff_seen = False
        self.failsafe = False
        self.now = 0
        self._arm_usec = 0
        self._landed_usec = 0
        self._land_candidate_usec: int | None = None
        self._arm_z = 0.0
        self._texts: list[tuple[int, str]] = []
        self.last_offboard_usec: int | None = None
        self._offboard_loss_hold_usec: int | None = None
        self._bat_state = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self._safety_report_usec: int | None = None
        # set by the core
        self.attitude_valid = False
        self.local_valid = False
        self.home_valid = False
        self.mission_valid = False
        self.battery_soc = 1.0
        self.on_mode_change: Callable[[int, int], None] | None = None
        self.on_arm: Callable[[bool], None] | None = None

    # ------------------------------------------------------------------ text
    def announce(self, severity: int, text: str) -> None:
        log.info("STATUSTEXT %d: %s", severity, text)
        self._texts.append((severity, text))

    def pop_statustext(self) -> list[tuple[int, str]]:
        t, self._texts = self._texts, []
        return t

    # ------------------------------------------------------------------ arming
    def _prearm_failure(self) -> str:
        if not self.p.armable:
            # PX4 commander HealthAndArmingChecks/checks/armPermissionCheck.cpp
            return "Arming denied: safety configuration (COM_ARMABLE)"
        if not self.attitude_valid:
            return "Arming denied: attitude estimate not valid"
        if self.mode in POSITION_MODES and not self.local_valid:
            return "Arming denied: no valid position estimate"
        if self.mode == Px4Mode.OFFBOARD and not self.offboard_signal_ok():
            return "Arming denied: no offboard signal"
        if self.mode == Px4Mode.AUTO_MISSION and not self.mission_valid:
            return "Arming denied: no valid mission"
        if self.battery_soc < self.p.bat_crit:
            return "Arming denied: battery critically low"
        if self.failsafe:
            return "Arming denied: failsafe active"
        return ""

    def _report_safety_configuration(self, now_usec: int) -> None:
        """COM_ARMABLE 0: say so when it starts and every 5 s after, as PX4 repeats its
        "Preflight Fail: Vehicle is in safety configuration" while it holds."""
        if self.p.armable:
            self._safety_report_usec = None
            return
        last = self._safety_report_usec
        if last is None or now_usec - last >= 5_000_000 or now_usec < last:
            self._safety_report_usec = now_usec
            self.announce(Severity.CRITICAL,
                          "Preflight Fail: safety configuration (COM_ARMABLE)")

    def arm(self, arm: bool, force: bool) -> tuple[MavResult, str]:
        if arm:
            if self.armed:
                return MavResult.ACCEPTED, ""
            reason = "" if force else self._prearm_failure()
            if reason:
                self.announce(Severity.CRITICAL, reason)
                return MavResult.TEMPORARILY_REJECTED, reason
            self._set_armed(True, "Armed by external command" if not force else "Armed (forced)")
            return MavResult.ACCEPTED, ""
        if not self.armed:
            return MavResult.ACCEPTED, ""
        if not self.landed and not force:
            reason = "Disarming denied: not landed"
            self.announce(Severity.CRITICAL, reason)
            return MavResult.TEMPORARILY_REJECTED, reason
        self._set_armed(False, "Disarmed by external command")
        return MavResult.ACCEPTED, ""

    def _set_armed(self, armed: bool, why: str) -> None:
        self.armed = armed
        self.announce(Severity.INFO, why)
        if armed:
            self._arm_usec = self.now
            self.takeoff_seen = False
            self.landed = True
            self._landed_usec = self.now
        else:
            self.landed = True
            self.failsafe = False
            self._offboard_loss_hold_usec = None
        if self.on_arm is not None:
            self.on_arm(armed)

    def set_arm_z(self, z: float) -> None:
        self._arm_z = z

    # ------------------------------------------------------------------ modes
    def offboard_signal_ok(self) -> bool:
        """The setpoint stream is alive at >= 2 Hz: the latest setpoint is at most 0.5 s old.

        Like PX4's offboard availability check, one fresh setpoint is enough: MAVSDK's
        ``Offboard.start()`` switches mode right after its first ``set_*`` message (and then
        repeats the setpoint at 20 Hz); losing the stream later is caught by COM_OF_LOSS_T.
        """
        if self.last_offboard_usec is None:
            return False
        return 0 <= self.now - self.last_offboard_usec <= 1e6 / self.p.offboard_min_rate_hz

    def offboard_heartbeat(self, now_usec: int) -> None:
        self.last_offboard_usec = now_usec

    def mode_failure(self, mode: int, needs_position: bool = True) -> str:
        name = MODE_NAMES.get(mode, str(mode))
        if mode in MANUAL_MODES:
            return f"Switching to {name} is currently not possible: no manual control"
        if mode in POSITION_MODES and not self.local_valid:
            return f"Switching to {name} is currently not possible: no position"
        if mode == Px4Mode.AUTO_RTL and not self.home_valid:
            return "Return to launch denied: no home position"
        if mode == Px4Mode.OFFBOARD:
            if not self.offboard_signal_ok():
                return "Switching to Offboard is not possible: no offboard signal"
            if needs_position and not self.local_valid:
                return "Switching to Offboard is not possible: no position"
        if mode == Px4Mode.AUTO_MISSION and not self.mission_valid:
            return "Switching to Mission is not possible: no valid mission"
        return ""

    def set_mode(self, mode: int, needs_position: bool = True) -> tuple[MavResult, str]:
        if mode not in MODE_NAMES:
            return MavResult.UNSUPPORTED, "Unsupported mode"
        if mode == self.mode:
            return MavResult.ACCEPTED, ""
        reason = self.mode_failure(mode, needs_position)
        if reason:
            self.announce(Severity.CRITICAL, reason)
            return MavResult.TEMPORARILY_REJECTED, reason
        self._switch(mode)
        return MavResult.ACCEPTED, ""

    def _switch(self, mode: int) -> None:
        prev = self.mode
        self.mode = int(mode)
        self._offboard_loss_hold_usec = None
        if mode not in (Px4Mode.AUTO_LOITER, Px4Mode.AUTO_LAND, Px4Mode.AUTO_RTL):
            self.failsafe = False
        log.info("mode %s -> %s", MODE_NAMES.get(prev, prev), MODE_NAMES.get(mode, mode))
        if self.on_mode_change is not None:
            self.on_mode_change(prev, int(mode))

    def switch_internal(self, mode: int, text: str = "", severity: int = Severity.INFO) -> None:
        """A mode change decided by the autopilot itself (end of takeoff, failsafe, ...)."""
        if text:
            self.announce(severity, text)
        if mode != self.mode:
            self._switch(mode)

    # ------------------------------------------------------------------ periodic
    def update(
        self,
        now_usec: int,
        pos_z: float,
        vel: tuple[float, float, float],
        thrust: float,
        descending_intent: bool,
        thrust_low: bool,
    ) -> None:
        self.now = now_usec
        p = self.p
        if not self.armed:
            self._report_safety_configuration(now_usec)
            self.landed = True
            self.in_air.reset()
            self._land_candidate_usec = None
            return
        # --- land detector
        if self.landed:
            if self.in_air.update(now_usec, self._arm_z - pos_z, -vel[2], thrust):
                self.landed = False
                self.takeoff_seen = True
                self._land_candidate_usec = None
                log.info("land detector: in air")
        else:
            still = (
                abs(vel[2]) < p.land_z_vel_max
                and (vel[0] ** 2 + vel[1] ** 2) < p.land_xy_vel_max**2
            )
            if still and (descending_intent or thrust_low):
                if self._land_candidate_usec is None:
                    self._land_candidate_usec = now_usec
                elif now_usec - self._land_candidate_usec > p.land_trig_s * 1e6:
                    self.landed = True
                    self._landed_usec = now_usec
                    self._arm_z = pos_z
                    self.in_air.reset()
                    self.announce(Severity.INFO, "Landing detected")
            else:
                self._land_candidate_usec = None
        # --- auto-disarm
        if self.landed:
            if not self.takeoff_seen:
                if (
                    p.disarm_preflight_s > 0
                    and now_usec - self._arm_usec > p.disarm_preflight_s * 1e6
                ):
                    self._set_armed(False, "Disarmed by auto preflight disarming")
                    return
            elif p.disarm_land_s > 0 and now_usec - self._landed_usec > p.disarm_land_s * 1e6:
                self._set_armed(False, "Disarmed by landing")
                return
        # --- offboard loss (COM_OBL_RC_ACT: 3 Return, 4 Land, 5 Hold; the others need
        # manual control, which SITL has not, so PX4 falls back to Hold and then lands)
        if self.mode == Px4Mode.OFFBOARD:
            last = self.last_offboard_usec
            if last is None or now_usec - last > p.offboard_loss_s * 1e6:
                self.failsafe = True
                act = p.offboard_loss_act
                if act == 3 and self.home_valid:
                    self.switch_internal(
                        Px4Mode.AUTO_RTL, "Failsafe: offboard signal lost, returning",
                        Severity.CRITICAL,
                    )  # fmt: skip
                elif act == 4:
                    self.switch_internal(
                        Px4Mode.AUTO_LAND, "Failsafe: offboard signal lost, landing",
                        Severity.CRITICAL,
                    )  # fmt: skip
                else:
                    self.switch_internal(
                        Px4Mode.AUTO_LOITER, "Failsafe: offboard signal lost, holding",
                        Severity.CRITICAL,
                    )  # fmt: skip
                    if act != 5:
                        self._offboard_loss_hold_usec = now_usec
        elif (
            self._offboard_loss_hold_usec is not None
            and self.mode == Px4Mode.AUTO_LOITER
            and now_usec - self._offboard_loss_hold_usec > p.failsafe_action_s * 1e6
        ):
            self._offboard_loss_hold_usec = None
            if not self.landed:
                self.switch_internal(
                    Px4Mode.AUTO_LAND, "Failsafe: offboard signal lost, landing", Severity.CRITICAL
                )
                self.failsafe = True
        # --- battery
        self._battery_failsafe()

    def _battery_failsafe(self) -> None:
        p = self.p
        soc = self.battery_soc
        state = (
            3 if soc < p.bat_emergency else 2 if soc < p.bat_crit else 1 if soc < p.bat_low else 0
        )
        if state <= self._bat_state:
            return
        self._bat_state = state
        if state == 1:
            self.announce(Severity.WARNING, "Low battery level! Return advised")
            return
        in_air = not self.landed
        if state == 2:
            if p.low_bat_act in (1, 3) and in_air and self.home_valid:
                self.failsafe = True
                self.switch_internal(
                    Px4Mode.AUTO_RTL, "Failsafe: battery critical, returning", Severity.CRITICAL
                )
            elif p.low_bat_act in (2, 3) and in_air:
                self.failsafe = True
                self.switch_internal(
                    Px4Mode.AUTO_LAND, "Failsafe: battery critical, landing", Severity.CRITICAL
                )
            else:
                self.announce(Severity.CRITICAL, "Critical battery level! Land now")
        elif state == 3:
            if p.low_bat_act != 0 and in_air:
                self.failsafe = True
                self.switch_internal(
                    Px4Mode.AUTO_LAND, "Failsafe: battery emergency, landing", Severity.EMERGENCY
                )
            else:
                self.announce(Severity.EMERGENCY, "Emergency battery level! Land immediately")

    @property
    def landed_state(self) -> LandedState:
        if not self.armed or self.landed:
            return LandedState.ON_GROUND
        if self.mode == Px4Mode.AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode == Px4Mode.AUTO_LAND:
            return LandedState.LANDING
        return LandedState.IN_AIR
