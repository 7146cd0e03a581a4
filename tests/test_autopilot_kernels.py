"""The autopilot's compiled kernels give their interpreted source's doubles, bit for bit:
the estimator step, output predictor and Kalman update, attitude control and allocation
(``.py_func`` is the same function run by the interpreter), and ``py_pow`` in compiled code
is CPython's ``x ** 2`` (numba's own ``x ** 2`` is ``x * x``, which differs now and then)."""

from __future__ import annotations

import math
import random

import numba
import numpy as np

from quadsil.autopilot.flight import jit  # noqa: F401  (py_pow callable from compiled code)
from quadsil.autopilot.flight.attitude_control import rate_setpoint
from quadsil.autopilot.flight.control_allocator import RotorGeometry, allocate, mix_matrix
from quadsil.autopilot.flight.estimator_step import (
    attitude_and_predict,
    kf_update,
    output_predictor,
)
from quadsil.autopilot.flight.rate_control import rate_torque
from quadsil.model.quaternion import py_pow, qnormalize

N = 300


def _same(a, b) -> bool:
    """Equal as doubles (NaN equal to NaN), element by element."""
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def _twice(fn, arrays, *scalars):
    """(compiled result, its arrays), (interpreted result, its arrays) from equal copies."""
    out = []
    for f in (fn, fn.py_func):
        arrs = [a.copy() for a in arrays]
        out.append((f(*arrs, *scalars), arrs))
    return out


def test_estimator_kernels_match_their_source():
    rng = random.Random(1)
    for k in range(N):
        g = rng.gauss
        q = qnormalize((1.0 + g(0, 0.1), g(0, 0.2), g(0, 0.2), g(0, 0.5)))
        att = np.array([g(0, 0.05) for _ in range(9)])
        xh, xv = np.array([[g(0, 5) for _ in range(2)] for _ in range(3)]), np.ones((4, 1)) * 0.3
        scalars = (k % 3 != 0, 0.004, *q, g(0, 2), g(0, 2), -9.8 + g(0, 1), g(0, 1), g(0, 1),
                   g(0, 1), k % 2 == 0, g(0.2, 0.1), g(0, 0.1), g(0.4, 0.1), k % 5 == 0,
                   k % 7 != 0, 0.07, 0.4, 0.02, 0.3, 2.0, 0.4, 0.02)  # fmt: skip
        (r1, a1), (r2, a2) = _twice(attitude_and_predict, (att, xh, xv), *scalars)
        assert _same(r1, r2) and all(_same(u, v) for u, v in zip(a1, a2, strict=True))
        out = np.array([[g(0, 1) for _ in range(3)] for _ in range(4)])
        (r1, a1), (r2, a2) = _twice(output_predictor, (out,), k % 11 == 0, xh, xv, 0.004,
                                    g(0, 1), g(0, 1), g(0, 1), k % 2 == 0, 0.1, 0.05)
        assert _same(r1, r2) and _same(a1[0], a2[0])
        m = np.array([[g(0, 1) for _ in range(4)] for _ in range(4)])
        p = m @ m.T + np.eye(4)
        h = np.array([-1.0, 0.0, 0.0, 1.0]) if k % 2 else np.array([0.0, 1.0, 0.0, 0.0])
        (_, a1), (_, a2) = _twice(kf_update, (p, xv, h), g(0, 3), g(0, 3), 0.04)
        assert all(_same(u, v) for u, v in zip(a1, a2, strict=True))


def test_rate_control_matches_its_source():
    rng = random.Random(4)
    gains = np.array([[0.15, 0.15, 0.2], [0.2, 0.2, 0.1], [0.003, 0.003, 0.0],
                      [1.0, 1.0, 1.0], [0.0, 0.01, 0.0], [0.3, 0.3, 0.3]])  # fmt: skip
    state = np.zeros(10)
    integrated = False
    for k in range(N):
        g = rng.gauss
        # large errors too (the attenuation's pow), saturation both ways, on the ground, dt 0
        scale = 10.0 if k % 9 == 0 else 1.0
        rates = [g(0, scale) for _ in range(6)]
        sat = [rng.random() < 0.2 for _ in range(6)]
        dt = 0.0 if k % 17 == 0 else rng.uniform(0.001, 0.01)
        landed = k % 13 == 0
        (t1, (s1,)), (t2, (s2,)) = _twice(rate_torque, (state,), gains, 30.0, *rates, dt,
                                          landed, *sat)
        assert _same(t1, t2) and _same(s1, s2)
        integrated = integrated or bool(np.any(s1[:3] != state[:3]))
        state = s1
    assert integrated and state[9] == 1.0  # the integrator and the filter ran


def test_rate_control_sees_gains_changed_in_place():
    """Gains set as lists and then changed in place reach the compiled step."""
    from quadsil.autopilot.flight.rate_control import RateControl, RateGains

    rc = RateControl(RateGains(p=[0.15, 0.15, 0.2], d=[0.0, 0.0, 0.0]))
    first = rc.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.004, True)
    rc.gains.p[0] = 0.3
    rc.reset()
    assert rc.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 0.004, True)[0] == 2 * first[0]


def test_attitude_control_and_allocation_match_their_source():
    rng = random.Random(2)
    mix = np.ascontiguousarray(mix_matrix(RotorGeometry()))
    for _ in range(N):
        g = rng.gauss
        q = qnormalize(tuple(g(0, 1) for _ in range(4)))
        s = qnormalize(tuple(g(0, 1) for _ in range(4)))
        args = (*q, *s, rng.choice([0.0, g(0, 1)]), 6.5, 6.5, 2.8, 0.4, 3.84, 3.84, 3.49)
        assert _same(rate_setpoint(*args), rate_setpoint.py_func(*args))
        args = (mix, g(0, 0.5), g(0, 0.5), g(0, 0.2), rng.uniform(-0.2, 1.2))
        assert allocate(*args) == allocate.py_func(*args)


@numba.njit
def _squares(x):
    return py_pow(x[0], 2) + py_pow(x[1], 2) + py_pow(x[2], 2)


#: Values whose libm pow(x, 2) is not the rounded x * x on this project's hosts (about one
#: in a thousand uniform draws).
POW_IS_NOT_X_TIMES_X = (2.4953273289938114, 0.6987724795401506, 0.40984342968640064,
                        2.8465830805210244, -2.3262653591791356)  # fmt: skip


def test_py_pow_in_compiled_code_is_the_interpreters_square():
    rng = np.random.default_rng(3)
    xs = [*rng.uniform(-20.0, 20.0, (2000, 3)), *([v, 0.0, 0.0] for v in POW_IS_NOT_X_TIMES_X)]
    got = [_squares(np.asarray(x)) for x in xs]
    want = [float(x[0]) ** 2 + float(x[1]) ** 2 + float(x[2]) ** 2 for x in xs]
    assert got == want
    assert math.isinf(_squares(np.array([1e200, 0.0, 0.0])))
