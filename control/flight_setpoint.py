"""From a paper controller's output to an attitude + thrust setpoint for a real vehicle.

The pure part of what the offboard node (bridge/offboard/offboard_node.py) does on every state
sample, shared with the offline flight runner (sim/flight_runner.py) so both fly the same law:

1. the controller (control/plugin.py; the paper's through control/builtin.py) gives the
   collective thrust (Fz of eq. 11) and the desired attitude (for the paper's: roll/pitch of
   eq. 3 corrected, tilt clipped to ``FLIGHT_TILT_MAX_RAD``, and the reference yaw); a
   controller that raises or answers something that is not a finite Command ends the flight
   with a :class:`~quadsil.control.plugin.ControllerError` naming it;
2. Fz in newtons becomes PX4's normalised thrust through the airframe's rotor model (a
   callable passed in: ``vehicle/thrust_model.py ThrustModel.normalised``; control/ does not
   import vehicle/);
3. until the vehicle has risen ``liftoff_height_m`` above where the mission started, the
   attitude setpoint is level with the controller's yaw: a vehicle standing on the ground
   cannot tilt, so a tilted setpoint with rotors partly off would pin it there.

Frames: ENU/FLU, ZYX Euler (quadsil's); the caller converts the attitude to NED/FRD.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from quadsil.control.builtin import PaperController
from quadsil.control.discrete import DiscreteOutput
from quadsil.control.laws import N_CONTROLLER_STATES, N_OBSERVER_STATES
from quadsil.control.options import ControlOptions
from quadsil.control.plugin import (
    Command,
    Controller,
    Reference,
    State,
    VehicleModel,
    check_command,
    checked_call,
    checked_update,
    controller_name,
    disturbance_or_zero,
)
from quadsil.model.airframe import PaperParams
from quadsil.model.paper_model import S_Z, ModelReading

#: Tilt limit of the commanded attitude in flight (PX4's MPC_TILTMAX_AIR default, 45 deg).
FLIGHT_TILT_MAX_RAD = math.radians(45.0)
#: Height above the start (m) from which the controller's roll/pitch are sent.
LIFTOFF_HEIGHT_M = 0.05


def flight_options(
    base: ControlOptions | None, thrust_min_n: float, thrust_max_n: float
) -> ControlOptions:
    """Control options for a real vehicle: the thrust limits are what the rotors can give
    (``ThrustModel.limits_n()``), so the cascade clips Fz there and the observer's model
    (eq. 24) uses the thrust the vehicle really produces — with unlimited thrust a saturated
    climb would read as a huge disturbance; the tilt is limited to ``FLIGHT_TILT_MAX_RAD``
    unless ``base`` limits it more."""
    base = base or ControlOptions()
    return replace(
        base,
        thrust_min_n=max(base.thrust_min_n, thrust_min_n),
        thrust_max_n=min(base.thrust_max_n, thrust_max_n),
        tilt_max_rad=min(base.tilt_max_rad, FLIGHT_TILT_MAX_RAD),
    )


@dataclass
class FlightSetpoint:
    """One setpoint: attitude (ENU/FLU ZYX, rad), normalised thrust, and the law's output."""

    attitude_rad: tuple[float, float, float]
    thrust_norm: float
    output: DiscreteOutput


#: The states logged for a controller that is not one of the paper's (shared, read-only).
_NO_CONTROLLER_STATE = np.full(N_CONTROLLER_STATES, math.nan)
_NO_OBSERVER_STATE = np.full(N_OBSERVER_STATES, math.nan)
_NO_CONTROLLER_STATE.flags.writeable = _NO_OBSERVER_STATE.flags.writeable = False


def output_of(controller: Controller, t: float, command: Command) -> DiscreteOutput:
    """What one update gives, as the logs and telemetry take it: a paper controller's
    inputs and states from its law; for any other controller Fz, its torques (NaN when it
    gives none), its disturbance estimate (zeros without one), NaN states."""
    law = getattr(controller, "law", None)
    if isinstance(controller, PaperController) and law is not None:
        u = law.u.copy()
        cs = controller.z[:N_CONTROLLER_STATES].copy()
        ob = controller.z[N_CONTROLLER_STATES:].copy()
    else:
        tq = command.torque_nm or (math.nan,) * 3
        u = np.array([command.thrust_n, *tq, math.nan, math.nan], dtype=float)
        cs, ob = _NO_CONTROLLER_STATE, _NO_OBSERVER_STATE
    att = command.attitude_rad
    return DiscreteOutput(
        t=float(t), thrust_n=float(command.thrust_n), phi_des_rad=float(att[0]),
        theta_des_rad=float(att[1]), psi_des_rad=float(att[2]),
        d_hat=disturbance_or_zero(controller), u=u, controller_state=cs, observer_state=ob,
    )  # fmt: skip


class FlightSetpointLaw:
    """A controller (control/plugin.py) turned into attitude + normalised thrust setpoints
    for ``vehicle``."""

    def __init__(
        self,
        controller: Controller,
        vehicle: VehicleModel,
        thrust_normalised: Callable[[float], float],
        liftoff_height_m: float = LIFTOFF_HEIGHT_M,
    ) -> None:
        self.controller = controller
        #: the controller's update is PaperController's own (its ``sample`` takes the arrays)
        self.paper_update = type(controller).update is PaperController.update
        self.vehicle = vehicle
        self.thrust_normalised = thrust_normalised
        self.liftoff_height_m = liftoff_height_m
        self.start_height_m = 0.0
        self.lifted_off = False

    def start(self, x12: np.ndarray) -> None:
        """A new mission from the state x12 at t = 0 (the controller reset)."""
        self.start_height_m = float(x12[S_Z])
        self.lifted_off = False
        self.controller.reset(self.vehicle)

    def update(self, t: float, x12: np.ndarray, ref12: np.ndarray) -> FlightSetpoint:
        """The setpoint for sample (t, x12, ref12); ControllerError if the controller
        misbehaves (control/plugin.py ``checked_update``)."""
        ctl = self.controller
        if self.paper_update:  # the paper's laws: straight from the arrays, no State/Reference
            command = check_command(controller_name(ctl),
                                    checked_call(ctl, "update", t, ctl.sample, t, x12, ref12), t)
        else:
            command = checked_update(ctl, t, State.from_x12(x12), Reference.from_r12(ref12))
        out = output_of(self.controller, t, command)
        thrust = self.thrust_normalised(out.thrust_n)
        if not self.lifted_off:
            self.lifted_off = float(x12[S_Z]) - self.start_height_m > self.liftoff_height_m
        if self.lifted_off:
            att = (out.phi_des_rad, out.theta_des_rad, out.psi_des_rad)
        else:
            att = (0.0, 0.0, out.psi_des_rad)
        return FlightSetpoint(att, thrust, out)


def flight_vehicle_model(airframe: PaperParams, thrust_min_n: float, thrust_max_n: float,
                         reading: ModelReading = ModelReading.PHYSICAL) -> VehicleModel:
    """What a controller is told of a real vehicle (flight model, SIL, PX4): the rotors'
    thrust range, the flight tilt limit ``FLIGHT_TILT_MAX_RAD``, torques not flown."""
    return VehicleModel(airframe, thrust_min_n, thrust_max_n, FLIGHT_TILT_MAX_RAD, reading,
                        flies_torques=False)
