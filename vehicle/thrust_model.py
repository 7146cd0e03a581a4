"""Collective thrust in newtons <-> PX4's normalised thrust, and the paper-model parameters of a
flight airframe: what a controller built on the paper's model needs to fly a real airframe.

Moved from bridge/offboard/offboard_node.py so that the offboard node (SIL) and the offline flight
runner (sim/flight_runner.py) use one mapping. Pure functions of the airframe file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from quadsil.model.airframe import PaperParams
from quadsil.vehicle.airframes.flight_airframe import FlightAirframe


@dataclass(frozen=True)
class ThrustModel:
    """Collective thrust in newtons <-> PX4's normalised thrust, through the airframe's rotors.

    With no torque demand PX4's allocator (and the embedded autopilot's,
    autopilot/flight/control_allocator.py) puts every motor at the commanded collective thrust t
    (THR_MDL_FAC = 0); the vehicle turns motor command u into a rotor speed
    by its ESC mapping (iris, Gazebo-classic: omega = 100 + 1000 u rad/s) and each rotor
    gives T = k omega^2. Hence, for n rotors,

        t = u(omega),  omega = sqrt(Fz / (n k))   (u = MotorModel.command_for_speed),

    clipped to [0, 1]. Hover thrust is the same map at Fz = m g (about 0.705 for the iris),
    known from the airframe file — PX4's MPC_THR_HOVER is not applied to attitude setpoints.
    """

    n_rotors: int
    motor_constant_n_s2_rad2: float
    airframe: FlightAirframe

    @classmethod
    def from_airframe(cls, airframe: FlightAirframe) -> ThrustModel:
        return cls(len(airframe.rotors), airframe.motor.motor_constant_n_s2_rad2, airframe)

    def normalised(self, thrust_n: float) -> float:
        if not math.isfinite(thrust_n) or thrust_n <= 0.0:
            return 0.0
        omega = math.sqrt(thrust_n / (self.n_rotors * self.motor_constant_n_s2_rad2))
        u = self.airframe.motor.command_for_speed(omega)
        return 0.0 if u < 0.0 else 1.0 if u > 1.0 else float(u)

    def thrust_n(self, normalised: float) -> float:
        """Collective thrust (N) the vehicle gives at normalised thrust t (inverse map)."""
        omega = self.airframe.motor.reference_speed(min(max(normalised, 0.0), 1.0))
        return self.n_rotors * self.motor_constant_n_s2_rad2 * omega * omega

    def limits_n(self) -> tuple[float, float]:
        """(thrust at t = 0, thrust at t = 1) in N: what the rotors can give when armed."""
        return self.thrust_n(0.0), self.thrust_n(1.0)

    @property
    def hover(self) -> float:
        af = self.airframe
        return self.normalised(af.mass_kg * af.gravity_m_s2)


def paper_params_for(airframe: FlightAirframe) -> PaperParams:
    """The paper model's parameters (eq. 1) of a flight airframe, for the controller's
    feedback linearisation: mass, gravity, inertia, linear drag as xi, rotor inertia."""
    arm = max(math.hypot(r.position_flu_m[0], r.position_flu_m[1]) for r in airframe.rotors)
    return PaperParams(
        name=airframe.name,
        mass_kg=airframe.mass_kg,
        gravity_m_s2=airframe.gravity_m_s2,
        ixx_kg_m2=airframe.inertia_kg_m2[0],
        iyy_kg_m2=airframe.inertia_kg_m2[1],
        izz_kg_m2=airframe.inertia_kg_m2[2],
        rotor_inertia_kg_m2=0.0,  # the cascade leaves I_r out of the cancellation anyway
        xi_x_n_s_m=airframe.linear_drag_n_s_m[0],
        xi_y_n_s_m=airframe.linear_drag_n_s_m[1],
        xi_z_n_s_m=airframe.linear_drag_n_s_m[2],
        xi_phi_n_m_s=airframe.angular_damping_n_m_s_rad[0],
        xi_theta_n_m_s=airframe.angular_damping_n_m_s_rad[1],
        xi_psi_n_m_s=airframe.angular_damping_n_m_s_rad[2],
        arm_length_m=arm,
        k_f=airframe.motor.motor_constant_n_s2_rad2,
        k_m=airframe.motor.motor_constant_n_s2_rad2 * airframe.motor.moment_constant_m,
    )
