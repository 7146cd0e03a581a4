"""The baseline of the paper's reference [20]: a finite-time super-twisting controller.

The paper names [20] ("a finite-time supertwisting controller with a high-order finite time
disturbance observer") but gives neither its equations nor its gains (paper-errata.md), so
this is an implementation from the literature, per feedback-linearised axis (the shared
cascade of cascade.py supplies the linearisation and subtracts the disturbance estimate,
which comes from the finite-time observer of ftdo.py):

* sliding variable: the nonsingular terminal sliding surface of Feng, Yu and Man (2002),
  "Non-singular terminal sliding mode control of rigid manipulators", Automatica 38(12),
  2159-2167:  s = e + (1/beta) sig(edot)^gamma, sig(a)^r = |a|^r sign(a). On s = 0,
  edot = -sig(beta e)^(1/gamma): for 1 < gamma < 2 (gamma = p/q, p and q odd, as in Feng et
  al.) e reaches zero in finite time; gamma = 1 is the linear surface s = e + edot / beta; and
  0 < gamma < 1 gives a power-rate surface (fast far from zero, an algebraic tail near it),
  which is what the published z rows of [20] show (see the notes). The law below has no
  singular term for any 0 < gamma < 2 (only sig(edot)^(2 - gamma) appears).
* equivalent control of the same paper: v_eq = qddot^d - (beta/gamma)
  sig(edot)^(2 - gamma), which makes sdot = (gamma/beta) |edot|^(gamma - 1) (v_r + d~);
* reaching law: the super-twisting algorithm of Levant (1993), "Sliding order and sliding
  accuracy in sliding mode control", Int. J. Control 58(6), 1247-1263, in the form used for
  quadrotor attitude by Derafa, Benallegue and Fridman (2012), J. Franklin Inst. 349(2),
  685-699:  v_r = -k1 |s|^(1/2) sign(s) - k2 int sign(s) dt (finite-time convergence of s for
  k1, k2 large enough against the residual disturbance d~ after the observer's
  compensation; Moreno and Osorio 2012, IEEE TAC 57(4), 1035-1040, give the Lyapunov proof).

So the desired acceleration of one axis is

    v = qddot^d - (beta/gamma) sig(edot)^(2 - gamma) - k1 sig(s)^(1/2) - k2 int sign(s) dt.

The gains (comparison.py) are chosen to reproduce the published rows of [20] in Tables 1-16
as well as this structure allows (see comparison.py).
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
