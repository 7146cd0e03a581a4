"""Holybro X500 as in PX4's new-Gazebo model (PX4/PX4-gazebo-models ``models/x500`` and
``models/x500_base``).

PX4 flies the real x500 through ``gz_bridge``, not the MAVLink simulator API, with airframe
4001 (gz_x500). Its ESC output is a rotor-speed command between ``SIM_GZ_EC_MIN`` 150 and
``SIM_GZ_EC_MAX`` 1000 rad/s; the mapping omega = 150 + 850 u used here assumes it is linear in
the normalised output (unconfirmed). With airframe 10016 (iris
tuning) PX4 will fly it, but the iris is the airframe its stock parameters are tuned for.
"""

from __future__ import annotations

from quadsil.vehicle.airframes.flight_airframe import (
    CommandMapping,
    FlightAirframe,
    MotorModel,
    Rotor,
    Spin,
)

X500_MOTOR = MotorModel(
    motor_constant_n_s2_rad2=8.54858e-06,  # x500 model.sdf motorConstant
    moment_constant_m=0.016,  # momentConstant
    time_constant_up_s=0.0125,  # timeConstantUp
    time_constant_down_s=0.025,  # timeConstantDown
    max_speed_rad_s=1000.0,  # maxRotVelocity
    command_mapping=CommandMapping.LINEAR_SPEED,
    command_offset=150.0,  # rad/s, SIM_GZ_EC_MIN (assumed linear mapping)
    command_scale=850.0,  # rad/s per unit, SIM_GZ_EC_MAX - SIM_GZ_EC_MIN
    disarmed_speed_rad_s=0.0,
    rotor_drag_coefficient_n_s_rad_m=8.06428e-05,  # rotorDragCoefficient
    rolling_moment_coefficient_n_s_rad=1e-06,  # rollingMomentCoefficient
    # Assumed (not read): a 10-inch two-blade prop of ~16 g, m r^2 / 12 with r = 0.127 m.
    rotor_inertia_kg_m2=2.2e-5,
    axial_speed_limit_m_s=25.0,
)

X500 = FlightAirframe(
    name="x500",
    mass_kg=2.0644,  # base 2.0 + 4 rotors x 0.0161 (x500_base / x500 SDF)
    inertia_kg_m2=(0.021667, 0.021667, 0.04),  # x500_base base_link inertia
    rotors=(
        Rotor((0.174, -0.174, 0.0), Spin.CCW),  # rotor_0, front right, PX4 Motor1
        Rotor((-0.174, 0.174, 0.0), Spin.CCW),  # rotor_1, rear left, Motor2
        Rotor((0.174, 0.174, 0.0), Spin.CW),  # rotor_2, front left, Motor3
        Rotor((-0.174, -0.174, 0.0), Spin.CW),  # rotor_3, rear right, Motor4
    ),
    motor=X500_MOTOR,
    source="PX4/PX4-gazebo-models models/x500{,_base}/model.sdf",
)
