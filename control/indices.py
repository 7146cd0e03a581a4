"""Performance indices, eq. (53), and the other figures quadsil reports per axis.

IAE = int |e| dt, ITAE = int t |e| dt, ISE = int e^2 dt, ITSE = int t e^2 dt (trapezoidal
rule on the samples), RMS = sqrt(ISE / T), the largest |e|, and the settling time: the last
time the error leaves a 2 % band of the step size (linearly interpolated between samples;
NaN if the error is outside the band at the end). The accumulator is compiled and updated
one sample at a time, so the offline runner, the batch runner and a plain signal share one
implementation.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadsil.model.paper_model import S_PSI, S_X, S_Y, S_Z
from quadsil.model.quaternion import wrap_pi
from quadsil.model.reference_layout import R_X, R_Y, R_YAW, R_Z

A_IAE, A_ITAE, A_ISE, A_ITSE, A_MAX, A_TS, A_PREV_T, A_PREV_ABS, A_OUTSIDE, A_BAND, A_N = range(
    11
)
N_ACC = 11
SETTLING_BAND = 0.02  # 2 % of the step size
INDEX_NAMES = ("iae", "itae", "ise", "itse", "ts", "rms", "max")


@numba.njit(cache=True)
def indices_start(acc: np.ndarray, band: float) -> None:
    """Reset an accumulator; ``band`` is the settling band (absolute error units)."""
    for k in range(N_ACC):
        acc[k] = 0.0
    acc[A_BAND] = band


@numba.njit(cache=True, error_model="numpy", inline="always")
def indices_step(
    iae: float, itae: float, ise: float, itse: float, max_abs: float, ts: float,
    prev_t: float, prev_abs: float, band: float, n: float, t: float, e: float,
) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """One sample (t, e) added to an accumulator held in scalars; returns (iae, itae, ise,
    itse, max, ts, prev_t, prev_abs, outside, n): the body of :func:`indices_add`, usable
    in loops over vehicles."""
    a = abs(e)
    if n > 0:
        dt = t - prev_t
        pa, pt = prev_abs, prev_t
        iae += 0.5 * dt * (pa + a)
        itae += 0.5 * dt * (pt * pa + t * a)
        ise += 0.5 * dt * (pa * pa + a * a)
        itse += 0.5 * dt * (pt * pa * pa + t * a * a)
        if pa > band >= a:  # came back into the band between the two samples
            ts = pt + dt * (pa - band) / (pa - a)
    outside = 1.0 if a > band else 0.0
    return iae, itae, ise, itse, max(max_abs, a), ts, t, a, outside, n + 1.0


@numba.njit(cache=True, error_model="numpy")
def indices_add(acc: np.ndarray, t: float, e: float) -> None:
    """Add the sample (t, e); samples must come in increasing t."""
    (acc[A_IAE], acc[A_ITAE], acc[A_ISE], acc[A_ITSE], acc[A_MAX], acc[A_TS], acc[A_PREV_T],
     acc[A_PREV_ABS], acc[A_OUTSIDE], acc[A_N]) = indices_step(
        acc[A_IAE], acc[A_ITAE], acc[A_ISE], acc[A_ITSE], acc[A_MAX], acc[A_TS],
        acc[A_PREV_T], acc[A_PREV_ABS], acc[A_BAND], acc[A_N], t, e,
    )


def indices_result(acc: np.ndarray, duration_s: float, with_settling: bool) -> dict:
    """The named indices of an accumulator (ts None when the axis has no single step)."""
    ts: float | None = None
    if with_settling:
        ts = float("nan") if acc[A_OUTSIDE] > 0.5 else float(acc[A_TS])
    return {
        "iae": float(acc[A_IAE]),
        "itae": float(acc[A_ITAE]),
        "ise": float(acc[A_ISE]),
        "itse": float(acc[A_ITSE]),
        "ts": ts,
        "rms": math.sqrt(float(acc[A_ISE]) / duration_s) if duration_s > 0 else 0.0,
        "max": float(acc[A_MAX]),
    }


def indices_of_signal(
    t: np.ndarray, e: np.ndarray, step_size: float | None = None
) -> dict:
    """Indices of a sampled error signal e(t); settling time when ``step_size`` is given."""
    acc = np.zeros(N_ACC)
    band = SETTLING_BAND * abs(step_size) if step_size is not None else math.inf
    indices_start(acc, band)
    for tk, ek in zip(np.asarray(t, float), np.asarray(e, float)):
        indices_add(acc, float(tk), float(ek))
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    return indices_result(acc, duration, step_size is not None)


def tracking_errors(x: np.ndarray, r: np.ndarray) -> tuple[float, float, float, float]:
    """State ``x`` (S_* slots) minus reference ``r`` (R_* slots) per tracked axis, in the order
    of ``TRACKED_AXES`` (x, y, z in m, yaw in rad wrapped to [-pi, pi)): what the SIL and the
    offline flight runner keep their indices on."""
    return (
        float(x[S_X] - r[R_X]),
        float(x[S_Y] - r[R_Y]),
        float(x[S_Z] - r[R_Z]),
        wrap_pi(float(x[S_PSI] - r[R_YAW])),
    )
