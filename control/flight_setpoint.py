"""From a paper controller's output to an attitude + thrust setpoint for a real vehicle.

The pure part of what the offboard node (bridge/offboard/offboard_node.py) does on every state
sample, shared with the offline flight runner (sim/flight_runner.py) so both fly the same law:

1. the controller (control/discrete.py) gives Fz (eq. 11) and the desired roll/pitch (eq. 3
   corrected, tilt clipped to ``FLIGHT_TILT_MAX_RAD`` through :func:`flight_options`) and the
   reference yaw;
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

from quadsil.control.discrete import DiscreteController, DiscreteOutput
from quadsil.control.options import ControlOptions
from quadsil.model.paper_model import S_Z  # state slots, as control/discrete.py uses them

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


class FlightSetpointLaw:
    """A :class:`DiscreteController` turned into attitude + normalised thrust setpoints."""

    def __init__(
        self,
        controller: DiscreteController,
        thrust_normalised: Callable[[float], float],
        liftoff_height_m: float = LIFTOFF_HEIGHT_M,
    ) -> None:
        self.controller = controller
        self.thrust_normalised = thrust_normalised
        self.liftoff_height_m = liftoff_height_m
        self.start_height_m = 0.0
        self.lifted_off = False

    def start(self, x12: np.ndarray) -> None:
        """A new mission from the state x12 at t = 0 (controller states zeroed)."""
        self.start_height_m = float(x12[S_Z])
        self.lifted_off = False
        self.controller.reset()

    def update(self, t: float, x12: np.ndarray, ref12: np.ndarray) -> FlightSetpoint:
        out = self.controller.update(t, x12, ref12)
        thrust = self.thrust_normalised(out.thrust_n)
        if not self.lifted_off:
            self.lifted_off = float(x12[S_Z]) - self.start_height_m > self.liftoff_height_m
        if self.lifted_off:
            att = (out.phi_des_rad, out.theta_des_rad, out.psi_des_rad)
        else:
            att = (0.0, 0.0, out.psi_des_rad)
        return FlightSetpoint(att, thrust, out)
