"""The super-twisting algorithm (eq. 13, stability in eqs. 16-20)."""

from __future__ import annotations

import math

import numba


@numba.njit(cache=True, error_model="numpy", inline="always")
def sign(s: float) -> float:
    """sign(s) with sign(0) = 0."""
    if s > 0.0:
        return 1.0
    if s < 0.0:
        return -1.0
    return 0.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def super_twisting(s: float, k1: float, k2: float, integral_of_sign: float) -> float:
    """-k1 |s|^0.5 sign(s) - k2 int sign(s) dt, the robust term of eq. (13).

    The integral state is owned by the caller; its derivative is ``sign(s)``.
    """
    return -k1 * math.sqrt(abs(s)) * sign(s) - k2 * integral_of_sign
