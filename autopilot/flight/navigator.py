"""Setpoints for each flight mode (PX4 src/modules/navigator and the flight tasks of
mc_pos_control): takeoff, hold, land, return, mission and offboard. NED, SI, autopilot time.

* Takeoff: climb at MPC_TKO_SPEED to MIS_TAKEOFF_ALT above home (or the commanded altitude)
  at the current horizontal position; within NAV_MC_ALT_RAD of it -> Hold there.
* Hold (AUTO.LOITER, and POSCTL without sticks): stay at the stopping point of the moment
  the mode was entered (or at the takeoff/mission point that led to it).
* Land: hold horizontally, descend at MPC_Z_V_AUTO_DN, below MPC_LAND_ALT2 at MPC_LAND_SPEED.
* Return: climb to RTL_RETURN_ALT (or stay higher), fly home, descend to RTL_DESCEND_ALT,
  land.
* Mission: waypoint, takeoff, land, return and loiter items, item reached within its
  acceptance radius (param2, else NAV_ACC_RAD) and NAV_MC_ALT_RAD, hold time param1; when the
  vehicle is on the ground at mission start it first takes off vertically. At the end: Hold.
* Offboard: the latest validated setpoint (position/velocity/acceleration, attitude or
  body rates with thrust).
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass

from quadsil.autopilot.flight.core_api import MissionItem
from quadsil.autopilot.flight.estimator import Estimate
from quadsil.autopilot.flight.position_control import (
    PositionSetpoint,
    SetpointSmoother,
    SmootherLimits,
    empty_setpoint,
)
from quadsil.bridge.mavlink.px4_enums import Px4Mode
from quadsil.model.quaternion import (
    Quat,
    Vec3,
)

log = logging.getLogger(__name__)

NAN = float("nan")
#: Takeoff is complete within this distance of its altitude (then Hold takes over).
TAKEOFF_DONE_M = 0.15

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_NAV_LOITER_TIME = 19
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
NAV_COMMANDS = (
    MAV_CMD_NAV_WAYPOINT,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
)
FRAMES_GLOBAL_ABS = (0, 5)  # MAV_FRAME_GLOBAL, GLOBAL_INT
FRAMES_GLOBAL_REL = (3, 6, 10, 11)  # relative alt (terrain frames treated as relative)
FRAME_LOCAL_NED = 1
FRAME_MISSION = 2


class SetpointKind(enum.Enum):
    IDLE = 0  # armed on the ground: motors at idle
    POSITION = 1
    ATTITUDE = 2
    RATES = 3


@dataclass
class NavParams:
    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT
    takeoff_speed: float = 1.5  # MPC_TKO_SPEED
    land_speed: float = 0.7  # MPC_LAND_SPEED
    land_alt2_m: float = 5.0  # MPC_LAND_ALT2
    acc_rad_m: float = 2.0  # NAV_ACC_RAD (multicopter)
    alt_rad_m: float = 0.8  # NAV_MC_ALT_RAD
    rtl_return_alt_m: float = 60.0  # RTL_RETURN_ALT
    rtl_descend_alt_m: float = 30.0  # RTL_DESCEND_ALT
    rtl_land_delay_s: float = 0.0  # RTL_LAND_DELAY
    yaw_rate_max: float = math.radians(45.0)  # MPC_YAWRAUTO_MAX (rad/s)
    limits: SmootherLimits | None = None

    def __post_init__(self) -> None:
        if self.limits is None:
            self.limits = SmootherLimits()


@dataclass
class Home:
    valid: bool = False
    pos_ned: Vec3 = (0.0, 0.0, 0.0)
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_amsl_m: float = 0.0
    yaw: float = 0.0


class _Phase(enum.Enum):
    NONE = 0
    TAKEOFF = 1
    CRUISE = 2
    HOLD_TIME = 3
    LAND = 4
    RTL_CLIMB = 5
    RTL_RETURN = 6
    RTL_DESCEND = 7
    RTL_LAND = 8
    DONE = 9


class Navigator:
    def __init__(self, params: NavParams | None = None) -> None:
        self.p = params or NavParams()
        self.kind = SetpointKind.IDLE
        self.sp: PositionSetpoint = empty_setpoint()
        self.smoother = SetpointSmoother()
        self.target: Vec3 = (0.0, 0.0, 0.0)
        self.yaw_sp = 0.0
        self.descending = False
        self.takeoff_done = False  # the current takeoff finished: the core switches to Hold
        self._next_hold: Vec3 | None = None
        self._takeoff_z: float | None = None
        self._phase = _Phase.NONE
        self._lims = self.p.limits
        # offboard
        self.off_kind = SetpointKind.POSITION
        self.off_sp: PositionSetpoint = empty_setpoint()
        self.off_q: Quat | None = None
        self.off_rates: Vec3 = (0.0, 0.0, 0.0)
        self.off_thrust = 0.0
        self.off_yaw_rate = NAN
        # mission
        self.items: list[MissionItem] = []
        self.seq = 0
        self.reached: list[int] = []
        self.reached_pending: list[int] = []
        self.reached_count = 0
        self.mission_finished = False
        self._hold_until = 0
        self._speed_override: float | None = None
        self.mission_done_event = False

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def stopping_point(est: Estimate, acc: float = 3.0) -> Vec3:
        p, v = est.pos_ned, est.vel_ned
        return tuple(p[i] + v[i] * abs(v[i]) / (2 * acc) for i in range(3))  # type: ignore[return-value]

    def _start_smoother(self, est: Estimate, target: Vec3) -> None:
        self.smoother.reset(est.pos_ned, est.vel_ned)
        self.target = target

    def mission_valid(self) -> bool:
        if not self.items:
            return False
        return any(it.command in NAV_COMMANDS for it in self.items)

    def item_position(self, it: MissionItem, home: Home, est: Estimate) -> Vec3 | None:
        """NED target of a mission item (None components -> current position)."""
        origin = est.origin
        if origin is None:
            return None
        cur = est.pos_ned
        if it.frame == FRAME_LOCAL_NED:
            return (it.x / 1e4, it.y / 1e4, it.z)
        if it.frame == FRAME_MISSION:
            return cur
        if it.frame in FRAMES_GLOBAL_ABS:
            alt = it.z
        elif it.frame in FRAMES_GLOBAL_REL:
            alt = home.alt_amsl_m + it.z
        else:
            return None
        if it.x == 0 and it.y == 0:
            n, e = cur[0], cur[1]
        else:
            ned = origin.ned_from_geodetic(it.x / 1e7, it.y / 1e7, alt)
            n, e = float(ned[0]), float(ned[1])
        d = -(alt - origin.alt_m)
        return (n, e, d)

    # ------------------------------------------------------------------ mode entry
    def on_mode(self, mode: int, est: Estimate, home: Home, landed: bool) -> None:
        self.descending = False
        self.takeoff_done = False
        self.yaw_sp = est.yaw
        if mode in (Px4Mode.AUTO_LOITER, Px4Mode.POSCTL):
            tgt = self._next_hold if self._next_hold is not None else self.stopping_point(est)
            self._next_hold = None
            self._start_smoother(est, tgt)
        elif mode == Px4Mode.AUTO_TAKEOFF:
            z = self._takeoff_z
            if z is None:
                z = home.pos_ned[2] - self.p.takeoff_alt_m
            self._takeoff_z = None
            p = est.pos_ned
            self._start_smoother(est, (p[0], p[1], z))
        elif mode == Px4Mode.AUTO_LAND:
            p = self.stopping_point(est)
            self._start_smoother(est, (p[0], p[1], est.pos_ned[2]))
            self._phase = _Phase.LAND
        elif mode == Px4Mode.AUTO_RTL:
            self._rtl_start(est, home)
        elif mode == Px4Mode.AUTO_MISSION:
            self._mission_start(est, home, landed)
        elif mode == Px4Mode.OFFBOARD:
            p = est.pos_ned
            self.smoother.reset(p, est.vel_ned)

    def set_takeoff_altitude(self, z_ned: float | None) -> None:
        self._takeoff_z = z_ned

    def hold_next_at(self, pos: Vec3 | None) -> None:
        self._next_hold = pos

    # ------------------------------------------------------------------ RTL
    def _rtl_start(self, est: Estimate, home: Home) -> None:
        ret_z = home.pos_ned[2] - self.p.rtl_return_alt_m
        z = min(est.pos_ned[2], ret_z)  # NED: smaller = higher
        p = est.pos_ned
        self._rtl_z = z
        self._phase = _Phase.RTL_CLIMB
        self._start_smoother(est, (p[0], p[1], z))

    def _rtl_update(self, est: Estimate, home: Home, now: int) -> None:
        p = est.pos_ned
        h = home.pos_ned
        if self._phase == _Phase.RTL_CLIMB:
            if abs(p[2] - self._rtl_z) < self.p.alt_rad_m:
                self._phase = _Phase.RTL_RETURN
                self.target = (h[0], h[1], self._rtl_z)
        elif self._phase == _Phase.RTL_RETURN:
            if math.hypot(p[0] - h[0], p[1] - h[1]) < 1.0:
                self._phase = _Phase.RTL_DESCEND
                z = max(self._rtl_z, h[2] - self.p.rtl_descend_alt_m)
                self.target = (h[0], h[1], z)
                self._hold_until = 0
        elif self._phase == _Phase.RTL_DESCEND and abs(p[2] - self.target[2]) < self.p.alt_rad_m:
            if self._hold_until == 0:
                self._hold_until = now + int(max(0.0, self.p.rtl_land_delay_s) * 1e6)
            if now >= self._hold_until:
                self._phase = _Phase.RTL_LAND
        if self._phase == _Phase.RTL_LAND:
            self._land_setpoint(est, home, (h[0], h[1]))
        else:
            self._smooth_setpoint()

    # ------------------------------------------------------------------ mission
    def _mission_start(self, est: Estimate, home: Home, landed: bool) -> None:
        self.mission_finished = False
        self.seq = max(0, min(self.seq, len(self.items) - 1)) if self.items else 0
        p = est.pos_ned
        self._hold_until = 0
        if landed:
            # Take off vertically to the altitude of the first positional item.
            alt_z = home.pos_ned[2] - self.p.takeoff_alt_m
            for it in self.items[self.seq :]:
                if it.command in NAV_COMMANDS and it.command != MAV_CMD_NAV_RETURN_TO_LAUNCH:
                    tp = self.item_position(it, home, est)
                    if tp is not None:
                        alt_z = min(alt_z, tp[2])
                    break
            self._phase = _Phase.TAKEOFF
            self._start_smoother(est, (p[0], p[1], alt_z))
        else:
            self._phase = _Phase.NONE
            self.smoother.reset(p, est.vel_ned)
            self._mission_load_item(est, home)

    def _mission_load_item(self, est: Estimate, home: Home) -> None:
        """Set the target for self.seq, skipping non-navigation items."""
        while self.seq < len(self.items):
            it = self.items[self.seq]
            if it.command == MAV_CMD_DO_CHANGE_SPEED:
                if it.param2 > 0 and math.isfinite(it.param2):
                    self._speed_override = float(it.param2)
                self._mark_reached(self.seq)
                self.seq += 1
                continue
            if it.command not in NAV_COMMANDS:
                self._mark_reached(self.seq)
                self.seq += 1
                continue
            break
        if self.seq >= len(self.items):
            self.mission_finished = True
            self.mission_done_event = True
            self.seq = max(0, len(self.items) - 1)
            self._phase = _Phase.DONE
            return
        it = self.items[self.seq]
        self._hold_until = 0
        p = est.pos_ned
        if it.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._rtl_start(est, home)
            return
        tp = self.item_position(it, home, est) or p
        if it.command == MAV_CMD_NAV_TAKEOFF:
            self._phase = _Phase.TAKEOFF
            self.target = (p[0], p[1], tp[2])
        elif it.command == MAV_CMD_NAV_LAND:
            self._phase = _Phase.CRUISE
            self._land_xy = (tp[0], tp[1])
            self.target = (tp[0], tp[1], p[2])
        else:
            self._phase = _Phase.CRUISE
            self.target = tp

    def _mark_reached(self, seq: int) -> None:
        self.reached.append(seq)
        self.reached_pending.append(seq)
        self.reached_count += 1
        log.info("mission item %d reached", seq)

    def _steer_yaw(self, it: MissionItem, p: Vec3, dt: float) -> None:
        """Heading in missions (PX4 MPC_YAW_MODE 0): the item's yaw (param4, deg) if given,
        else towards the waypoint while farther than its acceptance radius; at most
        MPC_YAWRAUTO_MAX."""
        want = None
        if math.isfinite(it.param4) and it.command == MAV_CMD_NAV_WAYPOINT:
            want = math.radians(it.param4)
        else:
            dn, de = self.target[0] - p[0], self.target[1] - p[1]
            acc = it.param2 if (it.param2 > 0 and math.isfinite(it.param2)) else self.p.acc_rad_m
            if math.hypot(dn, de) > max(1.0, acc):
                want = math.atan2(de, dn)
        if want is None:
            return
        err = math.remainder(want - self.yaw_sp, 2 * math.pi)
        step = self.p.yaw_rate_max * dt
        self.yaw_sp = math.remainder(self.yaw_sp + max(-step, min(step, err)), 2 * math.pi)

    def _mission_update(
        self, est: Estimate, home: Home, now: int, landed: bool, dt: float = 0.0
    ) -> None:
        p = est.pos_ned
        ph = self._phase
        if ph == _Phase.DONE:
            self._smooth_setpoint()
            return
        if ph in (_Phase.RTL_CLIMB, _Phase.RTL_RETURN, _Phase.RTL_DESCEND, _Phase.RTL_LAND):
            self._rtl_update(est, home, now)
            if self._phase == _Phase.RTL_LAND and landed:
                self._finish_item(est, home)
            return
        if self.seq >= len(self.items):
            self._smooth_setpoint()
            return
        it = self.items[self.seq]
        if ph == _Phase.TAKEOFF:
            self._smooth_setpoint()
            if abs(p[2] - self.target[2]) < self.p.alt_rad_m and not landed:
                if it.command == MAV_CMD_NAV_TAKEOFF:
                    self._finish_item(est, home)
                else:
                    self._mission_load_item(est, home)
            return
        if ph == _Phase.LAND:
            self._land_setpoint(est, home, self._land_xy)
            if landed:
                self._finish_item(est, home)
            return
        if ph == _Phase.CRUISE:
            self._steer_yaw(it, p, dt)
            self._smooth_setpoint()
            acc = it.param2 if (it.param2 > 0 and math.isfinite(it.param2)) else self.p.acc_rad_m
            dh = math.hypot(p[0] - self.target[0], p[1] - self.target[1])
            dv = abs(p[2] - self.target[2])
            if dh < acc and dv < self.p.alt_rad_m:
                if it.command == MAV_CMD_NAV_LAND:
                    self._phase = _Phase.LAND
                    return
                hold = (
                    it.param1
                    if it.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_TIME)
                    else 0
                )
                if it.command == MAV_CMD_NAV_LOITER_UNLIM:
                    self._phase = _Phase.HOLD_TIME
                    self._hold_until = 2**62
                    self._mark_reached(self.seq)
                    return
                if hold and math.isfinite(hold) and hold > 0:
                    self._phase = _Phase.HOLD_TIME
                    self._hold_until = now + int(hold * 1e6)
                else:
                    self._finish_item(est, home)
            return
        if ph == _Phase.HOLD_TIME:
            self._smooth_setpoint()
            if now >= self._hold_until:
                self._finish_item(est, home)

    def _finish_item(self, est: Estimate, home: Home) -> None:
        self._mark_reached(self.seq)
        self.seq += 1
        self._mission_load_item(est, home)

    def set_mission(self, items: list[MissionItem]) -> None:
        self.items = list(items)
        self.seq = 0
        self.mission_finished = False
        self._speed_override = None

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.seq = seq
        self.mission_finished = False
        return True

    # ------------------------------------------------------------------ setpoints
    def _smooth_setpoint(self) -> None:
        s = self.smoother
        sp = self.sp
        sp.pos[:] = s.pos
        sp.vel[:] = s.vel
        sp.acc[0] = sp.acc[1] = sp.acc[2] = NAN
        sp.yaw = self.yaw_sp
        sp.yawspeed = NAN

    def _land_setpoint(self, est: Estimate, home: Home, xy: tuple[float, float]) -> None:
        """Hold xy, descend at the landing speed (position z left free)."""
        self.descending = True
        s = self.smoother
        self.target = (xy[0], xy[1], s.pos[2])
        sp = self.sp
        sp.pos[0], sp.pos[1] = s.pos[0], s.pos[1]
        sp.pos[2] = NAN
        sp.vel[0], sp.vel[1] = s.vel[0], s.vel[1]
        alt = home.pos_ned[2] - est.pos_ned[2]
        sp.vel[2] = self.p.land_speed if alt < self.p.land_alt2_m else self._lims.z_vel_dn
        sp.acc[0] = sp.acc[1] = sp.acc[2] = NAN
        sp.yaw = self.yaw_sp
        sp.yawspeed = NAN

    def update(
        self, now: int, dt: float, mode: int, est: Estimate, home: Home, landed: bool, armed: bool
    ) -> None:
        """Compute ``kind`` and the setpoint for this step."""
        self.descending = False
        lims = self._lims
        if self._speed_override is not None and mode == Px4Mode.AUTO_MISSION:
            lims = SmootherLimits(
                xy_vel=self._speed_override,
                z_vel_up=lims.z_vel_up,
                z_vel_dn=lims.z_vel_dn,
                xy_acc=lims.xy_acc,
                z_acc=lims.z_acc,
            )
        if mode == Px4Mode.AUTO_TAKEOFF:
            lims = SmootherLimits(
                lims.xy_vel, self.p.takeoff_speed, lims.z_vel_dn, lims.xy_acc, lims.z_acc
            )
        if mode == Px4Mode.OFFBOARD:
            self.kind = self.off_kind
            if self.off_kind == SetpointKind.POSITION:
                o = self.off_sp
                sp = self.sp
                sp.pos[:] = o.pos
                sp.vel[:] = o.vel
                sp.acc[:] = o.acc
                if math.isfinite(self.off_yaw_rate):
                    self.yaw_sp += self.off_yaw_rate * dt
                    sp.yaw = self.yaw_sp
                    sp.yawspeed = self.off_yaw_rate
                else:
                    sp.yaw = o.yaw if math.isfinite(o.yaw) else self.yaw_sp
                    sp.yawspeed = NAN
            return
        if not armed:
            self.kind = SetpointKind.IDLE
            return
        if mode in (Px4Mode.AUTO_LOITER, Px4Mode.POSCTL):
            if landed:
                self.kind = SetpointKind.IDLE
                self.smoother.reset(est.pos_ned)
                self.target = est.pos_ned
                return
            self.kind = SetpointKind.POSITION
            self.smoother.step(self.target, lims, dt)
            self._smooth_setpoint()
        elif mode == Px4Mode.AUTO_TAKEOFF:
            self.kind = SetpointKind.POSITION
            self.smoother.step(self.target, lims, dt)
            self._smooth_setpoint()
            if not landed and abs(est.pos_ned[2] - self.target[2]) < TAKEOFF_DONE_M:
                self.takeoff_done = True
        elif mode == Px4Mode.AUTO_LAND:
            if landed:
                self.kind = SetpointKind.IDLE
                return
            self.kind = SetpointKind.POSITION
            self.smoother.step(self.target, lims, dt)
            self._land_setpoint(est, home, (self.target[0], self.target[1]))
        elif mode == Px4Mode.AUTO_RTL:
            if landed and self._phase in (_Phase.RTL_LAND, _Phase.RTL_CLIMB):
                self.kind = SetpointKind.IDLE
                return
            self.kind = SetpointKind.POSITION
            self.smoother.step(self.target, lims, dt)
            self._rtl_update(est, home, now)
        elif mode == Px4Mode.AUTO_MISSION:
            if landed and self._phase in (_Phase.DONE, _Phase.LAND, _Phase.RTL_LAND):
                self.kind = SetpointKind.IDLE
                self._mission_update(est, home, now, landed)
                return
            self.kind = SetpointKind.POSITION
            self.smoother.step(self.target, lims, dt)
            self._mission_update(est, home, now, landed, dt)
        else:
            self.kind = SetpointKind.IDLE
