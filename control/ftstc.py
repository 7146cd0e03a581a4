"""The baseline of the paper's reference [20]: a finite-time super-twisting controller.

The paper gives neither its equations nor its gains (docs/paper-reading.md); this is the
literature's form, per feedback-linearised axis (cascade.py linearises and subtracts d_hat
from ftdo.py):

* nonsingular terminal sliding surface (Feng, Yu, Man 2002, Automatica 38(12)):
  s = e + (1/beta) sig(edot)^gamma, sig(a)^r = |a|^r sign(a), 0 < gamma < 2;
* its equivalent control v_eq = qddot^d - (beta/gamma) sig(edot)^(2 - gamma);
* super-twisting reaching law (Levant 1993, Int. J. Control 58(6); Moreno, Osorio 2012,
  IEEE TAC 57(4)): v_r = -k1 sig(s)^(1/2) - k2 int sign(s) dt;

so v = qddot^d - (beta/gamma) sig(edot)^(2 - gamma) - k1 sig(s)^(1/2) - k2 int sign(s) dt.
The gains (comparison.py) reproduce the published rows of [20] in Tables 1-16 as well as
this structure allows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.control.axis_gains import gains_as_dict, pack_axis_gains, six
from quadsil.control.supertwisting import sign, super_twisting

#: Gains per axis in D_* order (z, phi, theta, psi, x, y); packed as 4 blocks of 6.
G_BETA, G_GAMMA, G_K1, G_K2 = 0, 6, 12, 18
N_GAINS = 24


@dataclass(frozen=True)
class FtstcGains:
    """Gains of the finite-time super-twisting law (axes z, phi, theta, psi, x, y)."""

    beta: tuple[float, ...] = six(3.0)  # surface slope beta (1/s)
    gamma: tuple[float, ...] = six(5.0 / 3.0)  # exponent of the surface, 0 < gamma < 2
    k1: tuple[float, ...] = six(6.0)  # super-twisting proportional gain
    k2: tuple[float, ...] = six(1.0)  # super-twisting integral gain

    def to_array(self) -> np.ndarray:
        if any(not (0.0 < g < 2.0) for g in self.gamma):
            raise ValueError(f"FTSTC needs 0 < gamma < 2, got {self.gamma}")
        if any(b <= 0 for b in self.beta):
            raise ValueError(f"FTSTC needs beta > 0, got {self.beta}")
        return pack_axis_gains(self, ("beta", "gamma", "k1", "k2"), "FTSTC")

    def as_dict(self) -> dict:
        return gains_as_dict(self)


@numba.njit(cache=True, error_model="numpy", inline="always")
def ftstc_core(
    e: float, edot: float, acc_ref: float, beta: float, gamma: float, k1: float, k2: float,
    integral_of_sign: float,
) -> tuple[float, float]:
    """(v, d/dt int sign(s)) for one axis from scalars."""
    rate = abs(edot)
    s = e + math.copysign(rate**gamma, edot) / beta
    v_eq = acc_ref - beta / gamma * math.copysign(rate ** (2.0 - gamma), edot)
    return v_eq + super_twisting(s, k1, k2, integral_of_sign), sign(s)


@numba.njit(cache=True, error_model="numpy")
def ftstc_axis_law(
    axis: int, e: float, edot: float, acc_ref: float, gains: np.ndarray,
    cs: np.ndarray, csdot: np.ndarray,
) -> float:
    """v for one axis (without the disturbance estimate).

    Controller state: ``cs[3*axis]`` = int sign(s) dt.
    """
    i = 3 * axis
    v, csdot[i] = ftstc_core(e, edot, acc_ref, gains[G_BETA + axis], gains[G_GAMMA + axis],
                             gains[G_K1 + axis], gains[G_K2 + axis], cs[i])
    return v
