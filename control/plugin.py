"""The controller interface: what a position controller implements to fly in quadsil.

One class, written once, flies everywhere a controller flies: ``quadsil sim`` (the paper's
and the flight model), the comparison report, ``quadsil fly`` with the embedded autopilot or
PX4, and Monte Carlo campaigns (docs/controllers.md). Conventions are quadsil's: world ENU,
body FLU, SI units, ZYX Euler angles (roll phi, pitch theta, yaw psi), the paper's notation.

* :class:`Controller`: sampled. ``update(t_s, state, ref)`` once per control period returns
  a :class:`Command` (collective thrust and desired attitude, optionally body torques); the
  controller owns its state, ``reset`` starts a flight.
* :class:`ContinuousController`: continuous-time, as the paper writes its laws. It gives the
  derivative of its own state; ``quadsil sim`` integrates that with the plant by RK4, and its
  ``update`` (SIL) advances the state by forward Euler between samples (control/discrete.py).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numba
import numpy as np

from quadsil.model.airframe import PaperParams
from quadsil.model.paper_model import (
    N_AXES,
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
from quadsil.model.quaternion import body_rates_zyx
from quadsil.model.reference_layout import (
    R_AX,
    R_AY,
    R_AZ,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_Y,
    R_YAW,
    R_YAWD,
    R_YAWDD,
    R_Z,
)


@numba.njit(cache=True)
def _state_rows(x: np.ndarray) -> np.ndarray:
    """State's vectors as rows of one new (5, 3) array: position, velocity, Euler angles,
    Euler rates, body rates (one compiled call: a fifth of the NumPy indexing's cost)."""
    a = np.empty((5, 3))
    for k, slot in enumerate((S_X, S_Y, S_Z, S_XD, S_YD, S_ZD, S_PHI, S_THETA, S_PSI,
                              S_PHID, S_THETAD, S_PSID)):
        a[k // 3, k % 3] = x[slot]
    a[4, 0], a[4, 1], a[4, 2] = body_rates_zyx(a[2, 0], a[2, 1], (a[3, 0], a[3, 1], a[3, 2]))
    return a


#: The R_* slots of Reference's vectors (position, velocity, acceleration), gathered at once.
_REF_ORDER = np.array([R_X, R_Y, R_Z, R_VX, R_VY, R_VZ, R_AX, R_AY, R_AZ])


class ControllerError(RuntimeError):
    """A controller that misbehaved (raised, returned NaN or the wrong thing); the message
    names the controller and the cause. ``result``: what the run had flown until then, where
    the runner keeps it (sim/plugin_runner.py, sim/flight_runner.py), else None."""

    result: object | None = None


@dataclass(frozen=True)
class VehicleModel:
    """What a controller is told of the vehicle it flies (given to :meth:`Controller.reset`).

    ``airframe``: the paper's rigid-body parameters (mass, inertia, damping; eq. 1) of the
    airframe, as the controller should believe them; ``thrust_min_n``/``thrust_max_n``: the
    collective thrust the rotors can give (infinite in the paper's model);
    ``tilt_max_rad``: the largest tilt the flight stack accepts; ``reading``: how x and y
    accelerate (PAPER: eq. 2, by the virtual inputs of eq. 22, here those of the commanded
    attitude; PHYSICAL: eq. 1, through the actual attitude); ``flies_torques``: whether the
    torques a :class:`Command` may carry are applied (the paper's model) or an autopilot flies
    the attitude (the flight model, SIL, PX4).
    """

    airframe: PaperParams
    thrust_min_n: float = -math.inf
    thrust_max_n: float = math.inf
    tilt_max_rad: float = math.radians(89.0)
    reading: ModelReading = ModelReading.PHYSICAL
    flies_torques: bool = False

    @property
    def hover_thrust_n(self) -> float:
        return self.airframe.mass_kg * self.airframe.gravity_m_s2


class State(NamedTuple):
    """The vehicle's state at one instant (ENU/FLU, SI). ``x12`` is the paper's 12-state
    (model/paper_model.py S_* slots) the other fields are taken from. A new one (and new
    arrays) per call: a controller may keep it."""

    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    euler_rad: np.ndarray  # roll, pitch, yaw (ZYX)
    euler_rate_rad_s: np.ndarray
    omega_flu_rad_s: np.ndarray  # body rates p, q, r
    x12: np.ndarray

    @classmethod
    def from_x12(cls, x12: np.ndarray) -> State:
        x = np.array(x12, dtype=float)
        a = _state_rows(x)  # the fields are rows of one new array
        return cls(a[0], a[1], a[2], a[3], a[4], x)


class Reference(NamedTuple):
    """The mission's reference at one instant, with the derivatives the missions provide
    (model/reference_layout.py R_* slots in ``r12``)."""

    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    acc_enu_m_s2: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float
    yaw_acc_rad_s2: float
    r12: np.ndarray

    @classmethod
    def from_r12(cls, r12: np.ndarray) -> Reference:
        r = np.array(r12, dtype=float)
        a = r[_REF_ORDER].reshape(3, 3)
        return cls(a[0], a[1], a[2], float(r[R_YAW]), float(r[R_YAWD]), float(r[R_YAWDD]), r)


class Command(NamedTuple):
    """What a controller answers: collective thrust ``thrust_n`` (N, along body +z), the
    desired attitude (roll, pitch, yaw in rad, ZYX ENU/FLU) and, optionally, the body torques
    of the paper's model (tau_phi, tau_theta, tau_psi in N m; eq. 1). The paper's model flies
    the torques when given, else closes its attitude loop on the desired attitude
    (control/attitude_loop.py); a real vehicle's autopilot flies the attitude.
    ``virtual_inputs``, optional: the paper reading's Fx, Fy of eq. (22) (dimensionless, before
    any tilt clip), flown by eq. (2) instead of those of the commanded attitude; ignored
    elsewhere."""

    thrust_n: float
    attitude_rad: tuple[float, float, float]
    torque_nm: tuple[float, float, float] | None = None
    virtual_inputs: tuple[float, float] | None = None


@dataclass(frozen=True)
class NoParams:
    """A controller without parameters."""


class Controller:
    """A sampled position controller (module doc). Subclass it and implement
    :meth:`update`; set ``Params`` to a frozen dataclass of your parameters (with defaults:
    ``--controller-param name=value`` and TOML files set them)."""

    name: ClassVar[str] = ""
    Params: ClassVar[type] = NoParams

    def __init__(self, params: object | None = None) -> None:
        self.params = params if params is not None else self.Params()
        self.vehicle: VehicleModel | None = None

    def reset(self, vehicle: VehicleModel) -> None:
        """Start a flight on ``vehicle``: forget every state of an earlier one."""
        self.vehicle = vehicle

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        """The command for time ``t_s`` (s, increasing from 0 at the mission's start)."""
        raise NotImplementedError

    def disturbance_estimate(self) -> np.ndarray | None:
        """The disturbance estimate of the last update, if the controller has an observer:
        accelerations per axis in the paper's D_* order (z, phi, theta, psi, x, y; m/s^2 and
        rad/s^2), for the logs. None: no observer."""
        return None


#: The longest sample interval a :class:`ContinuousController` integrates in one Euler step
#: (s); a longer gap (a link outage) counts as this, so integrators do not jump.
MAX_STEP_S = 0.1


class ContinuousController(Controller):
    """A continuous-time controller: state ``z`` with ``dz/dt`` from :meth:`derivative`.

    ``quadsil sim`` integrates ``z`` by RK4 together with the plant (as the paper's laws are
    written); :meth:`update` samples it: z advances from the previous sample by forward Euler
    with the previous derivative (interval capped at ``MAX_STEP_S``), then the command and the
    next derivative are evaluated at the new sample.
    """

    def n_states(self) -> int:
        return 0

    def initial_state(self) -> np.ndarray:
        return np.zeros(self.n_states())

    def derivative(self, t_s: float, state: State, ref: Reference,
                   z: np.ndarray) -> tuple[Command, np.ndarray]:
        """The command and dz/dt at time ``t_s`` for the controller state ``z``."""
        raise NotImplementedError

    def reset(self, vehicle: VehicleModel) -> None:
        super().reset(vehicle)
        self.z = self.initial_state()
        self._zdot = np.zeros_like(self.z)
        self._t_prev: float | None = None

    def euler_interval(self, t_s: float) -> float:
        """The Euler step (s) that advances ``z`` from the previous sample to ``t_s``: the
        interval, capped at ``MAX_STEP_S``, 0 for the first sample and for a repeated or older
        ``t_s``; ``t_s`` becomes the previous sample when it is newer."""
        t_prev = self._t_prev
        h = 0.0
        if t_prev is not None and t_s - t_prev > 0.0:
            h = min(t_s - t_prev, MAX_STEP_S)
        if t_prev is None or t_s > t_prev:
            self._t_prev = t_s
        return h

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        h = self.euler_interval(t_s)
        if h > 0.0:
            self.z += h * self._zdot
        command, zdot = self.derivative(t_s, state, ref, self.z)
        self._zdot = np.asarray(zdot, dtype=float)
        return command


def parameter_fields(cls: type[Controller]) -> list[dataclasses.Field]:
    """The parameters a controller class takes (its ``Params`` dataclass fields)."""
    return list(dataclasses.fields(cls.Params)) if dataclasses.is_dataclass(cls.Params) else []


def controller_name(controller: Controller) -> str:
    """The name messages give a controller: its ``name``, else its class's."""
    return controller.name or type(controller).__name__


def checked_call(controller: Controller, what: str, t_s: float, fn, *args: object) -> object:
    """``fn(*args)`` (the controller's ``what``: update, derivative, reset), anything it
    raises turned into one :class:`ControllerError` naming the controller, ``what`` and t."""
    try:
        return fn(*args)
    except Exception as exc:
        raise ControllerError(f"controller {controller_name(controller)} raised "
                              f"{type(exc).__name__} in {what} at t = {t_s:.3f} s: {exc}") from exc


def checked_update(controller: Controller, t_s: float, state: State, ref: Reference) -> Command:
    """``controller.update`` whose misbehaviour (an exception, a result that is not a finite
    :class:`Command` of the right shape) is one :class:`ControllerError` naming it and t."""
    command = checked_call(controller, "update", t_s, controller.update, t_s, state, ref)
    return check_command(controller_name(controller), command, t_s)


def check_command(name: str, command: object, t_s: float | None = None) -> Command:
    """``command`` if it is a finite :class:`Command`, else :class:`ControllerError` naming
    the controller, what is wrong with it and (given) the time ``t_s``."""
    try:
        return _checked_command(name, command)
    except ControllerError as exc:
        if t_s is None:
            raise
        raise ControllerError(f"{exc} (at t = {t_s:.3f} s)") from None


def _checked_command(name: str, command: object) -> Command:
    if type(command) is Command:  # the common case, checked in one sum (NaN/inf carry)
        att, tq, vi = command.attitude_rad, command.torque_nm, command.virtual_inputs
        try:
            if (len(att) == 3 and (tq is None or len(tq) == 3)
                    and (vi is None or len(vi) == 2)
                    and math.isfinite(command.thrust_n + att[0] + att[1] + att[2]
                                      + (tq[0] + tq[1] + tq[2] if tq is not None else 0.0)
                                      + (vi[0] + vi[1] if vi is not None else 0.0))):
                return command
        except (TypeError, ValueError):
            pass  # not numbers: named below
    if not isinstance(command, Command):
        raise ControllerError(f"controller {name} returned {type(command).__name__}, "
                              "not a Command")
    try:
        att = tuple(float(a) for a in command.attitude_rad)
        tq = None if command.torque_nm is None else tuple(float(v) for v in command.torque_nm)
        vi = (None if command.virtual_inputs is None
              else tuple(float(v) for v in command.virtual_inputs))  # fmt: skip
        thrust = float(command.thrust_n)
    except (TypeError, ValueError) as exc:
        raise ControllerError(f"controller {name} returned a Command that is not numbers: "
                              f"{exc}") from None
    if len(att) != 3 or (tq is not None and len(tq) != 3) or (vi is not None and len(vi) != 2):
        raise ControllerError(f"controller {name} returned attitude/torque/virtual inputs of "
                              "the wrong shape (3, 3 and 2 values)")
    if not all(map(math.isfinite, (thrust, *att, *(tq or ()), *(vi or ())))):
        raise ControllerError(f"controller {name} returned a value that is not finite: "
                              f"thrust {thrust}, attitude {att}, torque {tq}"
                              + ("" if vi is None else f", virtual inputs {vi}"))
    return command


def disturbance_or_zero(controller: Controller) -> np.ndarray:
    """The controller's disturbance estimate (D_* order), zeros without an observer."""
    d = controller.disturbance_estimate()
    return np.zeros(N_AXES) if d is None else np.asarray(d, dtype=float)
