"""Parrot Mambo for the 6-DOF flight model.

Rigid body: the paper's Table 17 (mass, arm, Ix, Iy, Iz, translational damping xi_x, xi_y,
xi_z). Motor model: not the paper's kF = 0.01 N/(rad/s)^2, which is not physical
(docs/paper-reading.md), but the Parrot minidrone model of Parrot-Developers/RollingSpiderEdu
(``mdl_quadrotor.m``, ``quadEDT``): rotor radius r, air density rho, thrust coefficient Ct,
torque coefficient Cq = Ct sqrt(Ct / 2) (the paper's "kM"), motor command c in [10, 500] with
omega^2 = 13840.8 c; hence kF = Ct rho (pi r^2) r^2 and moment constant Cq r / Ct. The
normalised command u in [0, 1] maps to c = 10 + 490 u (thrust linear in u).

Assumed: rotor time constants as Gazebo's motor-model defaults, angular damping 0, rotor drag
0. Rotor order and spin are PX4's quad-X (front-right CCW, rear-left CCW, front-left CW,
rear-right CW), so PX4-style autopilots fly it unchanged.
"""

from __future__ import annotations

import math

from quadsil.vehicle.airframes.flight_airframe import (
    CommandMapping,
    FlightAirframe,
    MotorModel,
    Rotor,
    Spin,
)

RHO_KG_M3 = 1.184  # RollingSpiderEdu mdl_quadrotor rho
ROTOR_RADIUS_M = 0.033  # r
CT = 0.0107  # non-dimensional thrust coefficient
CQ = CT * math.sqrt(CT / 2.0)  # non-dimensional torque coefficient (= 7.826e-4)
COMMAND_TO_W2 = 13840.8  # (rad/s)^2 per motor command unit (motorcommandToW2_gain)
COMMAND_MIN, COMMAND_MAX = 10.0, 500.0  # flight-controller saturation of the motor command
BLADE_MASS_KG = 0.0015 / 4  # Mb

_AREA = math.pi * ROTOR_RADIUS_M**2
KF = CT * RHO_KG_M3 * _AREA * ROTOR_RADIUS_M**2  # N/(rad/s)^2
KQ = CQ * RHO_KG_M3 * _AREA * ROTOR_RADIUS_M**3  # N m/(rad/s)^2

MAMBO_MOTOR = MotorModel(
    motor_constant_n_s2_rad2=KF,
    moment_constant_m=KQ / KF,
    time_constant_up_s=1.0 / 80.0,  # assumed: gazebo_motor_model default
    time_constant_down_s=1.0 / 40.0,  # assumed: gazebo_motor_model default
    max_speed_rad_s=math.sqrt(COMMAND_MAX * COMMAND_TO_W2),
    command_mapping=CommandMapping.LINEAR_SPEED_SQUARED,
    command_offset=COMMAND_MIN * COMMAND_TO_W2,  # (rad/s)^2 at u = 0 (idle while armed)
    command_scale=(COMMAND_MAX - COMMAND_MIN) * COMMAND_TO_W2,  # (rad/s)^2 per unit u
    disarmed_speed_rad_s=0.0,
    rotor_drag_coefficient_n_s_rad_m=0.0,
    rolling_moment_coefficient_n_s_rad=0.0,
    rotor_inertia_kg_m2=2 * BLADE_MASS_KG * ROTOR_RADIUS_M**2 / 4,  # nb * Mb r^2 / 4
    axial_speed_limit_m_s=0.0,
)

_L = 0.062  # m, arm length (Table 17)
_A = _L / math.sqrt(2.0)  # X configuration: arms at 45 degrees

MAMBO_FLIGHT = FlightAirframe(
    name="mambo",
    mass_kg=0.063,  # Table 17
    inertia_kg_m2=(5.8286e-5, 7.1691e-5, 1e-4),  # Table 17
    rotors=(
        Rotor((_A, -_A, 0.0), Spin.CCW),  # front right, Motor1
        Rotor((-_A, _A, 0.0), Spin.CCW),  # rear left, Motor2
        Rotor((_A, _A, 0.0), Spin.CW),  # front left, Motor3
        Rotor((-_A, -_A, 0.0), Spin.CW),  # rear right, Motor4
    ),
    motor=MAMBO_MOTOR,
    linear_drag_n_s_m=(0.075, 0.075, 0.075),  # Table 17 xi_x, xi_y, xi_z
    angular_damping_n_m_s_rad=(0.0, 0.0, 0.0),  # assumed, see the module docstring
    source="rigid body: paper Table 17; motor: Parrot-Developers/RollingSpiderEdu mdl_quadrotor",
)
