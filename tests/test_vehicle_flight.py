"""The 6-DOF flight vehicle without the network: airframes, rotors, rigid body, ground, sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsil.vehicle.airframes.flight_airframe import Spin
from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe
from quadsil.vehicle.ground import ContactState, CrashReason
from quadsil.vehicle.rigid_body import RigidBody
from quadsil.vehicle.rotors import Rotors
from quadsil.vehicle.sensors.barometer import isa_pressure_pa, isa_temperature_c

DT = 0.004
IRIS = flight_airframe("iris")
MAMBO = flight_airframe("mambo")


def make(airframe=IRIS, seed=0, **kw) -> FlightVehicle:
    return FlightVehicle(FlightVehicleConfig(airframe=airframe, seed=seed, **kw))


def hover_in_air(v: FlightVehicle, z: float = 10.0) -> float:
    """Place the vehicle at rest at z with its rotors already at hover speed."""
    w = v.airframe.hover_speed_rad_s()
    v.set_pose((0.0, 0.0, z), (1.0, 0.0, 0.0, 0.0), rotor_speed_rad_s=[w] * v.rotors.n)
    return v.airframe.hover_command()


# ------------------------------------------------------------------ airframes


def test_iris_matches_gazebo_hover_point():
    # PX4's Gazebo iris hovers at u ~ 0.71, thrust/weight ~ 1.86.
    assert IRIS.hover_command() == pytest.approx(0.705, abs=0.005)
    assert IRIS.thrust_to_weight() == pytest.approx(1.86, abs=0.02)
    assert [r.spin for r in IRIS.rotors] == [Spin.CCW, Spin.CCW, Spin.CW, Spin.CW]
    # PX4 quad-X order in FLU: front-right, rear-left, front-left, rear-right.
    signs = [(np.sign(r.position_flu_m[0]), np.sign(r.position_flu_m[1])) for r in IRIS.rotors]
    assert signs == [(1, -1), (-1, 1), (1, 1), (-1, -1)]


def test_mambo_motor_model_is_physical():
    m = MAMBO.motor
    assert m.motor_constant_n_s2_rad2 == pytest.approx(4.72e-8, rel=0.01)
    assert MAMBO.mass_kg == 0.063 and MAMBO.inertia_kg_m2 == (5.8286e-5, 7.1691e-5, 1e-4)
    assert 1500 < MAMBO.hover_speed_rad_s() < 2000
    assert 1.5 < MAMBO.thrust_to_weight() < 3.0
    assert 0.3 < MAMBO.hover_command() < 0.6


@pytest.mark.parametrize("name", ["iris", "x500", "mambo"])
def test_every_airframe_hovers_open_loop(name):
    af = flight_airframe(name)
    v = make(af)
    u = hover_in_air(v)
    for _ in range(500):  # 2 s
        v.step(DT, (u,) * 4, True)
    t = v.truth()
    assert abs(t.pos_enu_m[2] - 10.0) < 0.02
    assert np.all(np.abs(t.rate_flu_rad_s) < 1e-6)
    assert v.contact is ContactState.AIRBORNE


# ------------------------------------------------------------------ rotors


def test_known_command_gives_thrust_and_yaw_torque_per_rotor():
    r = Rotors(IRIS)
    for _ in range(500):
        r.step(DT, (0.5,) * 4, True)
    w = 100 + 1000 * 0.5  # Gazebo iris mapping
    assert r.speed_rad_s == pytest.approx([w] * 4, rel=1e-6)
    thrust = 5.84e-6 * w * w
    assert r.thrust_n == pytest.approx([thrust] * 4, rel=1e-6)
    # Reaction torque in FLU: CCW rotors (0, 1) yaw the body clockwise (-z FLU = +z FRD).
    km = 0.06
    assert r.yaw_torque_flu_nm == pytest.approx(
        [-km * thrust, -km * thrust, km * thrust, km * thrust], rel=1e-6
    )
    fx, fy, fz = r.force_body_flu_n
    assert (fx, fy) == (0.0, 0.0) and fz == pytest.approx(4 * thrust)
    assert r.torque_body_flu_nm == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_single_rotor_torque_geometry():
    r = Rotors(IRIS)
    for _ in range(500):
        r.step(DT, (1.0, 0.0, 0.0, 0.0), True)  # only Motor1, front right
    t0 = r.thrust_n[0]
    t_idle = r.thrust_n[1]
    tx, ty, tz = r.torque_body_flu_nm
    # front-right lifts: rolls left (negative about forward x) and pitches nose up
    # (negative about FLU y, which points left).
    assert tx == pytest.approx(-0.22 * t0 + (0.2 + 0.22 - 0.2) * t_idle, rel=1e-6)
    assert ty == pytest.approx(-0.13 * t0 + (0.13 - 0.13 + 0.13) * t_idle, rel=1e-6)
    assert tz < 0.0  # CCW rotor dominant: clockwise yaw seen from above


def test_rotor_time_constants_and_saturation():
    r = Rotors(IRIS)
    r.step(1.0, (0.0,) * 4, True)
    assert r.speed_rad_s[0] == pytest.approx(100.0, rel=1e-3)  # armed idle
    for _ in range(4):  # 4 steps of 3.125 ms = one spin-up time constant
        r.step(0.0125 / 4, (1.0,) * 4, True)
    # one time constant: 63 % of the way from 100 to the limit 1100 rad/s
    assert r.speed_rad_s[0] == pytest.approx(100 + 1000 * (1 - math.exp(-1)), rel=1e-6)
    for _ in range(200):
        r.step(DT, (5.0,) * 4, True)  # out of range: clamped, then limited
    assert max(r.speed_rad_s) <= 1100.0 + 1e-9
    for _ in range(4):
        r.step(0.025 / 4, (0.0,) * 4, False)  # disarmed: spin down with tau_down to 0
    assert r.speed_rad_s[0] == pytest.approx(1100 * math.exp(-1), rel=1e-3)


def test_mambo_thrust_is_linear_in_command():
    r = Rotors(MAMBO)
    thrusts = []
    for u in (0.2, 0.4, 0.8):
        for _ in range(500):
            r.step(DT, (u,) * 4, True)
        thrusts.append(r.thrust_n[0])
    slope1 = (thrusts[1] - thrusts[0]) / 0.2
    slope2 = (thrusts[2] - thrusts[1]) / 0.4
    assert slope1 == pytest.approx(slope2, rel=1e-6)
    assert r.speed_rad_s[0] < MAMBO.motor.max_speed_rad_s


# ------------------------------------------------------------------ rigid body


def test_rigid_body_torque_free_rotation_and_gyroscopic_term():
    b = RigidBody(1.0, (0.01, 0.02, 0.03))
    b.set_state(pos_enu_m=(0, 0, 100), rate_flu_rad_s=(0.0, 0.0, 1.0))
    for _ in range(250):
        b.step(DT, (0.0, 0.0, 9.80665), (0, 0, 0), (0, 0, 0), 0.0)
    s = b.state()
    assert s.rate_flu_rad_s == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)  # principal axis spin
    assert 2 * math.atan2(s.q_enu_flu[3], s.q_enu_flu[0]) == pytest.approx(1.0, abs=1e-9)
    assert np.linalg.norm(s.q_enu_flu) == pytest.approx(1.0, abs=1e-12)
    # gyroscopic: with rotor momentum h along +z, a pitch rate q gives roll accel -h q / Ix
    b.set_state(pos_enu_m=(0, 0, 100), rate_flu_rad_s=(0.0, 0.1, 0.0))
    d = b.derivative(b.x, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.002)
    assert d[10] == pytest.approx(-0.002 * 0.1 / 0.01)


def test_paper_damping_terms():
    # eq. (1): xdot' = -xi_x xdot / m (no thrust in x at level attitude, gravity compensated).
    b = RigidBody(0.063, MAMBO.inertia_kg_m2, linear_drag_n_s_m=(0.075, 0.075, 0.075),
                  angular_damping_n_m_s_rad=(1e-6, 1e-6, 1e-6))
    b.set_state(pos_enu_m=(0, 0, 10), vel_enu_m_s=(1.0, 0.0, 0.0), rate_flu_rad_s=(0, 0, 0.5))
    d = b.derivative(b.x, (0.0, 0.0, 0.063 * 9.80665), (0, 0, 0), (0, 0, 0), 0.0)
    assert d[3] == pytest.approx(-0.075 / 0.063)
    assert d[5] == pytest.approx(0.0, abs=1e-12)
    assert d[12] == pytest.approx(-1e-6 * 0.5 / 1e-4)


# ------------------------------------------------------------------ ground and crashes


def test_sits_still_on_the_ground_while_disarmed():
    v = make()
    x0 = list(v.body.x)
    acc = []
    gyro = []
    for _ in range(2500):  # 10 s, commands ignored while disarmed
        f = v.step(DT, (1.0, 1.0, 1.0, 1.0), False)
        acc.append(f.imu.accel_flu_m_s2)
        gyro.append(f.imu.gyro_flu_rad_s)
    assert v.body.x == x0  # exactly: no sinking, no jitter
    assert v.rotors.speed_rad_s.tolist() == [0.0] * 4
    assert v.contact is ContactState.LANDED
    assert np.mean(acc, axis=0) == pytest.approx((0.0, 0.0, 9.80665), abs=0.02)
    assert np.mean(gyro, axis=0) == pytest.approx((0.0, 0.0, 0.0), abs=0.003)
    assert np.std(np.array(acc)[:, 2]) > 0.05  # noisy above PX4's LSB (A11)


def test_lifts_off_climbs_and_lands_gently():
    v = make()
    u = IRIS.hover_command()
    sag = v.config.ground.static_sag_m
    for _ in range(250):  # spin up at idle-to-hover: no lift below the weight
        v.step(DT, (u - 0.02,) * 4, True)
    # 95 % of the weight: the preloaded gear extends towards its free length, feet still down
    assert v.contact is ContactState.LANDED and 0.0 < v.body.x[2] < sag
    for _ in range(500):
        v.step(DT, (u + 0.05,) * 4, True)
    assert v.contact is ContactState.AIRBORNE and v.body.x[2] > 1.0
    # descend slowly: slightly below hover until touchdown
    for _ in range(20000):
        vz = v.body.x[5]
        cmd = u - 0.01 if vz > -0.5 else u + 0.01
        v.step(DT, (cmd,) * 4, True)
        if v.contact is not ContactState.AIRBORNE:
            break
    assert v.contact is ContactState.LANDED
    assert v.crash_reason is CrashReason.NONE
    assert v.ground.last_touchdown_speed_m_s < 1.0
    for _ in range(250):  # disarmed: rotors stop, the body settles on its feet and rests
        v.step(DT, (0.0,) * 4, False)
    x = list(v.body.x)
    for _ in range(100):
        v.step(DT, (0.0,) * 4, False)
    assert v.body.x == x and v.ground.resting  # exactly still
    assert abs(x[2]) < 1e-4 and x[3:6] == [0.0, 0.0, 0.0]


def test_hard_impact_is_a_crash():
    v = make()
    v.set_pose((0, 0, 20.0), (1.0, 0, 0, 0))
    for _ in range(1500):
        v.step(DT, (0.0,) * 4, False)
    assert v.contact is ContactState.CRASHED
    assert v.crash_reason is CrashReason.HARD_IMPACT
    assert v.body.x[2] == 0.0


def test_landing_upside_down_is_flipped():
    v = make()
    roll = math.radians(150)
    v.set_pose((0, 0, 0.15), (math.cos(roll / 2), math.sin(roll / 2), 0, 0))
    for _ in range(250):
        v.step(DT, (0.0,) * 4, False)
    assert v.crash_reason is CrashReason.FLIPPED
    f = v.step(DT, (0.0,) * 4, False)
    assert f.imu.accel_flu_m_s2[2] < -5.0  # gravity reaction now points to body -z


def _touchdown(v: FlightVehicle, vz_m_s: float, steps: int = 150):
    """From 3 cm above the ground at vz_m_s, hover thrust until the feet touch, then idle.

    Returns the truth vertical acceleration and the IMU's FLU z specific force per step."""
    w = v.airframe.hover_speed_rad_s()
    v.set_pose((0.0, 0.0, 0.03), (1.0, 0.0, 0.0, 0.0), vel_enu_m_s=(0.0, 0.0, vz_m_s),
               rotor_speed_rad_s=[w] * v.rotors.n)
    u = v.airframe.hover_command()
    acc, imu = [], []
    for _ in range(steps):
        f = v.step(DT, (u if v.contact is ContactState.AIRBORNE else 0.3 * u,) * 4, True)
        acc.append(v.body.accel_enu_m_s2[2])
        imu.append(f.imu.accel_flu_m_s2[2])
    return np.array(acc), np.array(imu)


def test_touchdown_is_felt_by_the_accelerometer():
    # As in PX4 SITL, the IMU must see the contact force that stops the descent.
    v = make(seed=4)
    acc, imu = _touchdown(v, -0.7)
    assert v.contact is ContactState.LANDED and v.crash_reason is CrashReason.NONE
    assert v.ground.last_touchdown_speed_m_s == pytest.approx(0.7, abs=1e-9)
    assert acc.sum() * DT == pytest.approx(0.7, abs=0.02)  # the lost 0.7 m/s, all of it
    pulse = np.flatnonzero(acc > 2.0)
    width_s = (pulse[-1] - pulse[0] + 1) * DT
    assert 0.016 <= width_s <= 0.05  # spread over tens of ms, not one step
    assert 20.0 < acc.max() < 80.0  # felt, and well inside PX4's 16 g clip (157 m/s^2)
    assert imu.max() > 9.80665 + 20.0  # the IMU's specific force carries it
    # then at rest on its feet, within the sag of the ground plane
    assert v.ground.resting and abs(v.body.x[2]) < v.config.ground.static_sag_m
    # a firm 1.5 m/s touchdown stays inside the clip too
    acc, _ = _touchdown(make(seed=4), -1.5)
    assert acc.max() < 157.0 and acc.sum() * DT == pytest.approx(1.5, abs=0.05)


@pytest.mark.parametrize("name", ["iris", "x500", "mambo"])
def test_every_airframe_lands_settles_and_rests(name):
    v = make(flight_airframe(name))
    acc, _ = _touchdown(v, -0.5, steps=250)
    assert v.contact is ContactState.LANDED and v.crash_reason is CrashReason.NONE
    assert acc.sum() * DT == pytest.approx(0.5, abs=0.02) and acc.max() < 80.0
    assert v.ground.resting and abs(v.body.x[2]) < v.config.ground.static_sag_m
    x = list(v.body.x)
    v.step(DT, (0.0,) * 4, False)  # disarming wakes it (thrust drops), it settles again
    for _ in range(250):
        v.step(DT, (0.0,) * 4, False)
    assert v.ground.resting and abs(v.body.x[2]) < 1e-4
    assert math.hypot(v.body.x[0] - x[0], v.body.x[1] - x[1]) < 1e-4  # it did not slide


def test_landed_vehicle_neither_slides_nor_spins_under_torque_and_side_force():
    side = {"f": 0.0}
    v = FlightVehicle(FlightVehicleConfig(airframe=IRIS),
                      external_wrench=lambda t: ((side["f"], 0.0, 0.0), (0.0, 0.0, 0.0)))
    u = [0.3, 0.4, 0.5, 0.6]  # yaw torque ~0.15 N m, half the weight carried by the rotors
    for _ in range(500):
        v.step(DT, u, True)
    x = v.body.x
    yaw = 2 * math.atan2(x[9], x[6])
    assert abs(yaw) < 2e-3 and math.hypot(x[0], x[1]) < 1e-3  # elastic sub-mm deflection
    assert v.contact is ContactState.LANDED and v.ground.resting  # and it came to rest
    # a side force of half the friction limit: held; twice the limit: it slides
    w = IRIS.mass_kg * IRIS.gravity_m_s2
    side["f"] = 0.5 * 0.8 * w
    for _ in range(250):
        v.step(DT, (0.0,) * 4, False)
    assert abs(v.body.x[0]) < 3e-3
    side["f"] = 2.0 * 0.8 * w
    for _ in range(250):
        v.step(DT, (0.0,) * 4, False)
    assert v.body.x[0] > 0.5 and v.contact is ContactState.LANDED


def test_tilted_touchdown_levels_on_its_feet():
    v = make()
    roll = math.radians(20)
    v.set_pose((0.0, 0.0, 0.1), (math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0),
               vel_enu_m_s=(0.0, 0.0, -0.5))
    for _ in range(500):
        v.step(DT, (0.0,) * 4, False)
    assert v.contact is ContactState.LANDED and v.crash_reason is CrashReason.NONE
    x = v.body.x
    assert 1 - 2 * (x[7] ** 2 + x[8] ** 2) > math.cos(math.radians(0.2))  # level again
    assert v.ground.resting and abs(x[2]) < 1e-3


def test_touchdown_speed_threshold():
    for speed, crashed in ((2.5, False), (3.5, True)):
        v = make()
        v.set_pose((0.0, 0.0, 0.02), (1.0, 0.0, 0.0, 0.0), vel_enu_m_s=(0.0, 0.0, -speed))
        for _ in range(50):
            v.step(DT, (0.0,) * 4, False)
        assert (v.contact is ContactState.CRASHED) is crashed
        assert v.ground.last_touchdown_speed_m_s == pytest.approx(speed, abs=0.05)


def test_contact_step_without_contact_equals_the_free_step():
    a = RigidBody(1.5, (0.029, 0.03, 0.055), (0.1, 0.2, 0.3), (0.001, 0.002, 0.003))
    b = RigidBody(1.5, (0.029, 0.03, 0.055), (0.1, 0.2, 0.3), (0.001, 0.002, 0.003))
    for body in (a, b):
        body.set_state((1, 2, 3), (0.5, -0.3, 0.2), (0.9, 0.1, -0.2, 0.3), (0.4, -0.5, 0.6))
    for _ in range(100):
        a.step(DT / 4, (0.1, 0.2, 15.0), (0.1, -0.2, 0.05), (0.01, 0.0, -0.01), 0.01)
    for _ in range(25):
        b.step_with_wrench(DT, (0.1, 0.2, 15.0), (0.1, -0.2, 0.05), (0.01, 0.0, -0.01), 0.01,
                           lambda s: (0.0,) * 6, substeps=4)
    assert a.x == pytest.approx(b.x, abs=1e-12)


def test_compiled_contact_step_is_its_interpreted_reference_bit_for_bit():
    """The ground contact step (vehicle/ground.py ``rk4_contact_step``) against
    ``RigidBody.step_with_wrench`` with the ground's wrench and anchors: a tilted, sliding,
    spinning touchdown, then thrust that lifts a foot, step by step the same floats."""
    import copy

    v = make()
    body, ground = v.body, v.ground
    body.set_state((0.0, 0.0, 0.03), (0.4, -0.3, -0.6), (0.995, 0.06, -0.05, 0.05),
                   (0.3, -0.2, 0.5))
    ground.release()
    ref_body, ref_ground = copy.deepcopy(body), copy.deepcopy(ground)
    touched = 0
    for k in range(300):
        f_b = (0.0, 0.0, 12.0 if k < 150 else 16.0)  # below, then above the weight
        a_ext, tau, h_rot = (0.05, -0.02, 0.01), (0.002, -0.001, 0.003), 0.01
        ground.step_in_contact(body, DT, f_b, a_ext, tau, h_rot)
        ref_body.step_with_wrench(DT, f_b, a_ext, tau, h_rot, ref_ground.wrench,
                                  ref_ground.substeps(DT), ref_ground.update_anchors)
        assert body.x == ref_body.x, k
        assert body.accel_enu_m_s2 == ref_body.accel_enu_m_s2, k
        assert (ground.anchor_xy == ref_ground.anchor_xy).all(), k
        assert (ground.anchored == ref_ground.anchored).all(), k
        touched += int(ground.anchored.any())
    assert 0 < touched < 300  # it touched down, and thrust lifted it off again


# ------------------------------------------------------------------ sensors, determinism


def test_sensors_at_home():
    v = make(seed=3)
    baro, mag = [], []
    for _ in range(500):
        f = v.step(DT, (0.0,) * 4, False)
        if f.baro is not None:
            baro.append(f.baro.pressure_pa)
        if f.mag is not None:
            mag.append(f.mag.field_flu_gauss)
    assert len(baro) == 100 and len(mag) == 200  # 50 Hz and 100 Hz over 2 s
    assert np.mean(baro) == pytest.approx(isa_pressure_pa(488.0), abs=0.5)
    assert isa_pressure_pa(488.0) / 100 == pytest.approx(955.98, abs=0.05)
    assert isa_temperature_c(488.0) == pytest.approx(11.8, abs=0.05)
    m = np.mean(mag, axis=0)  # nose east: FLU x = east, y = north, z = up
    # the WMM2025 field at Zurich (see test_world_magnetic_model_field)
    assert np.linalg.norm(m) == pytest.approx(0.483, abs=0.005)
    north, east, down = m[1], m[0], -m[2]
    assert math.degrees(math.atan2(east, north)) == pytest.approx(3.42, abs=0.5)
    assert math.degrees(math.atan2(down, math.hypot(north, east))) == pytest.approx(63.5, abs=0.5)


def test_same_seed_same_run_other_seed_differs():
    def run(seed):
        v = make(seed=seed)
        u = IRIS.hover_command() + 0.05
        out = []
        for k in range(600):
            f = v.step(DT, (u, u, u + 0.01 * (k % 3), u), True)
            out.append((f.imu.accel_flu_m_s2, f.imu.gyro_flu_rad_s, tuple(v.body.x)))
        return out

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_paper_disturbance_spec_drives_the_6dof_body():
    from quadsil.vehicle.disturbances import parse_disturbance_spec

    v = FlightVehicle(FlightVehicleConfig(airframe=IRIS), parse_disturbance_spec("x=const:0.5"))
    u = hover_in_air(v)
    for _ in range(250):  # 1 s
        v.step(DT, (u,) * 4, True)
    # +0.5 m/s^2 along world x (east) against the rotor drag c = 4 |w| c_d (Gazebo model):
    c = 4 * IRIS.hover_speed_rad_s() * IRIS.motor.rotor_drag_coefficient_n_s_rad_m / IRIS.mass_kg
    assert v.body.x[3] == pytest.approx(0.5 / c * (1 - math.exp(-c * 1.0)), rel=0.01)
    assert type(v.body.x[3]) is float
    assert abs(v.body.x[4]) < 1e-9


def test_gps_delay_and_noise_levels():
    from quadsil.vehicle.sensors.gps import Gps, GpsParams

    g = Gps(GpsParams(delay_s=0.2, horizontal_noise_m=0.0, vertical_noise_m=0.0,
                      velocity_noise_m_s=0.0, vertical_velocity_noise_m_s=0.0),
            np.random.default_rng(0))
    out = [g.sample((float(k), 0.0, 0.0), (0.0, 0.0, 0.0)).pos_enu_m[0] for k in range(6)]
    assert out == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]  # two samples (0.2 s at 10 Hz) late
    g = Gps(GpsParams(), np.random.default_rng(1))
    fixes = np.array([g.sample((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)).pos_enu_m for _ in range(4000)])
    assert fixes.std(axis=0) == pytest.approx((0.05, 0.05, 0.08), rel=0.1)
    with pytest.raises(ValueError):
        Gps(GpsParams(eph_m=0.0), np.random.default_rng(0))


def _elements(b):
    """Strength (G), declination and inclination (deg) of a NED field."""
    n, e, d = b
    return math.hypot(n, e, d), math.degrees(math.atan2(e, n)), math.degrees(
        math.atan2(d, math.hypot(n, e)))


@pytest.mark.parametrize(
    ("lat", "lon", "px4_table"),
    [
        # PX4's own WMM table (geo_magnetic_tables.hpp: WMM-2020 at 2024.41, 10 deg grid),
        # looked up bilinearly as geo_mag_declination.cpp does: (G, declination, inclination)
        (47.397742, 8.545594, (0.4824, 3.41, 63.16)),  # Zurich, PX4's SITL home
        (37.4, -122.1, (0.4742, 12.77, 60.78)),  # Palo Alto
        (-33.87, 151.21, (0.5691, 13.02, -64.15)),  # Sydney
    ],
)
def test_world_magnetic_model_field(lat, lon, px4_table):
    from quadsil.vehicle.sensors.magnetometer import earth_field_ned_gauss

    f, dec, inc = _elements(earth_field_ned_gauss(lat, lon, 0.0, 2025.0))
    assert f == pytest.approx(px4_table[0], abs=0.01)
    assert dec == pytest.approx(px4_table[1], abs=1.0)
    assert inc == pytest.approx(px4_table[2], abs=1.0)


def test_world_magnetic_model_reference_value_and_vehicle_home():
    from quadsil.vehicle.flight_vehicle import Home
    from quadsil.vehicle.sensors.magnetometer import MagParams, earth_field_ned_gauss

    # WMM2025 worked example (MathWorks wrldmagm: Natick MA, 1000 m, 4 July 2028):
    # X 20139, Y -4905, Z 46532 nT, declination -13.6891, inclination 65.9899 deg.
    b = earth_field_ned_gauss(42.283, -71.35, 1000.0, 2028.0 + 185 / 366)
    assert np.array(b) * 1e5 == pytest.approx((20139, -4905, 46532), abs=1.0)
    assert _elements(b)[1:] == pytest.approx((-13.6891, 65.9899), abs=2e-3)
    # Zurich home: ~0.48 G, ~63.5 deg down, 3.4 deg east (what the vehicle uses, in ENU)
    f, dec, inc = _elements(earth_field_ned_gauss(47.397742, 8.545594, 488.0))
    assert (f, dec, inc) == pytest.approx((0.4832, 3.42, 63.50), abs=0.01)
    v = make(home=Home(37.4, -122.1, 30.0))
    e, n, u = v.mag_field_enu_gauss
    assert (n, e, -u) == pytest.approx(earth_field_ned_gauss(37.4, -122.1, 30.0), abs=1e-12)
    v = make(mag=MagParams(decimal_year=2029.5))
    assert _elements((v.mag_field_enu_gauss[1], v.mag_field_enu_gauss[0],
                      -v.mag_field_enu_gauss[2]))[1] == pytest.approx(3.98, abs=0.05)
    with pytest.raises(ValueError):
        earth_field_ned_gauss(47.4, 8.5, 0.0, 2031.0)  # outside WMM2025
    with pytest.raises(ValueError):
        earth_field_ned_gauss(95.0, 8.5)


def test_barometer_isa_round_trip():
    from quadsil.vehicle.sensors.barometer import isa_altitude_m

    for h in (0.0, 488.0, 3000.0):
        assert isa_altitude_m(isa_pressure_pa(h)) == pytest.approx(h, abs=1e-6)
    assert isa_pressure_pa(0.0) == 101325.0


def test_unrolled_rk4_equals_the_reference_step():
    a = RigidBody(1.5, (0.029, 0.03, 0.055), (0.1, 0.2, 0.3), (0.001, 0.002, 0.003))
    b = RigidBody(1.5, (0.029, 0.03, 0.055), (0.1, 0.2, 0.3), (0.001, 0.002, 0.003))
    for body in (a, b):
        body.set_state((1, 2, 3), (0.5, -0.3, 0.2), (0.9, 0.1, -0.2, 0.3), (0.4, -0.5, 0.6))
    rng = np.random.default_rng(9)
    for _ in range(1000):
        f = (*rng.uniform(-1, 1, 2), rng.uniform(10, 20))
        tau = tuple(rng.uniform(-0.1, 0.1, 3))
        a.step(DT, f, (0.1, -0.2, 0.05), tau, 0.01)
        b.step_reference(DT, f, (0.1, -0.2, 0.05), tau, 0.01)
    assert a.x == pytest.approx(b.x, abs=1e-12)
    assert a.accel_enu_m_s2 == pytest.approx(b.accel_enu_m_s2, abs=1e-9)


def test_compiled_rk4_step_equals_its_interpreted_source_bit_for_bit():
    from quadsil.vehicle.rigid_body import rk4_free_step

    b = RigidBody(1.5, (0.029, 0.03, 0.055), (0.1, 0.2, 0.3), (0.001, 0.002, 0.003))
    b.set_state((1, 2, 3), (0.5, -0.3, 0.2), (0.9, 0.1, -0.2, 0.3), (0.4, -0.5, 0.6))
    rng = np.random.default_rng(4)
    for _ in range(200):
        inputs = (*rng.uniform(-1, 1, 2), rng.uniform(10, 20), *rng.uniform(-0.3, 0.3, 3),
                  *rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.01, 0.01))
        args = (*b.x, *(float(v) for v in inputs), DT, b.consts)
        assert rk4_free_step(*args) == rk4_free_step.py_func(*args)
        b.x = list(rk4_free_step(*args)[:13])


def test_compiled_air_step_equals_the_chain_step_by_step_bit_for_bit():
    """vehicle/air_step.py against the interpreted chain (the path of a vehicle with an
    external wrench, here zero): the same states, rotor speeds and sensors through a landing,
    rest and a take-off with the paper's disturbance."""
    from quadsil.vehicle.disturbances import parse_disturbance_spec

    spec = parse_disturbance_spec("paper")
    cfg = FlightVehicleConfig(airframe=IRIS, seed=2)
    fast = FlightVehicle(cfg, disturbance=spec)
    chain = FlightVehicle(cfg, disturbance=spec,
                          external_wrench=lambda _t: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    w, u = IRIS.hover_speed_rad_s(), IRIS.hover_command()
    for v in (fast, chain):
        v.set_pose((0.0, 0.0, 0.4), (1.0, 0.0, 0.0, 0.0), rotor_speed_rad_s=[w] * 4)
    seen = set()
    for k in range(1500):
        t = k * DT
        c = u * (0.9 if t < 2.0 else 1.15)
        cmds = (c + 0.01 * math.sin(7 * t), c, c - 0.01 * math.sin(5 * t), c)
        a, b = fast.step(DT, cmds, True), chain.step(DT, cmds, True)
        assert fast.body.x == chain.body.x, k
        assert fast.body.accel_enu_m_s2 == chain.body.accel_enu_m_s2, k
        assert fast.rotors.state.tolist() == chain.rotors.state.tolist(), k
        assert a == b and fast.contact is chain.contact, k
        seen.add((fast.contact, fast.ground.resting))
    assert {(ContactState.AIRBORNE, False), (ContactState.LANDED, False),
            (ContactState.LANDED, True)} <= seen
    assert fast.contact is ContactState.AIRBORNE


def test_reset_clears_the_commands_a_non_finite_command_keeps():
    v = make()
    v.step(DT, (0.9,) * 4, True)
    v.reset()
    v.set_pose((0.0, 0.0, 10.0), (1.0, 0.0, 0.0, 0.0))
    v.step(DT, (math.nan,) * 4, True)  # keeps the last value of each channel: 0 after reset
    assert v.rotors.reference_rad_s.tolist() == [v.rotors.reference_speed(0.0, True)] * 4
