"""The contract between the autopilot's flight core and its MAVLink endpoint.

The flight core (HIL client, estimator, commander, controllers) implements
:class:`AutopilotCore`; the MAVLink endpoint (GCS/API links, streams, command, parameter and
mission protocols) only calls these methods and reads :meth:`AutopilotCore.snapshot`.
All values are in MAVLink's frames (NED, FRD) and SI units unless a name says otherwise,
because everything here goes straight onto the wire. Frame conversions happen in the core
through ``quadsil.bridge.frames``.

Both sides run in one thread of one process: the endpoint is polled from the core's step
loop, so no method needs locking.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from quadsil.bridge.mavlink.px4_enums import LandedState, MavResult


@dataclass
class MissionItem:
    """One MISSION_ITEM_INT as stored by the autopilot (frame and command as on the wire)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int  # latitude degE7 (global frames) or local x * 1e4
    y: int
    z: float
    mission_type: int = 0


@dataclass
class Snapshot:
    """Everything the telemetry streams need, as of the latest flight-core step."""

    time_usec: int  # autopilot clock (simulated time in lockstep)
    armed: bool
    custom_mode: int
    landed_state: LandedState
    system_status: int  # MAV_STATE
    failsafe: bool
    # estimate (NED / FRD)
    q_ned_frd: tuple[float, float, float, float]
    rate_frd_rad_s: tuple[float, float, float]
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    local_position_valid: bool
    global_position_valid: bool
    home_valid: bool
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    # raw sensors (latest)
    accel_frd_m_s2: tuple[float, float, float]
    gyro_frd_rad_s: tuple[float, float, float]
    mag_frd_gauss: tuple[float, float, float]
    abs_pressure_hpa: float
    temperature_c: float
    gps_fix_type: int
    gps_satellites: int
    gps_eph_m: float
    gps_epv_m: float
    gps_lat_deg: float
    gps_lon_deg: float
    gps_alt_m: float
    gps_vel_ned_m_s: tuple[float, float, float]
    # battery
    battery_voltage_v: float
    battery_current_a: float
    battery_remaining_pct: int
    # control
    actuator_outputs: tuple[float, ...]  # motor commands 0..1, motors 1..4
    thrust_setpoint: float  # normalised collective thrust 0..1
    q_setpoint_ned_frd: tuple[float, float, float, float]
    rate_setpoint_frd_rad_s: tuple[float, float, float]
    pos_setpoint_ned_m: tuple[float, float, float]
    vel_setpoint_ned_m_s: tuple[float, float, float]
    # mission
    mission_seq: int
    mission_count: int
    sensors_healthy: bool = True
    prearm_ok: bool = False
    extra: dict = field(default_factory=dict)  # optional "home_ned_m": (x, y, z) of home


class AutopilotCore(Protocol):
    """What the MAVLink endpoint may ask of the flight core."""

    system_id: int

    def snapshot(self) -> Snapshot:
        """The state for telemetry, as of the latest step."""

    def arm(self, arm: bool, force: bool) -> tuple[MavResult, str]:
        """COMPONENT_ARM_DISARM; the string is a STATUSTEXT reason when rejected ('' if none)."""

    def set_mode(self, custom_mode: int) -> tuple[MavResult, str]:
        """DO_SET_MODE with a PX4 custom mode (already decoded from base/main/sub)."""

    def takeoff(self, alt_amsl_m: float | None) -> tuple[MavResult, str]:
        """NAV_TAKEOFF; None = MIS_TAKEOFF_ALT above home."""

    def land(self) -> tuple[MavResult, str]:
        """NAV_LAND at the current position."""

    def return_to_launch(self) -> tuple[MavResult, str]:
        """NAV_RETURN_TO_LAUNCH."""

    def mission_start(self, first_item: int) -> tuple[MavResult, str]:
        """MISSION_START: switch to AUTO.MISSION (and arm) if a valid mission is loaded.

        ``first_item`` is -1 when the command gave none (NaN): keep the current item.
        """

    def reposition(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float
    ) -> tuple[MavResult, str]:
        """DO_REPOSITION: hold at a new position."""

    def set_mission(self, items: list[MissionItem]) -> None:
        """Replace the stored mission (upload finished; [] = clear)."""

    def mission_items(self) -> list[MissionItem]:
        """The stored mission, for download."""

    def set_mission_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT; False if out of range."""

    def offboard_attitude(
        self,
        time_usec: int,
        q_ned_frd: tuple[float, float, float, float] | None,
        rate_frd_rad_s: tuple[float | None, float | None, float | None],
        thrust: float | None,
    ) -> tuple[bool, str]:
        """SET_ATTITUDE_TARGET, already decoded per type_mask (None = ignored).

        Returns (accepted, reason). Every accepted call is proof of offboard life.
        """

    def offboard_position(
        self,
        time_usec: int,
        pos_ned_m: tuple[float | None, float | None, float | None],
        vel_ned_m_s: tuple[float | None, float | None, float | None],
        acc_ned_m_s2: tuple[float | None, float | None, float | None],
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None,
    ) -> tuple[bool, str]:
        """SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, decoded per type_mask."""

    def param_changed(self, name: str, value: float) -> None:
        """A parameter was set; the core applies it (e.g. MIS_TAKEOFF_ALT, COM_OF_LOSS_T)."""

    def pop_statustext(self) -> list[tuple[int, str]]:
        """(MAV_SEVERITY, text) messages the core wants announced since the last call."""

    def pop_mission_reached(self) -> list[int]:
        """Optional: seqs of mission items reached since the last call (MISSION_ITEM_REACHED).

        The endpoint calls it if the core has it; otherwise it infers reached items from
        ``Snapshot.mission_seq`` advancing in AUTO.MISSION (which cannot see the last item).
        """
