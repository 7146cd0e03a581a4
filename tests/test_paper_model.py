"""The paper's model, mixer, disturbances and references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsil.missions.references import Reference
from quadsil.model.mixer import mixer_matrix, rotor_speeds
from quadsil.model.paper_model import (
    N_AXES,
    S_PHID,
    S_PSID,
    S_THETAD,
    S_XD,
    S_YD,
    S_Z,
    S_ZD,
    U_FX,
    U_FZ,
    U_TPHI,
    U_TPSI,
    U_TTHETA,
    ModelReading,
    paper_derivatives,
)
from quadsil.model.reference_layout import (
    DURATION_S,
    Mission,
    mission_from_name,
)
from quadsil.vehicle.airframes.mambo import MAMBO
from quadsil.vehicle.disturbances import DisturbanceSpecError, parse_disturbance_spec

P = MAMBO.to_array()


def derivative(x, u, d=None, reading=ModelReading.PHYSICAL):
    out = np.zeros(12)
    paper_derivatives(np.asarray(x, float), np.asarray(u, float),
                      np.zeros(N_AXES) if d is None else np.asarray(d, float), P, int(reading),
                      np.zeros(N_AXES), out)
    return out


@pytest.mark.parametrize("reading", list(ModelReading))
def test_hover_is_an_equilibrium(reading):
    x = np.zeros(12)
    x[S_Z] = 1.0
    u = np.zeros(6)
    u[U_FZ] = MAMBO.mass_kg * MAMBO.gravity_m_s2
    assert np.allclose(derivative(x, u, reading=reading), 0.0, atol=1e-12)


def test_free_fall_accelerates_at_g_minus_drag():
    x = np.zeros(12)
    x[S_ZD] = -2.0
    xdot = derivative(x, np.zeros(6))
    assert xdot[S_Z] == -2.0
    assert xdot[S_ZD] == pytest.approx(-MAMBO.gravity_m_s2 + MAMBO.xi_z_n_s_m * 2.0 / MAMBO.mass_kg)


@pytest.mark.parametrize(
    "slot_u, slot_acc, inertia",
    [(U_TPHI, S_PHID, MAMBO.ixx_kg_m2), (U_TTHETA, S_THETAD, MAMBO.iyy_kg_m2),
     (U_TPSI, S_PSID, MAMBO.izz_kg_m2)],
)
def test_torque_gives_angular_acceleration_of_the_same_sign(slot_u, slot_acc, inertia):
    u = np.zeros(6)
    u[U_FZ] = MAMBO.hover_thrust_n
    u[slot_u] = 1e-4
    xdot = derivative(np.zeros(12), u)
    assert xdot[slot_acc] == pytest.approx(1e-4 / inertia)


def test_physical_x_follows_pitch_and_paper_x_follows_the_virtual_input():
    x = np.zeros(12)
    x[4] = 0.1  # theta: pitch nose down in z-up ZYX -> thrust tilts towards +x
    u = np.zeros(6)
    u[U_FZ] = MAMBO.hover_thrust_n
    phys = derivative(x, u, reading=ModelReading.PHYSICAL)
    assert phys[S_XD] == pytest.approx(math.sin(0.1) * u[U_FZ] / MAMBO.mass_kg)
    u[U_FX] = 0.2
    paper = derivative(np.zeros(12), u, reading=ModelReading.PAPER)
    assert paper[S_XD] == pytest.approx(u[U_FZ] * 0.2 / MAMBO.mass_kg)
    assert paper[S_YD] == 0.0


def test_mixer_inverse_round_trip():
    rng = np.random.default_rng(4)
    m = mixer_matrix(P)
    for _ in range(50):
        omega = rng.uniform(1.0, 10.0, 4)
        u4 = m @ omega**2
        assert np.allclose(rotor_speeds(u4, P), omega, rtol=1e-12)
    with pytest.raises(ValueError, match="negative"):
        rotor_speeds(np.array([0.0, 1.0, 0.0, 0.0]), P)


def test_mixer_signs_are_an_x_configuration():
    m = mixer_matrix(P)
    # rotor 3 (front-left) and 4 (rear-left) roll right-side up -> positive roll torque
    assert m[1, 2] > 0 and m[1, 3] > 0 and m[1, 0] < 0 and m[1, 1] < 0
    # diagonal rotors share a spin direction
    assert np.sign(m[3, 0]) == np.sign(m[3, 2]) != np.sign(m[3, 1]) == np.sign(m[3, 3])


def test_disturbance_specs():
    paper = parse_disturbance_spec("paper")
    assert np.allclose(paper.at(0.3), 0.1 * math.sin(0.6))
    spec = parse_disturbance_spec("x=harmonic:0.3:5:0.5, z=step:-0.5@8; yaw=const:0.01")
    d = spec.at(9.0)
    assert d[4] == pytest.approx(0.3 * math.sin(45.5))
    assert d[0] == -0.5 and spec.at(8.0)[0] == 0.0
    assert d[3] == 0.01
    assert np.allclose(parse_disturbance_spec("none").at(3.0), 0.0)
    for bad, word in (("q=const:1", "axis"), ("x=wave:1", "kind"), ("x=const:abc", "number"),
                      ("x=step:1", "VALUE@T"), ("x=harmonic:1", "number of values"),
                      ("x", "AXIS="), ("x=const:nan", "non-finite")):
        with pytest.raises(DisturbanceSpecError, match=word):
            parse_disturbance_spec(bad)


@pytest.mark.parametrize("mission", list(Mission))
def test_reference_derivatives_match_finite_differences(mission):
    ref = Reference(mission)
    h = 1e-5
    for t in np.linspace(0.3, DURATION_S[mission] - 0.3, 23):
        if mission in (Mission.STEP, Mission.SQUARE):
            continue  # piecewise constant: derivatives are zero by construction
        a, b, c = ref.vector(t - h), ref.vector(t), ref.vector(t + h)
        assert np.allclose((c[0:3] - a[0:3]) / (2 * h), b[3:6], atol=1e-6)
        assert np.allclose((c[3:6] - a[3:6]) / (2 * h), b[6:9], atol=1e-5)


def test_steps_switch_just_after_the_listed_times():
    ref = Reference(Mission.STEP)
    assert ref.at(5.0).pos_enu_m[0] == 2.0 and ref.at(5.001).pos_enu_m[0] == 3.0
    assert ref.at(10.0).pos_enu_m[1] == 2.0 and ref.at(10.001).pos_enu_m[1] == 4.0
    assert ref.at(0.0).yaw_rad == pytest.approx(math.pi / 6)
    sq = Reference(Mission.SQUARE)
    assert sq.at(2.5).pos_enu_m[0] == 0.0 and sq.at(2.6).pos_enu_m[0] == 2.0
    assert sq.at(12.6).pos_enu_m[1] == 0.0 and sq.at(12.4).pos_enu_m[1] == 2.0


def test_circle_as_tabulated_and_as_printed():
    t = 1.3
    assert Reference(Mission.CIRCLE).at(t).pos_enu_m[1] == pytest.approx(math.sin(0.5 * t))
    assert Reference(Mission.CIRCLE, printed_circle=True).at(t).pos_enu_m[1] == pytest.approx(
        math.cos(0.5 * t)
    )
    assert Reference(Mission.SPIRAL).at(t).pos_enu_m[2] == pytest.approx(t)
    assert Reference(Mission.SPIRAL).duration_s == 60.0


def test_unknown_mission_is_named():
    with pytest.raises(ValueError, match="'loop'"):
        mission_from_name("loop")
