"""Desired roll and pitch from the virtual inputs Fx, Fy: eq. (3) corrected.

Fx, Fy of eq. (22) already include m/Fz, so they are the horizontal components of the unit
thrust direction R e3 = (cphi sth cpsi + sphi spsi, cphi sth spsi - sphi cpsi, cphi cth) of
eq. (1). Inverting exactly (docs/paper-reading.md):

    phi_des   = asin(Fx sin psi - Fy cos psi)
    theta_des = asin((Fx cos psi + Fy sin psi) / cos phi_des)

The horizontal part is first clipped to sin(tilt_max), which limits the tilt from vertical.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadsil.control.vector_math import vasin


@numba.njit(cache=True, error_model="numpy", inline="always")
def roll_pitch_of(
    fx: float, fy: float, sin_psi: float, cos_psi: float, sin_tilt_max: float
) -> tuple[float, float]:
    """(phi_des, theta_des) from scalars; cos(phi_des) = sqrt(1 - sin^2) (|phi_des| <= pi/2)
    and the vectorisable asin of vector_math, so loops over vehicles vectorise."""
    h = math.sqrt(fx * fx + fy * fy)
    if h > sin_tilt_max:
        fx *= sin_tilt_max / h
        fy *= sin_tilt_max / h
    a = max(-1.0, min(1.0, fx * sin_psi - fy * cos_psi))
    arg = (fx * cos_psi + fy * sin_psi) / math.sqrt((1.0 - a) * (1.0 + a))
    return vasin(a), vasin(max(-1.0, min(1.0, arg)))


@numba.njit(cache=True, error_model="numpy")
def desired_roll_pitch(
    fx: float, fy: float, psi: float, tilt_max_rad: float, out: np.ndarray
) -> None:
    """out[0] = phi_des, out[1] = theta_des (rad)."""
    out[0], out[1] = roll_pitch_of(fx, fy, math.sin(psi), math.cos(psi), math.sin(tilt_max_rad))
