"""The paper's reference trajectories of section IV.B, in the world ENU frame (z up).

Each gives position, velocity, acceleration, yaw, yaw rate and yaw acceleration at t, with
analytic derivatives where the reference is smooth (steps have zero derivatives). Packed in
the R_* slots of a 12-vector for the compiled kernels.

* ``step`` (multi-step, IV.B.1): x^d = 2 | 3 | 5 and y^d = 1 | 2 | 4 switching just after
  t = 5 s and 10 s (``0 < t <= 5`` holds the first value up to and including 5 s);
  z^d = 2, psi^d = pi/6. 20 s.
* ``circle`` (IV.B.2): x^d = cos(0.5t), y^d = sin(0.5t), z^d = 1, psi^d = 0. 20 s. The paper
  prints y^d = cos(0.5t) (a straight line); its tables are for sin (docs/paper-reading.md). The
  printed form is kept as the option ``printed_circle``.
* ``eight`` (IV.B.3): x^d = cos(0.5t), y^d = cos(0.5t) sin(0.5t), z^d = 1.5, psi^d = 0. 20 s.
* ``square`` (IV.B.4): x^d = 0 | 2 | 0 | 2 switching after 2.5, 10, 15 s; y^d = 0 | 2 | 0
  switching after 5 and 12.5 s; z^d = 1.5, psi^d = 0. 20 s.
* ``spiral`` (IV.B.5): x^d = cos(0.5t), y^d = sin(0.5t), z^d = t, psi^d = 0. 60 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.model.reference_layout import (
    DURATION_S,
    N_REF,
    R_AX,
    R_AY,
    R_AZ,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_Y,
    R_YAW,
    R_YAWD,
    R_YAWDD,
    R_Z,
    Mission,
)


@numba.njit(cache=True)
def _piecewise(t: float, times: tuple, values: tuple) -> float:
    """values[k] for times[k-1] < t <= times[k] (times ascending, last segment open)."""
    for k in range(len(times)):
        if t <= times[k]:
            return values[k]
    return values[len(values) - 1]


@numba.njit(cache=True)
def reference_at(mission: int, t: float, printed_circle: bool, out: np.ndarray) -> None:
    """The reference of ``mission`` at time t, written into ``out`` (R_* slots)."""
    for k in range(N_REF):
        out[k] = 0.0
    w = 0.5
    c, s = math.cos(w * t), math.sin(w * t)
    if mission == 0:  # STEP
        out[R_X] = _piecewise(t, (5.0, 10.0), (2.0, 3.0, 5.0))
        out[R_Y] = _piecewise(t, (5.0, 10.0), (1.0, 2.0, 4.0))
        out[R_Z] = 2.0
        out[R_YAW] = math.pi / 6.0
    elif mission == 3:  # SQUARE
        out[R_X] = _piecewise(t, (2.5, 10.0, 15.0), (0.0, 2.0, 0.0, 2.0))
        out[R_Y] = _piecewise(t, (5.0, 12.5), (0.0, 2.0, 0.0))
        out[R_Z] = 1.5
    else:
        out[R_X], out[R_VX], out[R_AX] = c, -w * s, -w * w * c
        if mission == 2:  # EIGHT: y = cos(wt) sin(wt) = sin(2wt)/2
            out[R_Y] = 0.5 * math.sin(2 * w * t)
            out[R_VY] = w * math.cos(2 * w * t)
            out[R_AY] = -2 * w * w * math.sin(2 * w * t)
            out[R_Z] = 1.5
        elif mission == 1 and printed_circle:  # CIRCLE as printed: y = cos(wt)
            out[R_Y], out[R_VY], out[R_AY] = c, -w * s, -w * w * c
            out[R_Z] = 1.0
        else:  # CIRCLE (y = sin) and SPIRAL
            out[R_Y], out[R_VY], out[R_AY] = s, w * c, -w * w * s
            if mission == 4:  # SPIRAL: z = t
                out[R_Z], out[R_VZ] = t, 1.0
            else:
                out[R_Z] = 1.0


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one instant, world ENU, SI units."""

    t: float
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    acc_enu_m_s2: np.ndarray
    yaw_rad: float
    yaw_rate_rad_s: float
    yaw_acc_rad_s2: float


@dataclass(frozen=True)
class Reference:
    """A paper mission as a function of time (the Python face of :func:`reference_at`)."""

    mission: Mission
    printed_circle: bool = False

    @property
    def duration_s(self) -> float:
        return DURATION_S[self.mission]

    @property
    def name(self) -> str:
        return self.mission.name.lower()

    def vector(self, t: float) -> np.ndarray:
        out = np.zeros(N_REF)
        reference_at(int(self.mission), float(t), self.printed_circle, out)
        return out

    def at(self, t: float) -> ReferenceSample:
        r = self.vector(t)
        return ReferenceSample(
            t=float(t),
            pos_enu_m=r[R_X : R_Z + 1].copy(),
            vel_enu_m_s=r[R_VX : R_VZ + 1].copy(),
            acc_enu_m_s2=r[R_AX : R_AZ + 1].copy(),
            yaw_rad=float(r[R_YAW]),
            yaw_rate_rad_s=float(r[R_YAWD]),
            yaw_acc_rad_s2=float(r[R_YAWDD]),
        )
