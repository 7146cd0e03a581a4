"""Terminal Synergetic Control per axis, section III.D, eqs. (39)-(47), errata applied.

For every axis (z, phi, theta, psi, x, y) with e1 = q - q^d, e2 = qdot - qdot^d and the
integral states I1 = int e1 dt, I2 = int e2 dt (I^(p/q) = sign(I) |I|^(p/q), p, q odd), the
macro-variable of eq. (39) and T zetadot + zeta = 0 (eq. 42) give eqs. (44)-(47):

    zeta = e1 + w1 I1^(p1/q1) + e2 + w2 I2^(p2/q2)
    v = qddot^d - zeta / T - e2 - w1 (p1/q1) e1 |I1|^(p1/q1 - 1)
                            - w2 (p2/q2) e2 |I2|^(p2/q2 - 1),

which cascade.py feedback-linearises, subtracting the disturbance estimate once.
Corrections (docs/paper-reading.md): e2 where eqs. (41), (44), (46), (47) write a state,
eq. (44) an acceleration law, eq. (47)'s drag cancelled by the cascade, Table 20's "2_{2z}"
read as w_2z = 5. With 1 < p/q < 2 the law is finite at I = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.control.axis_gains import gains_as_dict, pack_axis_gains, six

#: Gains per axis in D_* order (z, phi, theta, psi, x, y); packed as 7 blocks of 6.
G_W1, G_W2, G_T, G_P1, G_Q1, G_P2, G_Q2 = 0, 6, 12, 18, 24, 30, 36
N_GAINS = 42


@dataclass(frozen=True)
class TscGains:
    """Gains of eqs. (39)-(47); defaults are Table 20 (axes z, phi, theta, psi, x, y)."""

    w1: tuple[float, ...] = (10.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0)  # w_1z, w_1phi, ...
    w2: tuple[float, ...] = (5.0, 200.0, 200.0, 200.0, 200.0, 200.0)  # w_2z = 5 (errata), ...
    t: tuple[float, ...] = six(1000.0)  # T_z, T_phi, ... (eq. 42)
    p1: tuple[float, ...] = six(5.0)  # p_1 (odd)
    q1: tuple[float, ...] = six(3.0)  # q_1 (odd)
    p2: tuple[float, ...] = six(5.0)  # p_2 (odd)
    q2: tuple[float, ...] = six(3.0)  # q_2 (odd)

    def to_array(self) -> np.ndarray:
        for p, q in zip(self.p1 + self.p2, self.q1 + self.q2):
            if not (q > 0 and 1.0 < p / q < 2.0):
                raise ValueError(f"TSC needs 1 < p/q < 2 (eq. 39), got p = {p}, q = {q}")
        if any(t <= 0 for t in self.t):
            raise ValueError(f"TSC needs T > 0 (eq. 42), got {self.t}")
        return pack_axis_gains(self, ("w1", "w2", "t", "p1", "q1", "p2", "q2"), "TSC")

    def as_dict(self) -> dict:
        return gains_as_dict(self)


@numba.njit(cache=True, error_model="numpy", inline="always")
def odd_power(value: float, exponent: float) -> float:
    """value^exponent with the real odd root for negative values: sign(v) |v|^exponent."""
    return math.copysign(abs(value) ** exponent, value)


@numba.njit(cache=True, error_model="numpy", inline="always")
def tsc_core(
    e: float, edot: float, acc_ref: float, w1: float, w2: float, t: float, r1: float,
    r2: float, int1: float, int2: float,
) -> float:
    """v of eqs. (44)-(47) for one axis from scalars (the integrals' derivatives are e, edot);
    r1 = p1/q1, r2 = p2/q2."""
    zeta = e + w1 * odd_power(int1, r1) + edot + w2 * odd_power(int2, r2)
    return (
        acc_ref
        - zeta / t
        - edot
        - w1 * r1 * e * abs(int1) ** (r1 - 1.0)
        - w2 * r2 * edot * abs(int2) ** (r2 - 1.0)
    )


@numba.njit(cache=True, error_model="numpy")
def tsc_axis_law(
    axis: int, e: float, edot: float, acc_ref: float, gains: np.ndarray,
    cs: np.ndarray, csdot: np.ndarray,
) -> float:
    """v of eqs. (44)-(47) for one axis (without the disturbance estimate).

    Controller state: ``cs[3*axis]`` = I1 = int e1 dt, ``cs[3*axis + 1]`` = I2 = int e2 dt.
    """
    i = 3 * axis
    csdot[i] = e
    csdot[i + 1] = edot
    return tsc_core(
        e, edot, acc_ref, gains[G_W1 + axis], gains[G_W2 + axis], gains[G_T + axis],
        gains[G_P1 + axis] / gains[G_Q1 + axis], gains[G_P2 + axis] / gains[G_Q2 + axis],
        cs[i], cs[i + 1],
    )
