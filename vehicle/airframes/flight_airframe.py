"""Parameters of a flight-grade airframe for the 6-DOF model (rigid body + rotors).

Frames: rotor positions are given in **body FLU** (x forward, y left, z up), quadsil's body
frame; the rotor spin axis is body +z (up). A rotor's spin direction is the direction of
rotation *seen from above*: counter-clockwise (CCW) is a positive angular velocity about body
+z, so its aerodynamic reaction torque on the body is about -z (FLU), i.e. +z in FRD — the
convention of PX4's control allocator (``CA_ROTORn_KM`` > 0 for CCW) and of Gazebo's
``gazebo_motor_model`` (``turningDirection ccw`` = +1).

Rotor order is PX4's quad-X output order: index i is ``HIL_ACTUATOR_CONTROLS.controls[i]``,
i.e. PX4 Motor(i+1). Every field carries its unit in the name or in the comment, and the
airframe modules under ``vehicle/airframes/`` cite the source of every value.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Spin(enum.IntEnum):
    """Rotor spin seen from above; the value is the sign of its angular velocity about +z up."""

    CCW = 1
    CW = -1


class CommandMapping(enum.Enum):
    """How a normalised motor command u in [0, 1] (armed) becomes a rotor speed reference.

    ``LINEAR_SPEED``: omega = offset + scale * u (Gazebo-classic ``gazebo_mavlink_interface``:
    (u + input_offset) * input_scaling + zero_position_armed).
    ``LINEAR_SPEED_SQUARED``: omega^2 = offset + scale * u (an ESC whose command is
    proportional to omega^2, i.e. thrust linear in the command, as in Parrot's minidrone
    model where motor command c in [10, 500] gives omega^2 = 13840.8 * c).
    """

    LINEAR_SPEED = "linear_speed"
    LINEAR_SPEED_SQUARED = "linear_speed_squared"


@dataclass(frozen=True)
class Rotor:
    """One rotor: where it sits and which way it turns."""

    position_flu_m: tuple[float, float, float]  # m, rotor hub in body FLU from the centre of mass
    spin: Spin  # seen from above


@dataclass(frozen=True)
class MotorModel:
    """Rotor/motor/ESC model, shared by all rotors of an airframe (as in the Gazebo models).

    Thrust of one rotor T = motor_constant * omega^2 (along body +z), scaled by
    max(0, 1 - v_axial / axial_speed_limit) when climbing (Gazebo's empirical factor);
    aerodynamic reaction torque = moment_constant * T about -spin * z;
    rotor drag force = -|omega| * rotor_drag_coefficient * v_perp (body FLU, horizontal part of
    the body velocity); rolling moment = -spin * |omega| * rolling_moment_coefficient * v_perp.
    """

    motor_constant_n_s2_rad2: float  # N/(rad/s)^2, thrust = k * omega^2
    moment_constant_m: float  # m, reaction torque / thrust (Gazebo ``momentConstant``)
    time_constant_up_s: float  # s, first-order spin-up time constant
    time_constant_down_s: float  # s, first-order spin-down time constant
    max_speed_rad_s: float  # rad/s, rotor speed saturation (``maxRotVelocity``)
    command_mapping: CommandMapping
    # At u = 0 while armed: rad/s (LINEAR_SPEED) or (rad/s)^2 (LINEAR_SPEED_SQUARED).
    command_offset: float
    command_scale: float  # rad/s or (rad/s)^2 per unit command
    disarmed_speed_rad_s: float = 0.0  # rad/s, reference while disarmed (rotors stopped)
    # N/((rad/s)(m/s)), Gazebo ``rotorDragCoefficient``
    rotor_drag_coefficient_n_s_rad_m: float = 0.0
    # N m/((rad/s)(m/s)), Gazebo ``rollingMomentCoefficient``
    rolling_moment_coefficient_n_s_rad: float = 0.0
    rotor_inertia_kg_m2: float = 0.0  # kg m^2, one rotor about its spin axis (gyroscopic term)
    axial_speed_limit_m_s: float = 25.0  # m/s, Gazebo's thrust fall-off speed (0 disables)

    def reference_speed(self, u: float) -> float:
        """Armed rotor speed reference (rad/s) for a command u already clamped to [0, 1]."""
        if self.command_mapping is CommandMapping.LINEAR_SPEED:
            w = self.command_offset + self.command_scale * u
        else:
            w = math.sqrt(max(0.0, self.command_offset + self.command_scale * u))
        return min(max(w, 0.0), self.max_speed_rad_s)

    def command_for_speed(self, omega_rad_s: float) -> float:
        """The (unclamped) command u that asks for rotor speed omega (inverse of the mapping)."""
        if self.command_mapping is CommandMapping.LINEAR_SPEED:
            return (omega_rad_s - self.command_offset) / self.command_scale
        return (omega_rad_s * omega_rad_s - self.command_offset) / self.command_scale

    def max_thrust_n(self) -> float:
        """Thrust of one rotor at the highest reachable speed (u = 1 or the speed limit)."""
        w = self.reference_speed(1.0)
        return self.motor_constant_n_s2_rad2 * w * w


@dataclass(frozen=True)
class FlightAirframe:
    """A quadrotor for the 6-DOF model. Rotors in PX4 output order (controls[i] -> rotors[i])."""

    name: str
    mass_kg: float  # kg, total mass
    inertia_kg_m2: tuple[float, float, float]  # kg m^2, principal Ixx, Iyy, Izz (body FLU axes)
    rotors: tuple[Rotor, ...]
    motor: MotorModel
    # Linear drag on the world-frame velocity, per world axis (the paper's xi_x, xi_y, xi_z of
    # eq. (1): acceleration -xi * v / m).
    linear_drag_n_s_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N s/m
    # Angular damping on the body rates (the paper's xi_phi, xi_theta, xi_psi of eq. (1)).
    angular_damping_n_m_s_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N m s/rad
    gravity_m_s2: float = 9.80665  # m/s^2, standard gravity (Gazebo uses 9.8068; the change is nil)
    source: str = ""  # where the values come from (one line)

    def hover_thrust_per_rotor_n(self) -> float:
        """Thrust each rotor must give to hold the weight (N)."""
        return self.mass_kg * self.gravity_m_s2 / len(self.rotors)

    def hover_speed_rad_s(self) -> float:
        """Rotor speed at hover (rad/s), ignoring drag."""
        return math.sqrt(self.hover_thrust_per_rotor_n() / self.motor.motor_constant_n_s2_rad2)

    def hover_command(self) -> float:
        """Normalised motor command (0..1) that holds hover, from the command mapping."""
        return self.motor.command_for_speed(self.hover_speed_rad_s())

    def thrust_to_weight(self) -> float:
        """Maximum total thrust over weight."""
        return len(self.rotors) * self.motor.max_thrust_n() / (self.mass_kg * self.gravity_m_s2)
