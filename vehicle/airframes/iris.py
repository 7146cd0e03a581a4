"""3DR Iris as PX4's Gazebo-classic model flies it: the PX4-default quad for ``quadsil vehicle``.

PX4's SITL airframes 10015 (gazebo-classic_iris) and 10016 (none_iris) are tuned for this
model, so PX4 flies it with its stock parameters. Every value below is from
PX4/PX4-SITL_gazebo-classic ``models/iris/iris.sdf.jinja`` unless marked otherwise.

Rotor positions are the SDF's rotor joint poses in body FLU (PX4's CA_ROTORn_PX/PY for 10015
use slightly different numbers, (±0.1515, ±0.245 / ±0.1875) FRD, for allocation only; the
physics follows the SDF). Rotor order = SDF motorNumber = PX4 Motor1..4:
front-right CCW, rear-left CCW, front-left CW, rear-right CW.
"""

from __future__ import annotations

from quadsil.vehicle.airframes.flight_airframe import (
    CommandMapping,
    FlightAirframe,
    MotorModel,
    Rotor,
    Spin,
)

#: Gazebo ``gazebo_motor_model`` parameters of every iris rotor (iris.sdf.jinja).
IRIS_MOTOR = MotorModel(
    motor_constant_n_s2_rad2=5.84e-06,  # motorConstant
    moment_constant_m=0.06,  # momentConstant
    time_constant_up_s=0.0125,  # timeConstantUp
    time_constant_down_s=0.025,  # timeConstantDown
    max_speed_rad_s=1100.0,  # maxRotVelocity
    # gazebo_mavlink_interface channel config for the iris rotors: input_offset 0,
    # input_scaling 1000, zero_position_armed 100 -> omega = 100 + 1000 u while armed;
    # zero_position_disarmed 0 -> rotors stopped while disarmed.
    command_mapping=CommandMapping.LINEAR_SPEED,
    command_offset=100.0,  # rad/s
    command_scale=1000.0,  # rad/s per unit command
    disarmed_speed_rad_s=0.0,
    rotor_drag_coefficient_n_s_rad_m=1.75e-4,  # rotorDragCoefficient
    rolling_moment_coefficient_n_s_rad=1e-6,  # rollingMomentCoefficient
    rotor_inertia_kg_m2=2.74004e-4,  # rotor_i link <izz> (spin axis)
    axial_speed_limit_m_s=25.0,  # gazebo_motor_model.cpp thrust fall-off (1 - v/25)
)

_Z = 0.023  # m, rotor joints sit 0.023 m above the base link origin

IRIS = FlightAirframe(
    name="iris",
    # base_link 1.5 + /imu_link 0.015 + gps0 link 0.01 + 4 rotors x 0.005 (SDF masses).
    mass_kg=1.545,
    # base_link inertia; the rotor links add about 1-2 % (parallel-axis), left out.
    inertia_kg_m2=(0.029125, 0.029125, 0.055225),
    rotors=(
        Rotor((0.13, -0.22, _Z), Spin.CCW),  # rotor_0, front right, PX4 Motor1
        Rotor((-0.13, 0.20, _Z), Spin.CCW),  # rotor_1, rear left, Motor2
        Rotor((0.13, 0.22, _Z), Spin.CW),  # rotor_2, front left, Motor3
        Rotor((-0.13, -0.20, _Z), Spin.CW),  # rotor_3, rear right, Motor4
    ),
    motor=IRIS_MOTOR,
    linear_drag_n_s_m=(0.0, 0.0, 0.0),  # base_link has an empty <velocity_decay/>: none
    angular_damping_n_m_s_rad=(0.0, 0.0, 0.0),  # likewise none
    source="PX4/PX4-SITL_gazebo-classic models/iris/iris.sdf.jinja",
)
