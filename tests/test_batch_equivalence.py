"""Row i of a batch equals the single-vehicle run with the same parameters
and seed (indices to 1e-9), for every controller; and the vectorisable math the batched
loop uses (control/vector_math.py) against libm."""

from __future__ import annotations

import math
from dataclasses import replace

import numba
import numpy as np
import pytest

from quadsil.control.laws import ControllerKind, ObserverKind
from quadsil.control.options import ControlOptions
from quadsil.control.tuned import tuned_config
from quadsil.control.vector_math import sincos, vasin, vwrap_pi
from quadsil.model.paper_model import ModelReading
from quadsil.model.reference_layout import Mission
from quadsil.sim.offline_kernel import BLOCK
from quadsil.sim.runner import (
    RunConfig,
    run_batch,
    run_offline,
)
from quadsil.vehicle.airframes.mambo import MAMBO

DURATION_S = 1.5
N_ROWS = BLOCK + 5  # two blocks: rows in vector lanes, in a loop's remainder, in both blocks


def _rows(controller: ControllerKind, observer: ObserverKind) -> list[RunConfig]:
    """Rows that differ in everything a row may differ in (gains, options, plant, x0,
    disturbance, noise); one diverges."""
    base = RunConfig(mission=Mission.CIRCLE, controller=controller, observer=observer,
                     duration_s=DURATION_S, log_every=0)
    rows = []
    for k in range(N_ROWS):
        x0 = [0.0] * 12
        x0[8], x0[10], x0[6] = 0.1 * math.sin(k), 0.05 * k % 0.3, 0.02 * (k % 5)
        plant = replace(MAMBO, mass_kg=MAMBO.mass_kg * (1.0 + 0.01 * (k % 7 - 3)))
        rows.append(replace(
            base, x0=tuple(x0), plant=plant if k % 3 else None,
            disturbance=f"all=harmonic:{0.05 + 0.01 * k!r}:{1.5 + 0.1 * (k % 4)!r}:{0.3 * k!r}",
            noise_std=(0.01, 0.0, 0.001, 0.0) if k % 4 == 1 else (0.0,) * 4,
            noise_seed=1000 + k,
            options=ControlOptions(thrust_max_n=1.5 if k % 5 == 2 else math.inf),
        ))
    rows[7] = replace(rows[7], disturbance="z=const:1e9")  # diverges at once
    return rows


def _assert_same(single, row, label):
    assert row.status == single.status, label
    assert row.t_end_s == single.t_end_s, label
    for axis, indices in single.axes.items():
        for name, value in indices.items():
            other = row.axes[axis][name]
            if value is None or other is None or math.isnan(value):
                assert (value is None and other is None) or math.isnan(other), (label, axis, name)
            else:
                assert abs(other - value) <= 1e-9 * max(1.0, abs(value)), (label, axis, name)
    assert row.peaks == pytest.approx(single.peaks, rel=1e-9, abs=1e-12), label
    assert row.effort == pytest.approx(single.effort, rel=1e-9, abs=1e-12), label


@pytest.mark.parametrize("controller", list(ControllerKind), ids=lambda c: c.name.lower())
def test_batch_rows_equal_single_runs(controller):
    observer = ObserverKind.FTDO if controller == ControllerKind.FTSTC else ObserverKind.NHDO
    configs = _rows(controller, observer)
    order = np.random.default_rng(3).permutation(len(configs))  # rows land in other lanes
    batch = run_batch([configs[k] for k in order])
    results = dict(zip(order.tolist(), batch))
    assert results[7].status == "diverged"
    assert sum(r.status == "completed" for r in batch) == len(configs) - 1
    for k, config in enumerate(configs):
        _assert_same(run_offline(config), results[k], (controller.name, k))


def test_batch_rows_equal_single_runs_tuned_and_logged():
    """The braking term (tuned gains) in some rows of a block only, the physical reading
    with feed-forward, no observer in none; logged time series equal too."""
    gains, options, nhdo = tuned_config(Mission.STEP, MAMBO)
    base = RunConfig(mission=Mission.STEP, reading=ModelReading.PHYSICAL, duration_s=1.0,
                     log_every=10, options=options, nhdo=nhdo)
    configs = [replace(base, gains=gains if k % 2 else None,
                       disturbance=f"x=harmonic:{0.1 * k!r}:2", x0=(0.01 * k,) + (0.0,) * 11)
               for k in range(5)]
    for config, row in zip(configs, run_batch(configs)):
        single = run_offline(config)
        _assert_same(single, row, config.gains)
        for name in ("t", "y", "reference", "u", "d", "d_hat"):
            assert np.array_equal(getattr(single, name), getattr(row, name)), name


def test_noise_reproduces_from_its_seed_and_differs_between_seeds():
    base = RunConfig(mission=Mission.CIRCLE, duration_s=DURATION_S, log_every=0,
                     noise_std=(0.02, 0.05, 0.002, 0.01), noise_seed=42)
    quiet = run_offline(replace(base, noise_std=(0.0,) * 4))
    a, b = run_offline(base), run_offline(base)
    other = run_offline(replace(base, noise_seed=43))
    assert a.axes == b.axes
    assert a.axes["x"]["iae"] != other.axes["x"]["iae"]
    assert a.axes["x"]["iae"] != quiet.axes["x"]["iae"]
    assert a.status == other.status == "completed"
    with pytest.raises(ValueError, match="noise_std"):
        run_offline(replace(base, noise_std=(-0.1, 0.0, 0.0, 0.0)))


@numba.njit(error_model="numpy")
def _math_loop(x, out):
    for i in range(x.shape[0]):
        s, c = sincos(x[i])
        out[0, i] = s
        out[1, i] = c
        out[2, i] = vasin(math.sin(x[i]))
        out[3, i] = vwrap_pi(x[i])


def test_vector_math_matches_libm_and_lanes_match_scalars():
    x = np.concatenate([np.random.default_rng(1).uniform(-300.0, 300.0, 4001),
                        [0.0, -0.0, math.pi / 4, math.pi / 2, 1e5, -1e5]])
    out = np.empty((4, x.size))
    _math_loop(x, out)
    ulp = np.spacing(1.0)
    assert np.all(np.abs(out[0] - np.sin(x)) <= 4 * ulp)
    assert np.all(np.abs(out[1] - np.cos(x)) <= 4 * ulp)
    assert np.all(np.abs(out[2] - np.arcsin(np.sin(x))) <= 4 * ulp)
    wrapped = out[3]
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))
    assert np.allclose(np.sin(wrapped), np.sin(x), atol=1e-9)
    for k in range(0, x.size, 97):  # one element alone (the scalar loop) = its vector lane
        one = np.empty((4, 1))
        _math_loop(x[k : k + 1].copy(), one)
        assert np.array_equal(one[:, 0], out[:, k])
