"""The embedded autopilot's flight core: :class:`FlightCore` implements
:class:`~quadsil.autopilot.flight.core_api.AutopilotCore`.

It owns the estimator, commander, navigator, the control cascade (position -> attitude ->
rate -> allocation), the battery model and reads its parameters from the ParamStore. It is
stepped once per id-0 HIL_SENSOR (:meth:`FlightCore.on_sensor`), whose time_usec is the
autopilot clock; everything time-based (auto-disarm, offboard loss, failsafes) runs on that
clock. Inside the core everything is NED/FRD (it stands in for PX4), so HIL data is used as
it comes off the wire.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
from math import isfinite
from typing import NamedTuple

from quadsil.autopilot.flight import estimator_step
from quadsil.autopilot.flight.attitude_control import (
    AttitudeControl,
    AttitudeGains,
)
from quadsil.autopilot.flight.battery import (
    Battery,
    BatteryParams,
)
from quadsil.autopilot.flight.commander import (
    Commander,
    CommanderParams,
    Severity,
)
from quadsil.autopilot.flight.control_allocator import (
    Allocation,
    RotorGeometry,
)
from quadsil.autopilot.flight.core_api import (
    MissionItem,
    Snapshot,
)
from quadsil.autopilot.flight.estimator import (
    EstimatorConfig,
    EstimatorKind,
    GpsSample,
    SensorEstimator,
    TruthEstimator,
)
from quadsil.autopilot.flight.navigator import (
    Home,
    Navigator,
    NavParams,
    SetpointKind,
)
from quadsil.autopilot.flight.position_control import (
    HoverThrustEstimator,
    PositionControl,
    PositionGains,
    SmootherLimits,
    body_z_to_attitude,
)
from quadsil.autopilot.flight.rate_control import (
    RateControl,
    RateGains,
)
from quadsil.bridge.mavlink.px4_enums import (
    LandedState,
    MavResult,
    Px4Mode,
)
from quadsil.model.quaternion import (
    Q_IDENTITY,
    Quat,
    Vec3,
    qnormalize,
)

log = logging.getLogger(__name__)

NAN = float("nan")
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 3, 4, 5
#: Period of the outer loops (commander, navigator, position control), microseconds.
POSITION_PERIOD_US = 8000

#: Offboard setpoint plausibility limits (PX4 rejects non-finite values; we also reject
#: values no multicopter can fly).
MAX_OFFBOARD_POS_M = 1.0e5
MAX_OFFBOARD_VEL_M_S = 50.0
MAX_OFFBOARD_ACC_M_S2 = 50.0
MAX_OFFBOARD_RATE_RAD_S = 20.0


class OdometryView(NamedTuple):
    """The fields of :class:`Snapshot` that ODOMETRY and the offboard lockstep read, with the
    same names and values (:meth:`FlightCore.odometry_view`)."""

    time_usec: int
    armed: bool
    custom_mode: int
    local_position_valid: bool
    q_ned_frd: Quat
    rate_frd_rad_s: Vec3
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3


class MissionView(NamedTuple):
    """The fields of :class:`Snapshot` the endpoint's mission-progress check reads (20 times
    a second), with the same names and values (:meth:`FlightCore.mission_view`)."""

    custom_mode: int
    mission_seq: int
    mission_count: int


class StreamView(NamedTuple):
    """The fields of :class:`Snapshot` the frequent telemetry streams read (the packers of
    :data:`quadsil.autopilot.mavlink.streams.VIEW_STREAMS`: PX4's 50 Hz GCS-link streams),
    with the same names and values (:meth:`FlightCore.stream_view`)."""

    time_usec: int
    q_ned_frd: Quat
    rate_frd_rad_s: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    local_position_valid: bool
    global_position_valid: bool
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    actuator_outputs: tuple[float, ...]
    thrust_setpoint: float
    q_setpoint_ned_frd: Quat
    rate_setpoint_frd_rad_s: Vec3
    pos_setpoint_ned_m: Vec3
    vel_setpoint_ned_m_s: Vec3


class AttitudeControllerKind(enum.Enum):
    PX4 = "px4"
    RFBL = "rfbl"


def _mag_declination_rad(lat_deg: float, lon_deg: float) -> float:
    """Declination of the field model the vehicle uses (PX4 looks it up in its WMM tables)."""
    from quadsil.vehicle.sensors.magnetometer import earth_field_ned_gauss

    n, e, _d = earth_field_ned_gauss(lat_deg, lon_deg)
    return math.atan2(e, n)


class _Params:
    """Reads parameters through the ParamStore with fallbacks for names it does not define."""

    def __init__(self, store) -> None:
        self.store = store

    def __call__(self, name: str, default: float) -> float:
        if self.store is None:
            return default
        try:
            v = float(self.store.get(name))
        except KeyError:
            return default
        return v if math.isfinite(v) else default


#: (attribute, PX4 parameter, fallback) of the plain float parameters, per component; the
#: converted ones (int, bool, degrees) are read one by one in :meth:`FlightCore.apply_params`.
_ParamTable = tuple[tuple[str, str, float], ...]
_COMMANDER_PARAMS: _ParamTable = (
    ("disarm_preflight_s", "COM_DISARM_PRFLT", 10.0),
    ("disarm_land_s", "COM_DISARM_LAND", 2.0),
    ("offboard_loss_s", "COM_OF_LOSS_T", 1.0),
    ("failsafe_action_s", "COM_FAIL_ACT_T", 5.0),
    ("bat_low", "BAT_LOW_THR", 0.15),
    ("bat_crit", "BAT_CRIT_THR", 0.07),
    ("bat_emergency", "BAT_EMERGEN_THR", 0.05),
)
_NAVIGATOR_PARAMS: _ParamTable = (
    ("takeoff_alt_m", "MIS_TAKEOFF_ALT", 2.5),
    ("takeoff_speed", "MPC_TKO_SPEED", 1.5),
    ("land_speed", "MPC_LAND_SPEED", 0.7),
    ("land_alt2_m", "MPC_LAND_ALT2", 5.0),
    ("acc_rad_m", "NAV_ACC_RAD", 2.0),
    ("alt_rad_m", "NAV_MC_ALT_RAD", 0.8),
    ("rtl_return_alt_m", "RTL_RETURN_ALT", 60.0),
    ("rtl_descend_alt_m", "RTL_DESCEND_ALT", 30.0),
    ("rtl_land_delay_s", "RTL_LAND_DELAY", 0.0),
)
_SMOOTHER_PARAMS: _ParamTable = (
    ("xy_vel", "MPC_XY_CRUISE", 5.0),
    ("z_vel_up", "MPC_Z_V_AUTO_UP", 3.0),
    ("z_vel_dn", "MPC_Z_V_AUTO_DN", 1.5),
    ("xy_acc", "MPC_ACC_HOR", 3.0),
    ("z_acc", "MPC_ACC_UP_MAX", 4.0),
)
_POSITION_PARAMS: _ParamTable = (
    ("xy_p", "MPC_XY_P", 0.95),
    ("z_p", "MPC_Z_P", 1.0),
    ("xy_vel_p", "MPC_XY_VEL_P_ACC", 1.8),
    ("xy_vel_i", "MPC_XY_VEL_I_ACC", 0.4),
    ("xy_vel_d", "MPC_XY_VEL_D_ACC", 0.2),
    ("z_vel_p", "MPC_Z_VEL_P_ACC", 4.0),
    ("z_vel_i", "MPC_Z_VEL_I_ACC", 2.0),
    ("z_vel_d", "MPC_Z_VEL_D_ACC", 0.0),
    ("xy_vel_max", "MPC_XY_VEL_MAX", 12.0),
    ("z_vel_max_up", "MPC_Z_VEL_MAX_UP", 3.0),
    ("z_vel_max_dn", "MPC_Z_VEL_MAX_DN", 1.5),
)


def _read_into(target: object, table: _ParamTable, p: _Params) -> None:
    """Set each attribute of ``target`` named in ``table`` to its parameter's value."""
    for attr, name, fallback in table:
        setattr(target, attr, p(name, fallback))


def _load_kernels() -> None:
    """Compile the core's numba kernels, or load them from the cache, before the first step
    (estimator, attitude and rate control, allocation; about 0.3 s from the cache, seconds to
    compile)."""
    estimator_step.load()
    AttitudeControl().update(Q_IDENTITY, Q_IDENTITY, 0.0)
    RateControl().update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.004, True)
    Allocation().allocate((0.0, 0.0, 0.0), 0.5)


class FlightCore:
    """The flight core (see module doc). ``params`` is a ParamStore (``get(name)``)."""

    def __init__(
        self,
        params,
        instance: int = 0,
        estimator: EstimatorKind | str = EstimatorKind.EKF,
        attitude_controller: AttitudeControllerKind | str = AttitudeControllerKind.PX4,
        airframe: str | None = "iris",
    ) -> None:
        _load_kernels()
        self.instance = instance
        self.system_id = instance + 1
        self.params = params
        self._p = _Params(params)
        self.estimator_kind = EstimatorKind(estimator)
        self.attitude_kind = AttitudeControllerKind(attitude_controller)
        if self.estimator_kind == EstimatorKind.TRUTH:
            self.estimator = TruthEstimator()
        else:
            self.estimator = SensorEstimator(EstimatorConfig(), declination_fn=_mag_declination_rad)
        self.est = self.estimator.est
        self.commander = Commander()
        self.commander.on_mode_change = self._on_mode_change
        self.commander.on_arm = self._on_arm
        self.nav = Navigator()
        self.home = Home()
        self.battery = Battery()
        self.airframe_name = airframe
        geom = RotorGeometry()
        hover = 0.5
        if airframe:
            hover, geom = self._airframe_defaults(airframe, params, hover, geom)
        hover = self._p("MPC_THR_HOVER", hover)
        self.posctl = PositionControl(PositionGains(), hover_thrust=hover)
        self.hte = HoverThrustEstimator(hover)
        self.attctl = AttitudeControl(AttitudeGains())
        self.ratectl = RateControl(RateGains())
        self.alloc = Allocation(geom)
        self.rfbl = None
        if self.attitude_kind == AttitudeControllerKind.RFBL:
            from quadsil.autopilot.flight.rfbl_attitude import RfblAttitude

            self.rfbl = RfblAttitude(airframe or "iris", geom)
        self.apply_params()
        # state
        self.time_usec = 0
        self._last_step_usec: int | None = None
        self._last_slow_usec = 0
        self.motors: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.thrust_sp = 0.0
        self.q_sp: Quat = Q_IDENTITY
        self.rate_sp: Vec3 = (0.0, 0.0, 0.0)
        self.acc_frd: Vec3 = (0.0, 0.0, -9.81)
        self.gyro_frd: Vec3 = (0.0, 0.0, 0.0)
        self.mag_frd: Vec3 = (0.0, 0.0, 0.0)
        self.pressure_hpa = 0.0
        self.temperature_c = 15.0
        self.gps: GpsSample | None = None
        self.sensor_count = 0

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _airframe_defaults(name: str, params, hover: float, geom: RotorGeometry):
        """The airframe's defaults, as a PX4 airframe file sets them: MPC_THR_HOVER becomes
        the airframe's hover command (``param set-default``, so the parameter reads the hover
        thrust the core flies with) and the CA geometry (PX4's iris numbers for iris/x500, the
        model's own otherwise)."""
        try:
            from quadsil.vehicle.flight_vehicle import flight_airframe

            af = flight_airframe(name)
        except (ImportError, KeyError) as exc:
            log.warning("airframe %s unknown to the autopilot (%s): defaults", name, exc)
            return hover, geom
        with contextlib.suppress(AttributeError, ValueError):
            hover = min(0.8, max(0.1, float(af.hover_command())))
            if hasattr(params, "set_default"):
                params.set_default("MPC_THR_HOVER", hover)
        if name not in ("iris", "x500"):
            from quadsil.bridge.frames import flu_to_frd

            px, py, km = [], [], []
            for r in af.rotors:
                p = flu_to_frd(r.position_flu_m)
                px.append(float(p[0]))
                py.append(float(p[1]))
                km.append(0.05 * int(r.spin))
            geom = RotorGeometry(tuple(px), tuple(py), tuple(km))
        return hover, geom

    def apply_params(self) -> None:
        """(Re)read every parameter the core uses."""
        p = self._p
        cp: CommanderParams = self.commander.p
        _read_into(cp, _COMMANDER_PARAMS, p)
        cp.offboard_loss_act = int(p("COM_OBL_RC_ACT", 0))
        cp.low_bat_act = int(p("COM_LOW_BAT_ACT", 3))
        cp.armable = int(p("COM_ARMABLE", 1)) != 0
        npar: NavParams = self.nav.p
        _read_into(npar, _NAVIGATOR_PARAMS, p)
        npar.yaw_rate_max = math.radians(p("MPC_YAWRAUTO_MAX", 45.0))
        lim: SmootherLimits = npar.limits
        _read_into(lim, _SMOOTHER_PARAMS, p)
        g: PositionGains = self.posctl.gains
        _read_into(g, _POSITION_PARAMS, p)
        g.tilt_max_rad = math.radians(p("MPC_TILTMAX_AIR", 45.0))
        g.thr_min = p("MPC_THR_MIN", 0.12)
        g.thr_max = p("MPC_THR_MAX", 1.0)
        ag: AttitudeGains = self.attctl.gains
        ag.p = (p("MC_ROLL_P", 6.5), p("MC_PITCH_P", 6.5), p("MC_YAW_P", 2.8))
        ag.yaw_weight = p("MC_YAW_WEIGHT", 0.4)
        ag.rate_max = tuple(
            math.radians(p(n, d))
            for n, d in (
                ("MC_ROLLRATE_MAX", 220.0),
                ("MC_PITCHRATE_MAX", 220.0),
                ("MC_YAWRATE_MAX", 200.0),
            )
        )
        rg: RateGains = self.ratectl.gains
        axes = ("ROLLRATE", "PITCHRATE", "YAWRATE")
        dflt_p, dflt_i, dflt_d = (0.15, 0.15, 0.2), (0.2, 0.2, 0.1), (0.003, 0.003, 0.0)
        rg.p = tuple(p(f"MC_{a}_P", dflt_p[i]) for i, a in enumerate(axes))
        rg.i = tuple(p(f"MC_{a}_I", dflt_i[i]) for i, a in enumerate(axes))
        rg.d = tuple(p(f"MC_{a}_D", dflt_d[i]) for i, a in enumerate(axes))
        rg.k = tuple(p(f"MC_{a}_K", 1.0) for a in axes)
        rg.int_lim = (p("MC_RR_INT_LIM", 0.3), p("MC_PR_INT_LIM", 0.3), p("MC_YR_INT_LIM", 0.3))
        bp: BatteryParams = self.battery.params
        bp.n_cells = int(p("BAT1_N_CELLS", 4))
        bp.v_charged = p("BAT1_V_CHARGED", 4.05)
        bp.v_empty = p("BAT1_V_EMPTY", 3.5)
        cap = p("BAT1_CAPACITY", 5000.0)
        bp.capacity_mah = cap if cap > 0 else 5000.0
        bp.drain_s = p("SIM_BAT_DRAIN", 0.0)
        bp.min_pct = p("SIM_BAT_MIN_PCT", 0.0)
        if isinstance(self.estimator, SensorEstimator):
            self.estimator.cfg.req_gps_s = p("EKF2_REQ_GPS_H", 10.0)
            cfg = self.estimator.cfg
            cfg.kinematic_output = bool(int(p("QS_EKF_KIN_OUT", 0)))
            cfg.kin_tau_pos_s = p("QS_EKF_KIN_TAUP", 0.05)
            cfg.kin_tau_vel_s = p("QS_EKF_KIN_TAUV", 0.10)

    def restart(self) -> None:
        """The simulator restarted (its clock went back): start over as a freshly booted
        autopilot (new estimate, disarmed, no home) but keep the mission and parameters."""
        log.warning("simulator restarted: estimator, commander and controllers reset")
        if self.estimator_kind == EstimatorKind.TRUTH:
            self.estimator = TruthEstimator()
        else:
            self.estimator = SensorEstimator(EstimatorConfig(), declination_fn=_mag_declination_rad)
        self.est = self.estimator.est
        items = self.nav.items
        texts = self.commander.pop_statustext()
        self.commander = Commander(self.commander.p)
        self.commander.on_mode_change = self._on_mode_change
        self.commander.on_arm = self._on_arm
        for sev, text in texts:
            self.commander.announce(sev, text)
        self.commander.announce(Severity.WARNING, "Simulator restarted: estimator reset")
        self.nav = Navigator(self.nav.p)
        self.nav.set_mission(items)
        self.home = Home()
        self.posctl.reset()
        self.ratectl.reset()
        if self.rfbl is not None:
            self.rfbl.reset()
        self.apply_params()
        self._last_step_usec = None
        self._last_slow_usec = 0
        self.motors = (0.0, 0.0, 0.0, 0.0)
        self.thrust_sp = 0.0

    # ------------------------------------------------------------------ commander hooks
    def _on_mode_change(self, prev: int, new: int) -> None:
        self.nav.on_mode(new, self.est, self.home, self.commander.landed)

    def _on_arm(self, armed: bool) -> None:
        if armed:
            self._set_home()
            self.commander.set_arm_z(self.est.pos_ned[2])
            self.posctl.reset()
            self.ratectl.reset()
            self.nav.on_mode(self.commander.mode, self.est, self.home, True)
        else:
            self.posctl.reset()
            self.ratectl.reset()

    def _set_home(self) -> None:
        e = self.est
        if not e.global_valid:
            return
        self.home = Home(True, e.pos_ned, e.lat_deg, e.lon_deg, e.alt_amsl_m, e.yaw)
        self.commander.home_valid = True
        log.info("home set at %.7f %.7f %.2f m", e.lat_deg, e.lon_deg, e.alt_amsl_m)

    # ------------------------------------------------------------------ HIL inputs
    def on_gps(self, g: GpsSample) -> None:
        self.gps = g
        self.estimator.on_gps(self.time_usec, g)

    def on_truth(self, q, rate_frd, lat_deg, lon_deg, alt_m, vel_ned) -> None:
        if isinstance(self.estimator, TruthEstimator):
            self.estimator.on_truth(self.time_usec, q, rate_frd, lat_deg, lon_deg, alt_m, vel_ned)

    def on_sensor(
        self,
        time_usec: int,
        acc_frd: Vec3,
        gyro_frd: Vec3,
        mag_frd: Vec3 | None,
        baro_hpa: float | None,
        temperature_c: float | None = None,
    ) -> tuple[float, float, float, float]:
        """One autopilot step at ``time_usec``; returns motor commands 1..4 in [0, 1]."""
        self.time_usec = time_usec
        self.sensor_count += 1
        self.acc_frd, self.gyro_frd = acc_frd, gyro_frd
        if mag_frd is not None:
            self.mag_frd = mag_frd
        if baro_hpa is not None:
            self.pressure_hpa = baro_hpa
        if temperature_c is not None:
            self.temperature_c = temperature_c
        dt = 0.004
        if self._last_step_usec is not None:
            dt = (time_usec - self._last_step_usec) * 1e-6
            if not 0.0 < dt < 0.1:
                dt = 0.004
        self._last_step_usec = time_usec
        est = self.est
        self.estimator.on_sensor(time_usec, acc_frd, gyro_frd, mag_frd, baro_hpa)
        if est.global_valid and not self.home.valid:
            self._set_home()
        com = self.commander
        com.attitude_valid = est.attitude_valid
        com.local_valid = est.local_valid
        com.mission_valid = bool(self.nav.items) and self.nav.mission_valid()
        # Outer loops (commander, navigator, position control) at POSITION_PERIOD_US, as PX4
        # runs them on the estimator's ~100 Hz output; attitude/rate control every step.
        slow_dt = (time_usec - self._last_slow_usec) * 1e-6 if self._last_slow_usec else 0.0
        if self._last_slow_usec and 0.0 <= slow_dt < POSITION_PERIOD_US * 0.9e-6:
            self.motors = self._control(dt, None)
            return self.motors
        if not 0.0 < slow_dt < 0.1:
            slow_dt = dt
        self._last_slow_usec = time_usec
        self.battery.update(slow_dt, self.motors, com.armed)
        com.battery_soc = self.battery.soc
        h = self.posctl.hover_thrust
        g = self.posctl.gains
        thrust_low = self.thrust_sp < g.thr_min + 0.3 * (h - g.thr_min)
        com.update(
            time_usec, est.pos_ned[2], est.vel_ned, self.thrust_sp, self.nav.descending, thrust_low
        )
        nav = self.nav
        nav.update(time_usec, slow_dt, com.mode, est, self.home, com.landed, com.armed)
        if nav.takeoff_done and com.mode == Px4Mode.AUTO_TAKEOFF:
            nav.hold_next_at(nav.target)
            com.switch_internal(Px4Mode.AUTO_LOITER, "Takeoff complete, holding")
        if nav.mission_done_event:
            nav.mission_done_event = False
            if com.mode == Px4Mode.AUTO_MISSION:
                com.announce(Severity.INFO, "Mission finished")
                if not com.landed:
                    nav.hold_next_at(tuple(nav.smoother.pos))
                    com.switch_internal(Px4Mode.AUTO_LOITER)
        self.motors = self._control(dt, slow_dt)
        return self.motors

    # ------------------------------------------------------------------ control cascade
    def _control(self, dt: float, slow_dt: float | None) -> tuple[float, float, float, float]:
        """Attitude, rate and allocation every step; the position controller only on outer-loop
        steps (``slow_dt`` given), otherwise its last attitude/thrust setpoint is kept."""
        com = self.commander
        est = self.est
        nav = self.nav
        if not com.armed or not est.attitude_valid:
            self.thrust_sp = 0.0
            self.posctl.reset()
            self.ratectl.reset()
            self.q_sp = est.q
            self.rate_sp = (0.0, 0.0, 0.0)
            return (0.0, 0.0, 0.0, 0.0)
        kind = nav.kind
        landed = com.landed
        yawspeed_ff = 0.0
        if kind == SetpointKind.IDLE:
            self.thrust_sp = 0.0
            self.posctl.reset()
            self.ratectl.reset()
            self.q_sp = est.q
            self.rate_sp = (0.0, 0.0, 0.0)
            return (0.0, 0.0, 0.0, 0.0)
        if kind == SetpointKind.POSITION and slow_dt is None:
            if math.isfinite(nav.sp.yawspeed):
                yawspeed_ff = nav.sp.yawspeed
        elif kind == SetpointKind.POSITION:
            pdt = slow_dt
            if not est.local_valid:
                # No position: keep level at hover thrust and descend slowly (PX4: descend).
                body_z, thrust = (0.0, 0.0, 1.0), self.posctl.hover_thrust * 0.9
            else:
                body_z, thrust = self.posctl.update(nav.sp, est.pos_ned, est.vel_ned, pdt)
            yaw = nav.sp.yaw if math.isfinite(nav.sp.yaw) else est.yaw
            self.q_sp = body_z_to_attitude(body_z, yaw)
            self.thrust_sp = thrust
            if math.isfinite(nav.sp.yawspeed):
                yawspeed_ff = nav.sp.yawspeed
            if not landed and pdt > 0:
                self.posctl.set_hover_thrust(self.hte.update(thrust, est.acc_ned[2], pdt))
        elif kind == SetpointKind.ATTITUDE:
            self.q_sp = nav.off_q or est.q
            self.thrust_sp = nav.off_thrust
            if math.isfinite(nav.off_yaw_rate):
                yawspeed_ff = nav.off_yaw_rate
        if kind == SetpointKind.RATES:
            self.rate_sp = nav.off_rates
            self.thrust_sp = nav.off_thrust
            torque = self.ratectl.update(
                est.rate_frd, self.rate_sp, dt, landed, self.alloc.sat_pos, self.alloc.sat_neg
            )
        elif self.rfbl is not None:
            self.rate_sp = self.attctl.update(est.q, self.q_sp, yawspeed_ff)
            torque = self.rfbl.torque(est, self.q_sp, self.rate_sp, dt, landed)
        else:
            self.rate_sp = self.attctl.update(est.q, self.q_sp, yawspeed_ff)
            torque = self.ratectl.update(
                est.rate_frd, self.rate_sp, dt, landed, self.alloc.sat_pos, self.alloc.sat_neg
            )
        motors = self.alloc.allocate(torque, self.thrust_sp)
        if self.rfbl is not None and kind != SetpointKind.RATES:  # RFBL: torque given (anti-windup)
            self.rfbl.applied(motors)
        return motors

    # ------------------------------------------------------------------ AutopilotCore
    def odometry_view(self) -> OdometryView:
        """What :meth:`snapshot` would say about time, arming, mode and the local estimate,
        without building the whole Snapshot (about a tenth of its cost): in the offboard
        lockstep the endpoint sends ODOMETRY on every 250 Hz step, mostly with nothing else
        due."""
        est = self.est
        com = self.commander
        return OdometryView(self.time_usec, com.armed, int(com.mode), est.local_valid, est.q,
                            est.rate_frd, est.pos_ned, est.vel_ned)  # fmt: skip

    def mission_view(self) -> MissionView:
        """What :meth:`snapshot` would say about the mode and the mission's progress, without
        building the whole Snapshot (autopilot/mavlink/mission_progress.py checks it at
        20 Hz)."""
        return MissionView(int(self.commander.mode), self.nav.seq, len(self.nav.items))

    def _position_setpoints(self) -> tuple[Vec3, Vec3]:
        """The position and velocity setpoints the streams report (NaN without a position
        setpoint)."""
        if self.nav.kind == SetpointKind.POSITION:
            return tuple(self.nav.sp.pos), self.posctl.vel_sp
        return (NAN, NAN, NAN), (NAN, NAN, NAN)

    def _alt_rel_m(self) -> float:
        """Altitude above home (0 before home is set)."""
        h = self.home
        return (self.est.alt_amsl_m - h.alt_amsl_m) if h.valid else 0.0

    def stream_view(self) -> StreamView:
        """What :meth:`snapshot` would say to the frequent streams (:class:`StreamView`),
        without building the whole Snapshot: PX4's GCS link streams seven of them at 50 Hz,
        most polls nothing else."""
        est = self.est
        pos_sp, vel_sp = self._position_setpoints()
        return StreamView(self.time_usec, est.q, est.rate_frd, est.roll, est.pitch, est.yaw,
                          est.local_valid, est.global_valid, est.pos_ned, est.vel_ned,
                          est.lat_deg, est.lon_deg, est.alt_amsl_m, self._alt_rel_m(),
                          self.motors, self.thrust_sp, self.q_sp, self.rate_sp, pos_sp,
                          vel_sp)  # fmt: skip

    def snapshot(self) -> Snapshot:
        est = self.est
        com = self.commander
        g = self.gps
        b = self.battery
        h = self.home
        failsafe = com.failsafe
        status = MAV_STATE_STANDBY
        if com.armed:
            status = MAV_STATE_CRITICAL if failsafe else MAV_STATE_ACTIVE
        pos_sp, vel_sp = self._position_setpoints()
        return Snapshot(
            time_usec=self.time_usec,
            armed=com.armed,
            custom_mode=int(com.mode),
            landed_state=com.landed_state if com.armed else LandedState.ON_GROUND,
            system_status=status,
            failsafe=failsafe,
            q_ned_frd=est.q,
            rate_frd_rad_s=est.rate_frd,
            roll_rad=est.roll,
            pitch_rad=est.pitch,
            yaw_rad=est.yaw,
            pos_ned_m=est.pos_ned,
            vel_ned_m_s=est.vel_ned,
            lat_deg=est.lat_deg,
            lon_deg=est.lon_deg,
            alt_amsl_m=est.alt_amsl_m,
            alt_rel_m=self._alt_rel_m(),
            local_position_valid=est.local_valid,
            global_position_valid=est.global_valid,
            home_valid=h.valid,
            home_lat_deg=h.lat_deg,
            home_lon_deg=h.lon_deg,
            home_alt_amsl_m=h.alt_amsl_m,
            accel_frd_m_s2=self.acc_frd,
            gyro_frd_rad_s=self.gyro_frd,
            mag_frd_gauss=self.mag_frd,
            abs_pressure_hpa=self.pressure_hpa,
            temperature_c=self.temperature_c,
            gps_fix_type=g.fix_type if g else 0,
            gps_satellites=g.satellites if g else 0,
            gps_eph_m=g.eph_m if g else 99.99,
            gps_epv_m=g.epv_m if g else 99.99,
            gps_lat_deg=g.lat_deg if g else 0.0,
            gps_lon_deg=g.lon_deg if g else 0.0,
            gps_alt_m=g.alt_m if g else 0.0,
            gps_vel_ned_m_s=g.vel_ned if g else (0.0, 0.0, 0.0),
            battery_voltage_v=b.voltage_v,
            battery_current_a=b.current_a,
            battery_remaining_pct=b.remaining_pct,
            actuator_outputs=self.motors,
            thrust_setpoint=self.thrust_sp,
            q_setpoint_ned_frd=self.q_sp,
            rate_setpoint_frd_rad_s=self.rate_sp,
            pos_setpoint_ned_m=pos_sp,
            vel_setpoint_ned_m_s=vel_sp,
            mission_seq=self.nav.seq,
            mission_count=len(self.nav.items),
            sensors_healthy=self.sensor_count > 0,
            prearm_ok=com._prearm_failure() == "",
            extra={
                "mission_reached_seq": self.nav.reached[-1] if self.nav.reached else -1,
                "mission_reached_count": self.nav.reached_count,
                "mission_finished": self.nav.mission_finished,
                "hover_thrust": self.posctl.hover_thrust,
                "home_ned_m": h.pos_ned,
                "home_yaw_rad": h.yaw,
                "estimator": self.estimator_kind.value,
                "ekf_origin": self._ekf_origin(),
            },
        )

    def _ekf_origin(self) -> tuple[float, float, float, int] | None:
        """(lat, lon, alt AMSL, time set) of the local frame's origin once the position is
        valid (PX4 sends GPS_GLOBAL_ORIGIN only with xy_global and z_global)."""
        est = self.est
        o = est.origin
        if o is None or not est.local_valid:
            return None
        return o.lat_deg, o.lon_deg, o.alt_m, est.origin_time_usec

    def arm(self, arm: bool, force: bool) -> tuple[MavResult, str]:
        return self.commander.arm(arm, force)

    def set_mode(self, custom_mode: int) -> tuple[MavResult, str]:
        try:
            mode = Px4Mode(int(custom_mode))
        except ValueError:
            reason = f"Unsupported mode 0x{int(custom_mode) & 0xFFFFFFFF:08x}"
            self.commander.announce(Severity.CRITICAL, reason)
            return MavResult.UNSUPPORTED, reason
        needs_pos = self.nav.off_kind == SetpointKind.POSITION
        if mode == Px4Mode.AUTO_MISSION and self.commander.mode != Px4Mode.AUTO_MISSION:
            self.nav.mission_finished = False
        return self.commander.set_mode(mode, needs_pos)

    def takeoff(self, alt_amsl_m: float | None) -> tuple[MavResult, str]:
        com = self.commander
        if alt_amsl_m is not None and math.isfinite(alt_amsl_m) and self.est.origin is not None:
            z = -(alt_amsl_m - self.est.origin.alt_m)
            if z > self.home.pos_ned[2] - 0.5:
                reason = "Takeoff denied! altitude below home"
                com.announce(Severity.CRITICAL, reason)
                return MavResult.DENIED, reason
            self.nav.set_takeoff_altitude(z)
        else:
            self.nav.set_takeoff_altitude(None)
        if com.mode == Px4Mode.AUTO_TAKEOFF:
            return MavResult.ACCEPTED, ""
        res, reason = com.set_mode(Px4Mode.AUTO_TAKEOFF)
        if res != MavResult.ACCEPTED:
            reason = reason or "Takeoff denied! Please disarm and retry"
        return res, reason

    def land(self) -> tuple[MavResult, str]:
        if self.commander.mode == Px4Mode.AUTO_LAND:
            return MavResult.ACCEPTED, ""
        res, reason = self.commander.set_mode(Px4Mode.AUTO_LAND)
        if res == MavResult.ACCEPTED:
            self.commander.announce(Severity.INFO, "Landing at current position")
        return res, reason

    def return_to_launch(self) -> tuple[MavResult, str]:
        com = self.commander
        if com.mode == Px4Mode.AUTO_RTL:
            return MavResult.TEMPORARILY_REJECTED, "Already returning"
        res, reason = com.set_mode(Px4Mode.AUTO_RTL)
        if res == MavResult.ACCEPTED:
            com.announce(Severity.INFO, "Returning to launch")
        return res, reason

    def mission_start(self, first_item: int) -> tuple[MavResult, str]:
        com = self.commander
        if not self.nav.mission_valid():
            reason = "Mission start denied: no valid mission"
            com.announce(Severity.CRITICAL, reason)
            return MavResult.DENIED, reason
        if 0 <= first_item < len(self.nav.items):
            self.nav.set_current(first_item)
        if not com.armed:
            res, reason = com.arm(True, False)
            if res != MavResult.ACCEPTED:
                return res, reason
        self.nav.mission_finished = False
        if com.mode == Px4Mode.AUTO_MISSION:
            self.nav.on_mode(Px4Mode.AUTO_MISSION, self.est, self.home, com.landed)
            return MavResult.ACCEPTED, ""
        return com.set_mode(Px4Mode.AUTO_MISSION)

    def reposition(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float
    ) -> tuple[MavResult, str]:
        com = self.commander
        est = self.est
        if est.origin is None or not est.local_valid:
            return MavResult.TEMPORARILY_REJECTED, "Reposition denied: no position"
        cur = est.pos_ned
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg)):
            n, e = cur[0], cur[1]
        else:
            ned = est.origin.ned_from_geodetic(lat_deg, lon_deg, est.alt_amsl_m)
            n, e = float(ned[0]), float(ned[1])
        d = -(alt_amsl_m - est.origin.alt_m) if math.isfinite(alt_amsl_m) else cur[2]
        if not com.armed or com.landed:
            reason = "Reposition denied: not flying"
            com.announce(Severity.CRITICAL, reason)
            return MavResult.TEMPORARILY_REJECTED, reason
        if com.mode == Px4Mode.AUTO_LOITER:
            self.nav.target = (n, e, d)
            return MavResult.ACCEPTED, ""
        self.nav.hold_next_at((n, e, d))
        res = com.set_mode(Px4Mode.AUTO_LOITER)
        if res[0] != MavResult.ACCEPTED:
            self.nav.hold_next_at(None)
        return res

    def set_mission(self, items: list[MissionItem]) -> None:
        self.nav.set_mission(items)
        self.commander.mission_valid = self.nav.mission_valid()

    def mission_items(self) -> list[MissionItem]:
        return list(self.nav.items)

    def set_mission_current(self, seq: int) -> bool:
        ok = self.nav.set_current(seq)
        if ok and self.commander.mode == Px4Mode.AUTO_MISSION:
            self.nav.on_mode(Px4Mode.AUTO_MISSION, self.est, self.home, self.commander.landed)
        return ok

    def _reject(self, reason: str) -> tuple[bool, str]:
        log.warning("offboard setpoint rejected: %s", reason)
        return False, reason

    def offboard_attitude(
        self,
        time_usec: int,
        q_ned_frd: tuple[float, float, float, float] | None,
        rate_frd_rad_s: tuple[float | None, float | None, float | None],
        thrust: float | None,
    ) -> tuple[bool, str]:
        if q_ned_frd is not None:
            if len(q_ned_frd) != 4:
                return self._reject("Offboard attitude rejected: quaternion not finite")
            q0, q1, q2, q3 = q_ned_frd
            if not (isfinite(q0) and isfinite(q1) and isfinite(q2) and isfinite(q3)):
                return self._reject("Offboard attitude rejected: quaternion not finite")
            n = math.sqrt(sum((q0 * q0, q1 * q1, q2 * q2, q3 * q3)))
            if not 0.9 < n < 1.1:
                return self._reject("Offboard attitude rejected: quaternion not unit")
        for r in rate_frd_rad_s:
            if r is not None and (not isfinite(r) or abs(r) > MAX_OFFBOARD_RATE_RAD_S):
                return self._reject("Offboard attitude rejected: body rate out of range")
        if thrust is not None and (not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0):
            return self._reject("Offboard attitude rejected: thrust outside 0..1")
        if q_ned_frd is None and any(r is None for r in rate_frd_rad_s[:2]):
            return self._reject("Offboard attitude rejected: neither attitude nor rates")
        nav = self.nav
        self.commander.offboard_heartbeat(self.time_usec)
        self.commander.now = self.time_usec
        if q_ned_frd is not None:
            nav.off_kind = SetpointKind.ATTITUDE
            nav.off_q = qnormalize((float(q0), float(q1), float(q2), float(q3)))
            yr = rate_frd_rad_s[2]
            nav.off_yaw_rate = float(yr) if yr is not None else NAN
        else:
            nav.off_kind = SetpointKind.RATES
            nav.off_rates = tuple(float(r) if r is not None else 0.0 for r in rate_frd_rad_s)
        if thrust is not None:
            nav.off_thrust = float(thrust)
        return True, ""

    def offboard_position(
        self,
        time_usec: int,
        pos_ned_m: tuple[float | None, float | None, float | None],
        vel_ned_m_s: tuple[float | None, float | None, float | None],
        acc_ned_m_s2: tuple[float | None, float | None, float | None],
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None,
    ) -> tuple[bool, str]:
        groups = (
            ("position", pos_ned_m, MAX_OFFBOARD_POS_M),
            ("velocity", vel_ned_m_s, MAX_OFFBOARD_VEL_M_S),
            ("acceleration", acc_ned_m_s2, MAX_OFFBOARD_ACC_M_S2),
        )
        given = False
        for name, vals, lim in groups:
            for v in vals:
                if v is None:
                    continue
                given = True
                if not math.isfinite(v):
                    return self._reject(f"Offboard {name} rejected: not finite")
                if abs(v) > lim:
                    return self._reject(f"Offboard {name} rejected: out of range")
        for name, v in (("yaw", yaw_rad), ("yaw rate", yaw_rate_rad_s)):
            if v is not None and not math.isfinite(v):
                return self._reject(f"Offboard {name} rejected: not finite")
        if yaw_rate_rad_s is not None and abs(yaw_rate_rad_s) > MAX_OFFBOARD_RATE_RAD_S:
            return self._reject("Offboard yaw rate rejected: out of range")
        if not given:
            return self._reject("Offboard setpoint rejected: no position, velocity or acceleration")
        nav = self.nav
        self.commander.offboard_heartbeat(self.time_usec)
        self.commander.now = self.time_usec
        nav.off_kind = SetpointKind.POSITION
        sp = nav.off_sp
        for i in range(3):
            sp.pos[i] = NAN if pos_ned_m[i] is None else float(pos_ned_m[i])
            sp.vel[i] = NAN if vel_ned_m_s[i] is None else float(vel_ned_m_s[i])
            sp.acc[i] = NAN if acc_ned_m_s2[i] is None else float(acc_ned_m_s2[i])
        sp.yaw = NAN if yaw_rad is None else float(yaw_rad)
        nav.off_yaw_rate = NAN if yaw_rate_rad_s is None else float(yaw_rate_rad_s)
        return True, ""

    def param_changed(self, name: str, value: float) -> None:
        self.apply_params()
        if name == "MPC_THR_HOVER":
            self.posctl.set_hover_thrust(float(value))
            self.hte.hover = float(value)

    def pop_statustext(self) -> list[tuple[int, str]]:
        return self.commander.pop_statustext()

    def pop_mission_reached(self) -> list[int]:
        r, self.nav.reached_pending = self.nav.reached_pending, []
        return r
