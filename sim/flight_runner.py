"""The offline flight-model run: the SIL chain of ``quadsil fly`` in one loop, ideal state, no link.

What flies is the SIL code wherever it is pure:

* the vehicle: vehicle/flight_vehicle.py (airframe file, iris by default) with the paper's
  disturbance in mission time; its truth is the state (no sensors, estimator or delay);
* the position/altitude controller: the built-in's (control/builtin.py, the sample-and-Euler
  step of control/discrete.py) or any control/plugin.py controller passed in, every
  ``controller_every`` steps, with control/flight_setpoint.py's limits, thrust map and
  level-until-lift-off rule;
* the inner loop at 250 Hz: autopilot/flight/attitude_control.py, rate_control.py and
  control_allocator.py with their PX4 default gains; the rate integrator frozen until a land
  detector with autopilot/flight/commander.py's thresholds says "in the air".

The run starts as SIL's: at rest on the ground at the origin, armed, rotors idling, the
mission reference from t = 0. Each step the controller answers the truth at t_k (holding its
setpoint in between), the inner loop makes motor commands, the vehicle advances ``dt_s``.
Indices as the other runners (control/indices.py), t = 0 .. duration. Deterministic.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from quadsil.autopilot.flight.attitude_control import (
    AttitudeControl,
    AttitudeGains,
)
from quadsil.autopilot.flight.commander import CommanderParams, InAirDetector
from quadsil.autopilot.flight.control_allocator import (
    Allocation,
    RotorGeometry,
)
from quadsil.autopilot.flight.rate_control import (
    RateControl,
    RateGains,
)
from quadsil.control.builtin import BUILTIN_CLASSES, PaperLawParams
from quadsil.control.flight_setpoint import (
    FlightSetpointLaw,
    flight_options,
    flight_vehicle_model,
)
from quadsil.control.indices import (
    A_BAND,
    N_ACC,
    SETTLING_BAND,
    indices_add,
    indices_result,
    indices_start,
    tracking_errors,
)
from quadsil.control.laws import ControllerKind, ObserverKind
from quadsil.control.options import ControlOptions
from quadsil.control.plugin import Controller, ControllerError
from quadsil.missions.references import Reference
from quadsil.model.paper_model import (
    N_STATE,
    S_PHI,
    S_PHID,
    S_PSI,
    S_PSID,
    S_THETA,
    S_THETAD,
    S_X,
    S_XD,
    S_Y,
    S_YD,
    S_Z,
    S_ZD,
    ModelReading,
)
from quadsil.model.quaternion import (
    euler_rates_zyx,
    flu_to_frd_xyz,
    q_ned_frd_from_enu_flu,
    qeuler,
    qfrom_euler,
)
from quadsil.model.reference_layout import (
    CONSTANT_AXES,
    N_REF,
    TRACKED_AXES,
    Mission,
)
from quadsil.vehicle.disturbances import parse_disturbance_spec
from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe
from quadsil.vehicle.ground import ContactState
from quadsil.vehicle.thrust_model import ThrustModel, paper_params_for

log = logging.getLogger(__name__)

CRASH_TILT_RAD = math.radians(80.0)  # as the offboard node's NodeConfig.crash_tilt_rad
DIVERGED_ERROR_M = 50.0  # as NodeConfig.diverged_error_m


@dataclass(frozen=True)
class FlightRunConfig:
    """One offline flight on the flight model (the manifest records every field)."""

    mission: Mission = Mission.CIRCLE
    controller: ControllerKind = ControllerKind.RFBL
    observer: ObserverKind = ObserverKind.NHDO
    gains: object | None = None  # None: the paper's table for the controller
    gains_label: str = "paper"
    observer_gains: np.ndarray | None = None  # None: NHDO defaults
    options: ControlOptions | None = None  # flight_options() is applied on top
    reading: ModelReading = ModelReading.PHYSICAL
    airframe: str = "iris"
    disturbance: str = "paper"  # spec in mission time (vehicle/disturbances.py)
    duration_s: float | None = None  # None: the mission's duration
    dt_s: float = 0.004  # inner-loop and physics period (250 Hz, the autopilot's step)
    #: Inner-loop steps per state sample: the embedded autopilot serves ODOMETRY at 125 Hz of
    #: its time (tests/test_fly.py), so the offboard node's controller runs every 2nd step.
    controller_every: int = 2
    printed_circle: bool = False
    log_every: int = 1  # samples per logged row; 0: no time series
    attitude_gains: AttitudeGains = field(default_factory=AttitudeGains)
    rate_gains: RateGains = field(default_factory=RateGains)
    # The plug-in flown instead of the built-in (run_flight's ``controller``): its
    # --controller spec as written and its resolved parameters as (name, value) pairs.
    plugin: str | None = None
    plugin_params: tuple[tuple[str, object], ...] = ()

    @property
    def duration(self) -> float:
        if self.duration_s is not None:
            return float(self.duration_s)
        return Reference(self.mission, self.printed_circle).duration_s


@dataclass
class FlightRunResult:
    """Indices per tracked axis (as ``quadsil sim --json``), peaks, status, time series."""

    config: FlightRunConfig
    axes: dict[str, dict]
    peaks: dict[str, float]
    status: str  # completed, crashed, diverged
    reason: str
    t_end_s: float
    wall_s: float
    hover_thrust: float
    t: np.ndarray | None = None
    state: np.ndarray | None = None  # S_* slots (ENU, ZYX Euler), as the paper model's
    reference: np.ndarray | None = None  # R_* slots
    setpoint: np.ndarray | None = None  # phi_sp, theta_sp, psi_sp (rad), thrust (0..1)
    motors: np.ndarray | None = None  # motor commands 0..1
    d_hat: np.ndarray | None = None

    @property
    def diverged(self) -> bool:
        return self.status != "completed"


def state_from_truth(x: list[float], out: np.ndarray) -> tuple[float, ...]:
    """The paper model's 12-state (S_* slots) of the rigid body's state list x (ENU position,
    ENU velocity, FLU->ENU quaternion, FLU body rates), written into ``out``; returns the
    quaternion. The same quantities the offboard node builds from ODOMETRY."""
    q = (x[6], x[7], x[8], x[9])
    phi, theta, psi = qeuler(q)
    phid, thetad, psid = euler_rates_zyx(phi, theta, (x[10], x[11], x[12]))
    out[S_X], out[S_Y], out[S_Z] = x[0], x[1], x[2]
    out[S_XD], out[S_YD], out[S_ZD] = x[3], x[4], x[5]
    out[S_PHI], out[S_THETA], out[S_PSI] = phi, theta, psi
    out[S_PHID], out[S_THETAD], out[S_PSID] = phid, thetad, psid
    return q


def _resolve_gains(config: FlightRunConfig) -> object:
    if config.gains is not None:
        return config.gains
    from quadsil.control.comparison import default_gains

    return default_gains(config.controller)


def run_flight(config: FlightRunConfig, controller: Controller | None = None) -> FlightRunResult:
    """Fly one mission on the flight model (see the module doc): the built-in controller of
    ``config``, or ``controller`` (control/plugin.py) when given; a controller that
    misbehaves ends the run with ControllerError."""
    if not (config.dt_s > 0 and math.isfinite(config.dt_s)):
        raise ValueError(f"step must be positive, got {config.dt_s!r}")
    if config.controller_every < 1:
        raise ValueError("controller_every must be >= 1")
    duration = config.duration
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f"duration must be positive, got {duration!r}")
    af = flight_airframe(config.airframe)
    tm = ThrustModel.from_airframe(af)
    options = flight_options(config.options, *tm.limits_n())
    obs_gains = config.observer_gains
    if obs_gains is None:
        from quadsil.control.nhdo import NhdoGains

        obs_gains = NhdoGains().to_array()
    if controller is None:
        controller = BUILTIN_CLASSES[config.controller.name.lower()](
            PaperLawParams(observer=config.observer.name.lower()), gains=_resolve_gains(config),
            options=options, observer_gains=obs_gains,
        )  # fmt: skip
    vehicle_model = flight_vehicle_model(paper_params_for(af), *tm.limits_n(), config.reading)
    law = FlightSetpointLaw(controller, vehicle_model, tm.normalised)
    reference = Reference(config.mission, config.printed_circle)
    spec = parse_disturbance_spec(config.disturbance)
    vehicle = FlightVehicle(FlightVehicleConfig(airframe=af), disturbance=spec)
    # Armed and idling on the ground, as SIL at t = 0 (the node arms 1 s before it).
    idle = af.motor.reference_speed(0.0)
    vehicle.rotors.speed_rad_s[:] = [idle] * vehicle.rotors.n
    # PX4's CA geometry for iris/x500, as the embedded autopilot (core._airframe_defaults).
    geom = RotorGeometry() if config.airframe in ("iris", "x500") else _geometry_of(af)
    attctl = AttitudeControl(config.attitude_gains)
    ratectl = RateControl(config.rate_gains)
    alloc = Allocation(geom)

    dt = config.dt_s
    every = config.controller_every
    n_steps = int(round(duration / (dt * every))) * every
    log_every = config.log_every
    n_log = n_steps // every // log_every + 1 if log_every > 0 else 0
    t_log = np.zeros(n_log)
    x_log = np.zeros((n_log, N_STATE))
    r_log = np.zeros((n_log, N_REF))
    sp_log = np.zeros((n_log, 4))
    m_log = np.zeros((n_log, 4))
    dh_log = np.zeros((n_log, 6))
    acc = np.zeros((len(TRACKED_AXES), N_ACC))
    x12 = np.zeros(N_STATE)
    body = vehicle.body
    q = state_from_truth(body.x, x12)
    r0 = reference.vector(0.0)
    for a, e in enumerate(tracking_errors(x12, r0)):
        indices_start(acc[a], SETTLING_BAND * abs(e))
    law.start(x12)
    landed = True
    in_air = InAirDetector(CommanderParams.land_alt_gnd_m)  # the autopilot's own detector
    dt_usec = round(dt * 1e6)
    z_arm = x12[S_Z]
    peak_tilt = 0.0
    thr_min, thr_max = math.inf, -math.inf
    status, reason = "completed", ""
    failure: ControllerError | None = None
    t = 0.0
    k_done = -1
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        t = k * dt
        q = state_from_truth(body.x, x12)
        sample = k % every == 0
        if sample:
            r = reference.vector(t)
            try:
                sp = law.update(t, x12, r)
            except ControllerError as exc:  # what was flown until then is kept (exc.result)
                failure = exc
                status, reason = "controller_error", str(exc)
                break
            err = tracking_errors(x12, r)
            for a in range(len(TRACKED_AXES)):
                indices_add(acc[a], t, err[a])
            k_done = k
            fz = sp.output.thrust_n
            thr_min, thr_max = min(thr_min, fz), max(thr_max, fz)
        tilt = math.acos(max(-1.0, min(1.0, math.cos(x12[S_PHI]) * math.cos(x12[S_THETA]))))
        peak_tilt = max(peak_tilt, tilt)
        # The inner loop (NED/FRD, as in the autopilot).
        q_ned = q_ned_frd_from_enu_flu(*q)
        q_sp_ned = q_ned_frd_from_enu_flu(*qfrom_euler(*sp.attitude_rad))
        rate_frd = flu_to_frd_xyz(body.x[10], body.x[11], body.x[12])
        if landed:
            landed = not in_air.update(k * dt_usec, x12[S_Z] - z_arm, body.x[5], sp.thrust_norm)
        rate_sp = attctl.update(q_ned, q_sp_ned)
        torque = ratectl.update(rate_frd, rate_sp, dt, landed, alloc.sat_pos, alloc.sat_neg)
        motors = alloc.allocate(torque, sp.thrust_norm)
        if sample and log_every > 0 and (k // every) % log_every == 0:
            i = k // every // log_every
            t_log[i] = t
            x_log[i] = x12
            r_log[i] = r
            sp_log[i] = (*sp.attitude_rad, sp.thrust_norm)
            m_log[i] = motors
            dh_log[i] = sp.output.d_hat
        if tilt > CRASH_TILT_RAD or vehicle.contact is ContactState.CRASHED:
            status, reason = "crashed", f"vehicle tilted or crashed at t = {t:.2f} s"
            break
        if sample and (max(abs(e) for e in err[:3]) > DIVERGED_ERROR_M
                       or not np.all(np.isfinite(x12))):
            status = "diverged"
            reason = f"tracking error above {DIVERGED_ERROR_M:g} m at t = {t:.2f} s"
            break
        if sample and not all(map(math.isfinite, (fz, *sp.attitude_rad))):
            status = "diverged"
            reason = f"controller output not finite at t = {t:.2f} s"
            break
        if k == n_steps:
            break
        vehicle.step(dt, motors, armed=True)
    wall = time.perf_counter() - wall0
    t_end = k_done * dt
    constant = CONSTANT_AXES[config.mission]
    axes = {
        name: indices_result(acc[a], t_end if status != "completed" else duration,
                             name in constant and acc[a, A_BAND] > 0.0)
        for a, name in enumerate(TRACKED_AXES)
    }  # fmt: skip
    weight = af.mass_kg * af.gravity_m_s2
    peaks = {
        "tilt_deg": math.degrees(peak_tilt),
        "thrust_min_hover": thr_min / weight,
        "thrust_max_hover": thr_max / weight,
    }
    result = FlightRunResult(config, axes, peaks, status, reason, t_end, wall, tm.hover)
    if log_every > 0:
        n = k_done // every // log_every + 1
        result.t, result.state, result.reference = t_log[:n], x_log[:n], r_log[:n]
        result.setpoint, result.motors, result.d_hat = sp_log[:n], m_log[:n], dh_log[:n]
    if failure is not None:
        failure.result = result
        raise failure
    if status != "completed":
        log.warning("flight model run %s: %s", status, reason)
    return result


def _geometry_of(af) -> RotorGeometry:
    """CA geometry from the airframe's rotors (FLU -> FRD), as core._airframe_defaults."""
    px, py, km = [], [], []
    for rotor in af.rotors:
        p = flu_to_frd_xyz(*rotor.position_flu_m)
        px.append(float(p[0]))
        py.append(float(p[1]))
        km.append(0.05 * int(rotor.spin))
    return RotorGeometry(tuple(px), tuple(py), tuple(km))


def summary(result: FlightRunResult) -> dict:
    """The machine-readable result (``quadsil sim --model flight --json``)."""
    c = result.config
    return {
        "mission": c.mission.name.lower(),
        "controller": c.plugin or c.controller.name.lower(),
        "model": "flight",
        "airframe": c.airframe,
        "gains": c.gains_label if c.plugin is None else None,
        "observer_kind": c.observer.name.lower() if c.plugin is None else None,
        "disturbance": c.disturbance,
        "axes": result.axes,
        "peaks": result.peaks,
        "status": result.status,
        "reason": result.reason,
        "t_end_s": result.t_end_s,
        "wall_s": result.wall_s,
        "hover_thrust": result.hover_thrust,
        **({"controller_params": dict(c.plugin_params)} if c.plugin else {}),
    }
