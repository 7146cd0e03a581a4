"""The discrete (per-sample) use of the controller kernels against the offline continuous run.

The same plant (the paper model, RK4 at 1 kHz, inputs held over each step) flown by
control/discrete.py must give the offline runner's indices closely: the only difference is
forward Euler on the controller and observer states instead of RK4 with the plant.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadsil.control.cascade import wrap_pi
from quadsil.control.discrete import FLIGHT_ESTIMATED_AXES, MAX_STEP_S, DiscreteController
from quadsil.control.indices import indices_of_signal
from quadsil.control.laws import ControllerKind, ObserverKind, observer_slots
from quadsil.control.nhdo import NhdoGains
from quadsil.control.options import ControlOptions
from quadsil.control.rfbl import RfblGains
from quadsil.missions.references import Reference
from quadsil.model.paper_model import (
    S_PSI,
    S_X,
    S_Y,
    S_Z,
    S_ZD,
    ModelReading,
    paper_derivatives,
)
from quadsil.model.reference_layout import (
    R_X,
    R_Y,
    R_YAW,
    R_Z,
    Mission,
)
from quadsil.sim.runner import (
    RunConfig,
    run_offline,
)
from quadsil.vehicle.airframes.mambo import MAMBO
from quadsil.vehicle.disturbances import parse_disturbance_spec


def _controller(reading: ModelReading = ModelReading.PAPER, estimated_axes=None,
                observer: ObserverKind = ObserverKind.NHDO) -> DiscreteController:
    from quadsil.control.ftdo import FtdoGains

    gains = (NhdoGains() if observer == ObserverKind.NHDO else FtdoGains()).to_array()
    return DiscreteController(
        ControllerKind.RFBL, RfblGains(), ControlOptions(), observer, gains,
        MAMBO.to_array(), reading, estimated_axes,
    )  # fmt: skip


def _fly_discrete(mission: Mission, duration_s: float, dt: float = 1e-3) -> dict:
    p = MAMBO.to_array()
    spec = parse_disturbance_spec("paper")
    ref = Reference(mission)
    ctl = _controller()
    acc = np.zeros(6)

    def f(t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = np.zeros(12)
        paper_derivatives(x, u, spec.at(t), p, int(ModelReading.PAPER), acc, out)
        return out

    x = np.zeros(12)
    n = int(round(duration_s / dt))
    ts, errs = np.zeros(n + 1), np.zeros((n + 1, 4))
    for k in range(n + 1):
        t = k * dt
        r = ref.vector(t)
        u = ctl.update(t, x, r).u
        ts[k] = t
        errs[k] = (x[S_X] - r[R_X], x[S_Y] - r[R_Y], x[S_Z] - r[R_Z], wrap_pi(x[S_PSI] - r[R_YAW]))
        k1 = f(t, x, u)
        k2 = f(t + dt / 2, x + dt / 2 * k1, u)
        k3 = f(t + dt / 2, x + dt / 2 * k2, u)
        k4 = f(t + dt, x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return {name: indices_of_signal(ts, errs[:, a])["iae"]
            for a, name in enumerate(("x", "y", "z", "yaw"))}


def test_discrete_matches_offline_circle():
    duration = 10.0
    offline = run_offline(RunConfig(mission=Mission.CIRCLE, duration_s=duration, log_every=0))
    discrete = _fly_discrete(Mission.CIRCLE, duration)
    for axis in ("x", "y", "z"):
        assert discrete[axis] == pytest.approx(offline.axes[axis]["iae"], rel=0.01), axis
    # the yaw reference is held exactly; both errors are micro-radian seconds
    assert discrete["yaw"] < 1e-4 and offline.axes["yaw"]["iae"] < 1e-4


def test_same_samples_same_outputs_and_reset():
    ref = Reference(Mission.STEP)
    rng = np.random.default_rng(3)
    states = rng.normal(scale=0.3, size=(50, 12))
    times = np.arange(50) * 0.004

    def run(ctl: DiscreteController) -> np.ndarray:
        return np.array([[o.thrust_n, o.phi_des_rad, o.theta_des_rad, *o.d_hat]
                         for o in (ctl.update(t, x, ref.vector(t))
                                   for t, x in zip(times, states))])

    ctl = _controller(ModelReading.PHYSICAL)
    first = run(ctl)
    ctl.reset()
    second = run(ctl)
    np.testing.assert_array_equal(first, second)
    assert np.all(np.isfinite(first))
    # after reset the observer state is zero, so d_hat_z = L1 v_z (eq. 25, L1 = 2 lambda)
    l1 = NhdoGains().to_array()[1]
    assert first[0, 3] == pytest.approx(l1 * states[0, S_ZD])


def test_repeated_sample_does_not_integrate_and_gaps_are_bounded():
    ref = Reference(Mission.CIRCLE)
    x = np.zeros(12)
    x[S_Z] = -0.5
    ctl = _controller()
    ctl.update(0.0, x, ref.vector(0.0))
    cs_after_first = ctl.cs.copy()
    ctl.update(0.0, x, ref.vector(0.0))  # the same sample again: nothing integrated
    np.testing.assert_array_equal(ctl.cs, cs_after_first)
    ctl.update(100.0, x, ref.vector(100.0))  # a 100 s gap integrates as MAX_STEP_S at most
    assert np.max(np.abs(ctl.cs)) <= MAX_STEP_S + 1e-12


@pytest.mark.parametrize("observer", [ObserverKind.NHDO, ObserverKind.FTDO])
def test_flight_axes_only_leave_the_setpoint_unchanged(observer):
    """The flight controller estimates z, x, y only (control/discrete.py module doc): the
    thrust, the attitude setpoint and those three d_hat are bit for bit the same as with all
    six observers, the attitude axes' d_hat are 0 and their observer states stay 0."""
    ref = Reference(Mission.CIRCLE)
    rng = np.random.default_rng(5)
    states = rng.normal(scale=0.3, size=(200, 12))
    full = _controller(ModelReading.PHYSICAL, None, observer)
    flight = _controller(ModelReading.PHYSICAL, FLIGHT_ESTIMATED_AXES, observer)
    for k, x in enumerate(states):
        t = k * 0.004
        a, b = full.update(t, x, ref.vector(t)), flight.update(t, x, ref.vector(t))
        assert (a.thrust_n, a.phi_des_rad, a.theta_des_rad) == (
            b.thrust_n, b.phi_des_rad, b.theta_des_rad)
        np.testing.assert_array_equal(a.d_hat[list(FLIGHT_ESTIMATED_AXES)],
                                      b.d_hat[list(FLIGHT_ESTIMATED_AXES)])
    frozen = [ax for ax in range(6) if ax not in FLIGHT_ESTIMATED_AXES]
    assert np.all(b.d_hat[frozen] == 0.0)
    assert np.any(a.d_hat[frozen] != 0.0)  # the full controller does estimate them
    for ax in frozen:
        assert np.all(flight.ob[observer_slots(observer, ax)] == 0.0)
