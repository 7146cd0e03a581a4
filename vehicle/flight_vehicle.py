"""The flight vehicle: airframe + rigid body + rotors + ground + sensors + disturbances.

One object, no network and no clock: ``step(dt_s, motor_cmds, armed)`` advances the physics
by dt_s of simulated time and returns the sensor readings that became due (``None`` for the
others). The HIL server (bridge/simulator_link/hil_server.py) and the offline flight runner
(sim/flight_runner.py) drive it. Time is integer microseconds (``time_us``, 0 at reset), so
sensor schedules never drift; all randomness comes from one seed, split per sensor with
``numpy.random.SeedSequence.spawn``.

Example (hover, offline)::

    v = FlightVehicle(FlightVehicleConfig(airframe=IRIS, seed=1))
    u = IRIS.hover_command()
    for _ in range(250):
        frame = v.step(0.004, (u, u, u, u), armed=True)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from quadsil.vehicle import air_step as _air
from quadsil.vehicle.airframes.flight_airframe import FlightAirframe
from quadsil.vehicle.ground import ContactState, CrashReason, Ground, GroundParams
from quadsil.vehicle.rigid_body import RigidBody, rotate_world_to_body
from quadsil.vehicle.rotors import Rotors
from quadsil.vehicle.sensors.barometer import Barometer, BaroParams, BaroSample
from quadsil.vehicle.sensors.gps import Gps, GpsParams, GpsSample
from quadsil.vehicle.sensors.imu import Imu, ImuParams, ImuSample
from quadsil.vehicle.sensors.magnetometer import (
    PX4_HOME_ALT_M,
    PX4_HOME_LAT_DEG,
    PX4_HOME_LON_DEG,
    Magnetometer,
    MagParams,
    MagSample,
    earth_field_ned_gauss,
)

#: An external wrench: t (s) -> (force in world ENU (N), torque in body FLU (N m)).
WrenchFn = Callable[[float], tuple[tuple[float, float, float], tuple[float, float, float]]]


def flight_airframe(name: str) -> FlightAirframe:
    """The flight airframe called ``name`` (iris, x500, mambo)."""
    if name == "iris":
        from quadsil.vehicle.airframes.iris import IRIS

        return IRIS
    if name == "x500":
        from quadsil.vehicle.airframes.x500 import X500

        return X500
    if name == "mambo":
        from quadsil.vehicle.airframes.mambo_flight import MAMBO_FLIGHT

        return MAMBO_FLIGHT
    raise KeyError(f"unknown flight airframe {name!r} (known: {', '.join(FLIGHT_AIRFRAMES)})")


FLIGHT_AIRFRAMES = ("iris", "x500", "mambo")


@dataclass(frozen=True)
class Home:
    """The geodetic origin of the local tangent plane (default: PX4's SITL home, Zurich)."""

    lat_deg: float = PX4_HOME_LAT_DEG
    lon_deg: float = PX4_HOME_LON_DEG
    alt_amsl_m: float = PX4_HOME_ALT_M


@dataclass(frozen=True)
class FlightVehicleConfig:
    """Everything that defines a flight vehicle run (all defaults in one place)."""

    airframe: FlightAirframe
    seed: int = 0
    home: Home = Home()
    imu: ImuParams = ImuParams()
    mag: MagParams = MagParams()
    baro: BaroParams = BaroParams()
    gps: GpsParams = GpsParams()
    ground: GroundParams = GroundParams()
    initial_pos_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_yaw_rad: float = 0.0  # ENU yaw (0 = nose east, as a Gazebo model spawned unrotated)
    substeps: int = 1  # RK4 steps per step() call


@dataclass(slots=True)
class SensorFrame:
    """Sensor readings at ``time_us``; ``None`` for a sensor that was not due."""

    time_us: int
    imu: ImuSample | None
    mag: MagSample | None
    baro: BaroSample | None
    gps: GpsSample | None


@dataclass
class TruthState:
    """Ground truth at ``time_s`` (world ENU, body FLU)."""

    time_s: float
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    accel_enu_m_s2: np.ndarray
    q_enu_flu: np.ndarray
    rate_flu_rad_s: np.ndarray
    rotor_speed_rad_s: np.ndarray
    thrust_n: np.ndarray
    contact: ContactState
    crash_reason: CrashReason


@dataclass
class _Schedule:
    period_us: int
    next_us: int = 0

    def due(self, t_us: int) -> bool:
        if t_us < self.next_us:
            return False
        self.next_us += self.period_us
        if self.next_us <= t_us:  # fell behind (large step): resynchronise
            self.next_us = t_us + self.period_us
        return True


def _period_us(rate_hz: float) -> int:
    if not rate_hz > 0:
        raise ValueError("sensor rates must be positive")
    return int(round(1e6 / rate_hz))


@dataclass
class _Disturbance:
    spec: object = None
    wrench: WrenchFn | None = None
    out: np.ndarray = field(default_factory=lambda: np.zeros(6))
    #: ``disturbance_at`` and the D_X, D_Y, D_Z, D_PHI, D_THETA, D_PSI slots, imported once
    #: a spec is given (they import numba, which a vehicle without disturbance never needs)
    evaluate: Callable | None = None
    slots: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.spec is None:
            return
        from quadsil.model.paper_model import D_PHI, D_PSI, D_THETA, D_X, D_Y, D_Z
        from quadsil.vehicle.disturbances import disturbance_at

        self.evaluate = disturbance_at
        self.slots = (D_X, D_Y, D_Z, D_PHI, D_THETA, D_PSI)
        # the first call loads the compiled function (numba's start-up, about a second):
        # paid here, while the autopilot starts, rather than in the first lockstep step
        disturbance_at(0.0, self.spec.table, self.out)


class FlightVehicle:
    """The composed vehicle. Deterministic for a given config, seed and input sequence."""

    def __init__(
        self,
        config: FlightVehicleConfig,
        disturbance=None,
        external_wrench: WrenchFn | None = None,
    ) -> None:
        """``disturbance``: a ``quadsil.vehicle.disturbances.DisturbanceSpec`` (the paper's
        per-axis accelerations: x, y, z in world ENU m/s^2, phi/theta/psi as body angular
        accelerations rad/s^2); ``external_wrench``: a callable t -> (force ENU, torque FLU)."""
        if config.substeps < 1:
            raise ValueError("substeps must be >= 1")
        self.config = config
        af = config.airframe
        self.airframe = af
        self.body = RigidBody(
            af.mass_kg, af.inertia_kg_m2, af.linear_drag_n_s_m, af.angular_damping_n_m_s_rad,
            af.gravity_m_s2,
        )
        self.rotors = Rotors(af)
        span = config.ground.gear_span_fraction
        self.ground = Ground(
            config.ground, af.mass_kg, af.gravity_m_s2,
            [(r.position_flu_m[0] * span, r.position_flu_m[1] * span, 0.0) for r in af.rotors],
        )
        self._weight_n = af.mass_kg * af.gravity_m_s2
        self._g = af.gravity_m_s2
        self._inertia = af.inertia_kg_m2
        home = config.home
        field_ned = config.mag.field_ned_gauss or earth_field_ned_gauss(
            home.lat_deg, home.lon_deg, home.alt_amsl_m, config.mag.decimal_year
        )
        # NED -> ENU by component swap (the vehicle works in ENU; frames.py is bridge-side).
        self.mag_field_enu_gauss = (field_ned[1], field_ned[0], -field_ned[2])
        self._dist = _Disturbance(spec=_nonzero_spec(disturbance), wrench=external_wrench)
        # the compiled air step's constants and output (vehicle/air_step.py)
        self._air_params, self._air_out = _air.new_buffers()
        p = self._air_params
        p[_air.P_G] = self.body.gravity_m_s2
        p[_air.P_IX], p[_air.P_IY], p[_air.P_IZ] = af.inertia_kg_m2
        p[_air.P_Z_TOUCH] = self.ground._z_touch
        p[_air.P_REACH] = self.ground._reach_m
        p[_air.P_HEIGHT] = config.ground.height_m
        p[_air.P_MAX_DISTANCE] = config.ground.max_distance_m
        spec = self._dist.spec
        p[_air.P_DISTURBED] = 1.0 if spec is not None else 0.0
        self._air_table = spec.table if spec is not None else np.zeros((6, 1, 4))
        self._cmds = np.zeros(self.rotors.n)
        self._load_air_step()
        self._imu_sched = _Schedule(_period_us(config.imu.rate_hz))
        self._mag_sched = _Schedule(_period_us(config.mag.rate_hz))
        self._baro_sched = _Schedule(_period_us(config.baro.rate_hz))
        self._gps_sched = _Schedule(_period_us(config.gps.rate_hz))
        self.reset()

    def _load_air_step(self) -> None:
        """Load the compiled air step now (from numba's cache), not in the first lockstep
        step: one call on copies of every array it writes."""
        r = self.rotors
        _air.air_step(*(0.0,) * 6, 1.0, *(0.0,) * 6, 0.0, 0.004, False, self._cmds.copy(),
                      False, r.consts.copy(), r.geometry, r.state.copy(), r.wrench.copy(),
                      self.body.consts, self._air_params, self.ground.feet_array,
                      self._air_table, self._dist.out.copy(), self._air_out.copy())

    # ------------------------------------------------------------------ lifecycle
    def reset(self) -> SensorFrame:
        """Back to the initial state (landed, level, at the initial position), new noise.

        Returns the sensor frame at t = 0 (every sensor sampled).
        """
        c = self.config
        seeds = np.random.SeedSequence(c.seed).spawn(4)
        self.imu = Imu(c.imu, np.random.default_rng(seeds[0]))
        self.mag = Magnetometer(c.mag, self.mag_field_enu_gauss, np.random.default_rng(seeds[1]))
        self.baro = Barometer(c.baro, np.random.default_rng(seeds[2]))
        self.gps = Gps(c.gps, np.random.default_rng(seeds[3]))
        yaw = c.initial_yaw_rad
        self.body.set_state(
            pos_enu_m=(c.initial_pos_enu_m[0], c.initial_pos_enu_m[1],
                       max(c.initial_pos_enu_m[2], c.ground.height_m)),
            q_enu_flu=(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
        )
        self.rotors.reset()
        self.ground.reset()
        if self.body.x[2] > c.ground.height_m:
            self.ground.release()
        else:
            self.ground.place(self.body)
        self.time_us = 0
        self.commands = [0.0] * self.rotors.n
        self._cmds[:] = 0.0  # the commands as the compiled air step reads them
        self.armed = False
        for s in (self._imu_sched, self._mag_sched, self._baro_sched, self._gps_sched):
            s.next_us = 0
        self.frame = self._sample()
        return self.frame

    # ------------------------------------------------------------------ stepping
    def step(self, dt_s: float, motor_cmds, armed: bool) -> SensorFrame:
        """Advance by dt_s seconds with motor commands (0..1 each, PX4 output order) and the
        armed flag; returns the sensors due at the new time. Out-of-range commands are
        clamped, non-finite ones keep the previous value of that channel."""
        dt_us = int(round(dt_s * 1e6))
        if dt_us <= 0:
            raise ValueError("dt must be at least 1 microsecond")
        cmds = self.commands
        arr = self._cmds
        for i in range(len(cmds)):
            u = motor_cmds[i]
            if u == u and u not in (math.inf, -math.inf):
                arr[i] = cmds[i] = 0.0 if u < 0.0 else (1.0 if u > 1.0 else float(u))
        self.armed = bool(armed)
        n = self.config.substeps
        h = dt_us * 1e-6 / n
        t0 = self.time_us * 1e-6
        for k in range(n):
            self._integrate(t0 + k * h, h)
        self.time_us += dt_us
        self.frame = self._sample()
        return self.frame

    def _integrate(self, t_s: float, h: float) -> None:
        body, rotors, ground = self.body, self.rotors, self.ground
        x = body.x
        if self._dist.wrench is None:  # the compiled chain (vehicle/air_step.py)
            status = _air.air_step(
                *x, t_s, h, ground.state is ContactState.AIRBORNE, self._cmds, self.armed,
                rotors.consts_for(h), rotors.geometry, rotors.state, rotors.wrench,
                body.consts, self._air_params, ground.feet_array, self._air_table,
                self._dist.out, self._air_out)  # fmt: skip
            o = self._air_out.tolist()
            if status == _air.AIR_DONE:
                body.x = o[:13]
                body.accel_enu_m_s2 = (o[13], o[14], o[15])
                return
            f_b, a_ext, tau = (o[16], o[17], o[18]), (o[19], o[20], o[21]), (o[22], o[23], o[24])
            if status == _air.NEEDS_CLASSIFY:
                body.x = o[:13]
                body.accel_enu_m_s2 = (o[13], o[14], o[15])
                ground.after_step(body, o[26], h, f_b, a_ext, tau)
                return
        else:  # an external wrench (a Python callable): the chain step by step
            v_body = rotate_world_to_body((x[6], x[7], x[8], x[9]), (x[3], x[4], x[5]))
            rotors.step(h, self.commands, self.armed, v_body)
            a_ext, tau = self._add_disturbances(t_s, (0.0, 0.0, 0.0), rotors.torque_body_flu_nm)
            f_b = rotors.force_body_flu_n
        if ground.state is ContactState.CRASHED:
            ground.hold(body)
            return
        if ground.resting and ground.stays_at_rest(f_b, a_ext, tau):
            body.accel_enu_m_s2 = (0.0, 0.0, 0.0)  # exactly still: the ground carries the rest
            return
        vz0 = body.x[5]
        if ground.near(body.x, h):
            ground.step_in_contact(body, h, f_b, a_ext, tau, rotors.momentum_z_n_m_s)
        else:
            body.step(h, f_b, a_ext, tau, rotors.momentum_z_n_m_s)
        ground.after_step(body, vz0, h, f_b, a_ext, tau)

    def _add_disturbances(self, t_s: float, a_ext, tau):
        ax, ay, az = a_ext
        tx, ty, tz = tau
        d = self._dist
        if d.spec is not None:
            d.evaluate(t_s, d.spec.table, d.out)
            out = d.out.tolist()  # plain floats keep the state list free of NumPy scalars
            sx, sy, sz, sphi, stheta, spsi = d.slots
            ix, iy, iz = self._inertia
            ax += out[sx]
            ay += out[sy]
            az += out[sz]
            tx += ix * out[sphi]
            ty += iy * out[stheta]
            tz += iz * out[spsi]
        if d.wrench is not None:
            (fx, fy, fz), (ux, uy, uz) = d.wrench(t_s)
            m = self.airframe.mass_kg
            ax += fx / m
            ay += fy / m
            az += fz / m
            tx += ux
            ty += uy
            tz += uz
        return (ax, ay, az), (tx, ty, tz)

    def _sample(self) -> SensorFrame:
        t = self.time_us
        x = self.body.x
        q = (x[6], x[7], x[8], x[9])
        imu = mag = baro = gps = None
        if self._imu_sched.due(t):
            a = self.body.accel_enu_m_s2
            sf = rotate_world_to_body(q, (a[0], a[1], a[2] + self._g))
            imu = self.imu.sample(sf, (x[10], x[11], x[12]))
        if self._mag_sched.due(t):
            mag = self.mag.sample(q)
        if self._baro_sched.due(t):
            baro = self.baro.sample(self.config.home.alt_amsl_m + x[2])
        if self._gps_sched.due(t):
            gps = self.gps.sample((x[0], x[1], x[2]), (x[3], x[4], x[5]))
        return SensorFrame(t, imu, mag, baro, gps)

    # ------------------------------------------------------------------ truth
    @property
    def time_s(self) -> float:
        return self.time_us * 1e-6

    @property
    def contact(self) -> ContactState:
        return self.ground.state

    @property
    def crash_reason(self) -> CrashReason:
        return self.ground.crash_reason

    def truth(self) -> TruthState:
        """A copy of the ground truth."""
        x = self.body.x
        return TruthState(
            time_s=self.time_s,
            pos_enu_m=np.array(x[0:3]),
            vel_enu_m_s=np.array(x[3:6]),
            accel_enu_m_s2=np.array(self.body.accel_enu_m_s2),
            q_enu_flu=np.array(x[6:10]),
            rate_flu_rad_s=np.array(x[10:13]),
            rotor_speed_rad_s=np.array(self.rotors.speed_rad_s),
            thrust_n=np.array(self.rotors.thrust_n),
            contact=self.ground.state,
            crash_reason=self.ground.crash_reason,
        )

    def set_pose(self, pos_enu_m, q_enu_flu, vel_enu_m_s=(0.0, 0.0, 0.0),
                 rate_flu_rad_s=(0.0, 0.0, 0.0), rotor_speed_rad_s=None) -> None:
        """Place the body (for tests and scripted starts); above the ground it is airborne.

        ``rotor_speed_rad_s`` sets the rotor speeds too (e.g. hover speed for a start in the
        air); the current sensor frame is sampled again for the new pose."""
        self.body.set_state(pos_enu_m, vel_enu_m_s, q_enu_flu, rate_flu_rad_s)
        if rotor_speed_rad_s is not None:
            self.rotors.speed_rad_s[:] = [float(w) for w in rotor_speed_rad_s]
        gp = self.config.ground
        self.ground.reset()
        if self.body.x[2] > gp.height_m:
            self.ground.release()
        else:
            self.ground.place(self.body)
        # The current frame describes the new pose (every sensor sampled again).
        for s in (self._imu_sched, self._mag_sched, self._baro_sched, self._gps_sched):
            s.next_us = self.time_us
        self.frame = self._sample()


def _nonzero_spec(spec):
    """The spec, or None when it has no terms (so the hot loop skips it)."""
    if spec is None:
        return None
    table = getattr(spec, "table", None)
    if table is None or not np.any(table[..., 0]):
        return None
    return spec
