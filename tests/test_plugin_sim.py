"""Plug-in controllers offline: sim/plugin_runner.py against the compiled kernel, a sampled
controller written here, misbehaving controllers, the flight model and ``quadsil sim``."""

from __future__ import annotations

import contextlib
import io
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from quadsil.cli import main
from quadsil.control import registry
from quadsil.control.builtin import Ismc, Rfbl
from quadsil.control.laws import ControllerKind
from quadsil.control.plugin import (
    Command,
    ContinuousController,
    Controller,
    ControllerError,
    Reference,
    State,
)
from quadsil.model.paper_model import N_STATE, S_PSI, ModelReading
from quadsil.model.reference_layout import Mission
from quadsil.runtime.offline_runs import result_summary
from quadsil.sim.flight_runner import FlightRunConfig, run_flight, summary
from quadsil.sim.plugin_runner import paper_inputs, plugin_params_of, run_plugin
from quadsil.sim.runner import RunConfig, run_offline
from quadsil.vehicle.airframes.mambo import MAMBO

REL = 1e-9


@dataclass(frozen=True)
class PdParams:
    kp_s2: float = 4.0
    kd_s: float = 3.0


class ToyPd(Controller):
    """A sampled PD on position: the acceleration asked for gives the thrust and the
    attitude whose thrust direction points along it (no torques: the attitude loop flies)."""

    name = "toy-pd"
    Params = PdParams

    def reset(self, vehicle) -> None:
        super().reset(vehicle)
        self.updates = 0

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        self.updates += 1
        p, af = self.params, self.vehicle.airframe
        a = p.kp_s2 * (ref.pos_enu_m - state.pos_enu_m) + p.kd_s * (ref.vel_enu_m_s
                                                                      - state.vel_enu_m_s)
        a[2] += af.gravity_m_s2
        norm = float(np.linalg.norm(a))
        s, c = math.sin(state.euler_rad[2]), math.cos(state.euler_rad[2])
        phi = math.asin((a[0] * s - a[1] * c) / norm)
        theta = math.atan2(a[0] * c + a[1] * s, a[2])
        return Command(af.mass_kg * norm, (phi, theta, ref.yaw_rad))


def _assert_same_indices(got, want, rel=REL) -> float:
    """Every index of every axis within ``rel``; returns the largest relative difference."""
    worst = 0.0
    for axis, indices in want.axes.items():
        for key, value in indices.items():
            if value is None or (isinstance(value, float) and math.isnan(value)):
                assert got.axes[axis][key] is value or math.isnan(got.axes[axis][key])
                continue
            assert got.axes[axis][key] == pytest.approx(value, rel=rel, abs=1e-300), (axis, key)
            worst = max(worst, abs(got.axes[axis][key] - value) / max(abs(value), 1e-300))
    return worst


@pytest.mark.parametrize("mission", list(Mission))
def test_rfbl_through_the_interface_flies_the_kernels_numbers(mission):
    # 2.5 s of each mission: its first-second tilt-clip transients (where the attitude alone
    # would not give the law's Fx, Fy back) and the settling of z.
    config = RunConfig(mission=mission, duration_s=2.5)
    want = run_offline(config)
    got = run_plugin(config, registry.build(registry.resolve("quadsil.control.builtin:Rfbl")))
    assert got.status == want.status == "completed" and got.t_end_s == want.t_end_s
    _assert_same_indices(got, want)
    for key, value in want.peaks.items():
        assert got.peaks[key] == pytest.approx(value, rel=1e-9), key
    for key, value in want.effort.items():
        assert got.effort[key] == pytest.approx(value, rel=1e-6), key
    assert got.t == pytest.approx(want.t, abs=0.0)
    np.testing.assert_array_equal(got.d, want.d)  # the kernel's disturbance at each time
    np.testing.assert_allclose(got.d_hat, want.d_hat, rtol=0, atol=1e-9)
    # RFBL's switching term flips a stage or two apart at round-off level here and there
    # (libm's sin/cos in control/discrete.py, the kernel's polynomials): the time series
    # differ by up to micrometres and millinewtons for a few steps, the indices by < 1e-9.
    np.testing.assert_allclose(got.state, want.state, rtol=0, atol=1e-5)
    np.testing.assert_allclose(got.u, want.u, rtol=0, atol=1e-3)


def test_ismc_and_the_physical_reading_and_noise_match_the_kernel():
    base = RunConfig(mission=Mission.CIRCLE, duration_s=1.5, log_every=0)
    cases = [
        (replace(base, controller=ControllerKind.ISMC), Ismc()),
        (replace(base, reading=ModelReading.PHYSICAL), Rfbl()),
        # the kernel's SplitMix64 + Box-Muller stream, to the controller only
        (replace(base, noise_std=(0.01, 0.02, 0.003, 0.01), noise_seed=7), Rfbl()),
    ]
    for config, controller in cases:
        got, want = run_plugin(config, controller), run_offline(config)
        assert got.status == want.status == "completed"
        assert got.y is None
        _assert_same_indices(got, want)
    noisy = run_plugin(cases[2][0], Rfbl())
    assert noisy.axes["x"]["iae"] != run_plugin(base, Rfbl()).axes["x"]["iae"]


def test_a_sampled_numpy_controller_flies_the_circle():
    config = RunConfig(mission=Mission.CIRCLE, log_every=10)
    pd = ToyPd()
    res = run_plugin(config, pd)
    assert res.status == "completed" and res.t_end_s == 20.0
    assert pd.updates == config.n_steps + 1  # once per step, held over it
    for axis in ("x", "y", "z"):
        assert res.axes[axis]["rms"] < 0.25, axis
    late = res.t > 10.0
    err = res.state[late][:, [8, 10, 0]] - res.reference[late][:, :3]
    assert np.max(np.abs(err)) < 0.2
    assert np.isnan(res.y[:, N_STATE:]).all() and res.y.shape[1] > N_STATE
    assert res.peaks["torque_max_nm"] > 0.0  # the attitude loop made torques
    # the summary names it by spec and parameters
    named = replace(res, config=replace(config, plugin="tests:ToyPd",
                                        plugin_params=plugin_params_of(pd)))
    s = result_summary(named)
    assert s["controller"] == "tests:ToyPd" and s["controller_params"] == {"kp_s2": 4.0,
                                                                          "kd_s": 3.0}
    assert s["gains"] is None


def test_virtual_inputs_of_the_attitude_invert_attitude_setpoint():
    from quadsil.control.attitude_setpoint import desired_roll_pitch

    x12 = np.zeros(N_STATE)
    x12[S_PSI] = 0.7
    u = np.zeros(6)
    for fx, fy in ((0.3, -0.2), (-0.5, 0.6), (0.0, 0.1)):
        ang = np.zeros(2)
        desired_roll_pitch(fx, fy, x12[S_PSI], math.radians(89.0), ang)
        paper_inputs(Command(1.0, (ang[0], ang[1], 0.0), (0.0, 0.0, 0.0)), x12,
                     MAMBO.to_array(), u)
        assert u[4:] == pytest.approx((fx, fy), abs=1e-12)


class _Bad(Controller):
    name = "bad"

    def __init__(self, answer) -> None:
        super().__init__()
        self.answer = answer

    def update(self, t_s, state, ref):
        return self.answer(t_s)


def _boom(t_s):
    if t_s > 0.005:
        raise RuntimeError("boom")
    return Command(0.6, (0.0, 0.0, 0.0))


class _BadDerivative(ContinuousController):
    name = "bad-z"

    def n_states(self) -> int:
        return 2

    def derivative(self, t_s, state, ref, z):
        return Command(0.6, (0.0, 0.0, 0.0)), np.zeros(3)


@pytest.mark.parametrize(
    "controller, words",
    [
        (_Bad(_boom), ("bad", "RuntimeError", "boom", "t = 0.006")),
        (_Bad(lambda t: Command(math.nan, (0.0, 0.0, 0.0))), ("bad", "not finite", "nan")),
        (_Bad(lambda t: Command(0.6, (0.0, 0.0))), ("bad", "wrong shape")),
        (_Bad(lambda t: (0.6, 0.0)), ("bad", "tuple", "not a Command")),
        (_BadDerivative(), ("bad-z", "dz/dt of shape (3,)", "(2,)")),
    ],
)
def test_a_misbehaving_controller_stops_the_run_naming_itself_and_the_cause(controller, words):
    with pytest.raises(ControllerError) as info:
        run_plugin(RunConfig(duration_s=0.05), controller)
    for word in words:
        assert word in str(info.value)


def test_a_plugin_flies_the_flight_model():
    pd = ToyPd(PdParams(kp_s2=4.5, kd_s=3.0))
    config = FlightRunConfig(mission=Mission.STEP, duration_s=4.0, log_every=5,
                             plugin="tests:ToyPd", plugin_params=plugin_params_of(pd))
    res = run_flight(config, controller=pd)
    assert res.status == "completed", res.reason
    assert pd.updates == int(round(4.0 / (config.dt_s * config.controller_every))) + 1
    assert not pd.vehicle.flies_torques and pd.vehicle.thrust_max_n < math.inf
    late = res.t > 3.0  # it took off and holds the step's height
    assert np.max(np.abs(res.state[late, 0] - res.reference[late, 2])) < 0.05
    builtin = run_flight(replace(config, plugin=None, plugin_params=(), log_every=0))
    assert res.axes["z"]["iae"] != builtin.axes["z"]["iae"]
    info = summary(res)
    assert info["controller"] == "tests:ToyPd" and info["gains"] is None
    assert info["controller_params"] == {"kp_s2": 4.5, "kd_s": 3.0}


def test_quadsil_sim_flies_a_plugin_and_records_it(run_cli, tmp_path):
    out, result = tmp_path / "run", tmp_path / "r.json"
    proc = run_cli("sim", "circle", "--controller", "quadsil.control.builtin:Rfbl",
                   "--duration", "2", "--json", str(result), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "quadsil.control.builtin:Rfbl on circle" in proc.stdout
    info = json.loads(result.read_text())
    assert info["controller"] == "quadsil.control.builtin:Rfbl"
    assert info["controller_params"] == {"observer": "auto", "feedforward": False}
    want = run_offline(RunConfig(mission=Mission.CIRCLE, duration_s=2.0, log_every=0))
    for axis in ("x", "y", "z"):
        assert info["axes"][axis]["iae"] == pytest.approx(want.axes[axis]["iae"], rel=REL)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["ended"] == "completed"
    assert manifest["config"]["plugin"] == "quadsil.control.builtin:Rfbl"
    assert manifest["config"]["plugin_params"] == [["observer", "auto"], ["feedforward", False]]


@pytest.mark.parametrize(
    "args, words",
    [
        (("--controller", "nosuch.module:Lqr"), ("nosuch.module", "installed")),
        (("--controller", "quadsil.control.builtin:Rfbl", "--controller-param", "speed=2"),
         ("no parameter 'speed'", "observer, feedforward")),
        (("--controller", "quadsil.control.builtin:Rfbl", "--gains", "tuned"),
         ("--gains", "--controller-param")),
        (("--controller", "rfbl", "--controller-param", "observer=none"),
         ("--observer", "quadsil.control.builtin:Rfbl")),
    ],
)
def test_bad_plugin_choices_are_one_line(args, words):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = main(["sim", "circle", *args])
    lines = err.getvalue().strip().splitlines()
    assert code == 2 and len(lines) == 1, err.getvalue()
    for word in words:
        assert word in lines[0]


@pytest.mark.parametrize("mode, model, cause", [
    ("raise", "paper", "raised RuntimeError in update at t = 0.500 s: injected fault"),
    ("nan", "paper", "not finite"),
    ("shape", "physical", "wrong shape"),
    ("raise", "flight", "raised RuntimeError in update at t = 0.504 s"),
])
def test_quadsil_sim_misbehaving_plugin_one_line_and_the_run_until_then(
        tmp_path, capsys, monkeypatch, mode, model, cause):
    """One line on stderr, exit 1, and a run directory with what was flown until the fault:
    the manifest ended ``controller_error`` with the reason, indices and time series."""
    from quadsil.cli import main

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parent))  # plugin_examples
    run = tmp_path / "run"
    code = main(["sim", "circle", "--model", model, "--controller", "plugin_examples.pd:Faulty",
                 "--controller-param", f"mode={mode}", "--controller-param", "after_s=0.5",
                 "--duration", "1", "--out", str(run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, err
    assert err[0].startswith("quadsil: controller faulty ") and cause in err[0], err[0]
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == "controller_error" and cause in manifest["reason"]
    assert 0.49 <= manifest["t_end_s"] < 0.5
    data = np.genfromtxt(run / "timeseries.csv", delimiter=",", names=True)
    assert data["t_s"][-1] == pytest.approx(manifest["t_end_s"]) and len(data) > 50
    assert np.all(np.isfinite(data["t_s"]))
    assert json.loads((run / "indices.json").read_text())["status"] == "controller_error"
