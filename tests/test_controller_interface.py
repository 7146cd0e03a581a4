"""The controller interface (control/plugin.py), the built-ins through it (control/builtin.py),
naming and parameters (control/registry.py), and ``quadsil controllers``.

* The built-in RFBL+NHDO sampled through the interface gives, sample for sample, the numbers
  of control/discrete.py (bit for bit), with all six axes observed or only z, x, y, by its
  one compiled call and through ContinuousController's update alike.
* Lookup: built-in names, ``module:Class``, the example package's entry point; one message
  naming the choices for an unknown name; parameters from TOML then ``name=value``, typed.
* A command that is not a finite Command of the right shape is refused with the cause.
"""

from __future__ import annotations

import importlib.metadata
import math
import subprocess
import sys

import numpy as np
import pytest

from quadsil.control import registry
from quadsil.control.builtin import PaperLawParams, Rfbl
from quadsil.control.discrete import FLIGHT_ESTIMATED_AXES, DiscreteController
from quadsil.control.laws import ControllerKind, ObserverKind
from quadsil.control.nhdo import NhdoGains
from quadsil.control.options import ControlOptions
from quadsil.control.plugin import (
    Command,
    ControllerError,
    Reference,
    State,
    VehicleModel,
    check_command,
)
from quadsil.control.rfbl import RfblGains
from quadsil.missions.references import Reference as MissionReference
from quadsil.model.paper_model import N_STATE, S_PHI, S_PSI, S_THETA, S_X, S_Z, ModelReading
from quadsil.model.quaternion import body_rates_zyx, euler_rates_zyx
from quadsil.model.reference_layout import Mission
from quadsil.vehicle.airframes.mambo import MAMBO

EXAMPLE = "quadsil-example-lqr"


def _example_installed() -> bool:
    try:
        importlib.metadata.distribution(EXAMPLE)
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


needs_example = pytest.mark.skipif(
    not _example_installed(),
    reason=f"{EXAMPLE} is not installed: pip install ./examples/lqr-controller",
)


def _states(n: int) -> np.ndarray:
    rng = np.random.default_rng(3)
    return rng.normal(0.0, 0.3, size=(n, N_STATE))


class _ThroughDerivative(Rfbl):
    """RFBL with a derivative of its own (the parent's): sampled by ContinuousController's
    update, not PaperController's one compiled call."""

    def derivative(self, t_s, state, ref, z):
        return super().derivative(t_s, state, ref, z)


@pytest.mark.parametrize("cls", [Rfbl, _ThroughDerivative])
@pytest.mark.parametrize("axes", [None, FLIGHT_ESTIMATED_AXES])
def test_builtin_through_the_interface_is_the_discrete_controller(axes, cls):
    reading = ModelReading.PHYSICAL
    direct = DiscreteController(ControllerKind.RFBL, RfblGains(), ControlOptions(),
                                ObserverKind.NHDO, NhdoGains().to_array(), MAMBO.to_array(),
                                reading, axes)  # fmt: skip
    plug = cls(PaperLawParams(observer="nhdo"))
    plug.reset(VehicleModel(MAMBO, reading=reading, flies_torques=axes is None))
    mission = MissionReference(Mission.CIRCLE)
    t = 0.0
    for k, x in enumerate(_states(300)):
        # uneven sampling, a repeated sample time and a gap longer than MAX_STEP_S
        t += 0.0 if k == 40 else 0.25 if k == 90 else 0.008 if k % 7 else 0.004
        r = mission.vector(t)
        out = direct.update(t, x, r)
        cmd = plug.update(t, State.from_x12(x), Reference.from_r12(r))
        assert cmd.thrust_n == out.thrust_n
        assert cmd.attitude_rad == (out.phi_des_rad, out.theta_des_rad, out.psi_des_rad)
        assert cmd.torque_nm == tuple(out.u[1:4])
        assert np.array_equal(plug.disturbance_estimate(), out.d_hat)
    assert np.array_equal(plug.z, np.concatenate((direct.cs, direct.ob)))


def test_state_and_reference_fields():
    x = _states(1)[0]
    s = State.from_x12(x)
    assert s.pos_enu_m[0] == x[S_X] and s.pos_enu_m[2] == x[S_Z]
    assert tuple(s.euler_rad) == (x[S_PHI], x[S_THETA], x[S_PSI])
    back = euler_rates_zyx(x[S_PHI], x[S_THETA], tuple(s.omega_flu_rad_s))
    assert np.allclose(back, s.euler_rate_rad_s, rtol=0, atol=1e-12)
    assert np.allclose(body_rates_zyx(0.0, 0.0, (0.1, 0.2, 0.3)), (0.1, 0.2, 0.3))
    r = MissionReference(Mission.SPIRAL).vector(3.0)
    ref = Reference.from_r12(r)
    assert ref.pos_enu_m.shape == ref.vel_enu_m_s.shape == ref.acc_enu_m_s2.shape == (3,)


@pytest.mark.parametrize("bad, cause", [
    ("thrust", "not a Command"),
    (Command(math.nan, (0.0, 0.0, 0.0)), "not finite"),
    (Command(1.0, (0.0, 0.0)), "wrong shape"),
    (Command(1.0, (0.0, 0.0, 0.0), (1.0, math.inf, 0.0)), "not finite"),
    (Command("x", (0.0, 0.0, 0.0)), "not numbers"),
])
def test_a_bad_command_names_the_controller_and_the_cause(bad, cause):
    with pytest.raises(ControllerError, match=cause) as info:
        check_command("mine", bad)
    assert "controller mine" in str(info.value)
    assert check_command("mine", Command(1.0, (0.0, 0.1, 0.2))).thrust_n == 1.0


def test_lookup_by_name_and_by_module_class():
    assert registry.resolve("RFBL").kind == ControllerKind.RFBL
    choice = registry.resolve("quadsil.control.builtin:Ismc")
    assert choice.kind is None and choice.cls.kind == ControllerKind.ISMC
    with pytest.raises(registry.ControllerLookupError, match="built in: rfbl, pdfl"):
        registry.resolve("nope")
    with pytest.raises(registry.ControllerLookupError, match="cannot import"):
        registry.resolve("no_such_package_here:Thing")
    with pytest.raises(registry.ControllerLookupError, match="not a subclass"):
        registry.resolve("quadsil.control.plugin:Command")


def test_parameters_from_toml_then_the_command_line(tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text('observer = "none"\nfeedforward = true\n')
    choice = registry.resolve("rfbl")
    ctl = registry.build(choice, registry.parse_params(["feedforward=false"]), toml)
    assert ctl.params == PaperLawParams(observer="none", feedforward=False)
    assert ctl.observer == ObserverKind.NONE
    with pytest.raises(registry.ControllerLookupError, match="no parameter 'gain'.*observer"):
        registry.build(choice, {"gain": "1"})
    with pytest.raises(registry.ControllerLookupError, match="not a boolean"):
        registry.build(choice, {"feedforward": "maybe"})
    with pytest.raises(registry.ControllerLookupError, match="observer must be one of"):
        registry.build(choice, {"observer": "kalman"})
    with pytest.raises(registry.ControllerLookupError, match="write name=value"):
        registry.parse_params(["feedforward"])


@needs_example
def test_the_example_package_is_listed_with_its_parameters(tmp_path):
    choice = registry.resolve("lqr")
    assert choice.origin == f"entry point of {EXAMPLE}"
    ctl = registry.build(choice, {"q_pos_xy": "9"})
    assert ctl.params.q_pos_xy == 9.0
    out = subprocess.run([sys.executable, "-m", "quadsil", "controllers"], capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    row = next(i for i, line in enumerate(lines) if line.startswith("lqr "))
    assert "quadsil_example_lqr:Lqr" in lines[row]
    assert any("q_pos_xy (float, default 4.0)" in line for line in lines[row:])
    for name in ("rfbl", "pdfl", "ismc", "tsc", "ftstc"):
        assert any(line.startswith(f"{name} ") for line in lines), name
