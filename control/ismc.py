"""Integral Sliding Mode Control per axis, section III.C, eqs. (30)-(38), errata applied.

For every axis (z, phi, theta, psi, x, y) with e1 = q - q^d, e2 = qdot - qdot^d and the
integral states e3 = int e1 dt, e4 = int e2 dt, the surface of eq. (30) and sdot = -k |s|^0.5
sign(s) give the desired acceleration of eqs. (35)/(36):

    s = c1 e1 + e2 + c2 e3 + e4,
    v = qddot^d - k |s|^0.5 sign(s) - c1 e2 - c2 e1 - e2,

which cascade.py turns into thrust and torques, subtracting the disturbance estimate once.
Corrections (docs/paper-reading.md): eq. (33)'s leading minus dropped, eq. (34)'s xddot^d
restored, eq. (36)'s drag cancelled by the cascade; Table 19's duplicated rows read as
c1_phi = 8, c2_phi = 3, c2_psi = 1. The defaults use k_px = k_py = 4 (the reading that
reproduces the published x/y rows); ``ISMC_TABLE19_AS_PRINTED`` keeps the printed 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.control.axis_gains import gains_as_dict, pack_axis_gains
from quadsil.control.supertwisting import sign

#: Gains per axis in D_* order (z, phi, theta, psi, x, y); packed as 3 blocks of 6.
G_K, G_C1, G_C2 = 0, 6, 12
N_GAINS = 18


@dataclass(frozen=True)
class IsmcGains:
    """Gains of eqs. (30)-(36); defaults are Table 19 (axes z, phi, theta, psi, x, y) with
    the errata's reading of its duplicated rows."""

    # k_z, k_phi, k_theta, k_psi, k_px, k_py (k_px = k_py = 4: see the module docstring)
    k: tuple[float, ...] = (2.0, 4.0, 4.0, 2.0, 4.0, 4.0)
    c1: tuple[float, ...] = (10.0, 8.0, 10.0, 10.0, 10.0, 10.0)  # c_1*, c_1phi = 8 (errata)
    c2: tuple[float, ...] = (1.0, 3.0, 3.0, 1.0, 3.0, 3.0)  # c_2*, c_2phi = 3, c_2psi = 1

    def to_array(self) -> np.ndarray:
        return pack_axis_gains(self, ("k", "c1", "c2"), "ISMC")

    def as_dict(self) -> dict:
        return gains_as_dict(self)


@numba.njit(cache=True, error_model="numpy", inline="always")
def ismc_core(
    e: float, edot: float, acc_ref: float, k: float, c1: float, c2: float, e3: float, e4: float
) -> float:
    """v of eq. (35)/(36) for one axis from scalars (the integrals' derivatives are e, edot)."""
    s = c1 * e + edot + c2 * e3 + e4
    return acc_ref - k * math.sqrt(abs(s)) * sign(s) - c1 * edot - c2 * e - edot


@numba.njit(cache=True, error_model="numpy")
def ismc_axis_law(
    axis: int, e: float, edot: float, acc_ref: float, gains: np.ndarray,
    cs: np.ndarray, csdot: np.ndarray,
) -> float:
    """v of eq. (35)/(36) for one axis (without the disturbance estimate).

    Controller state: ``cs[3*axis]`` = e3 = int e1 dt, ``cs[3*axis + 1]`` = e4 = int e2 dt.
    """
    i1 = 3 * axis
    csdot[i1] = e
    csdot[i1 + 1] = edot
    return ismc_core(e, edot, acc_ref, gains[G_K + axis], gains[G_C1 + axis],
                     gains[G_C2 + axis], cs[i1], cs[i1 + 1])


#: Table 19 exactly as printed (k_px = k_py = 2), with the errata's reading of its duplicated
#: c rows; does not reproduce the published x/y rows.
ISMC_TABLE19_AS_PRINTED = IsmcGains(k=(2.0, 4.0, 4.0, 2.0, 2.0, 2.0))
