"""The finite-time disturbance observer of the paper's reference [20], one per axis.

The paper gives no equations for it (docs/paper-reading.md); this is the higher-order
sliding-mode observer on Levant's robust exact differentiator (Levant 2003, Int. J. Control
76(9-10); Shtessel, Shkolnikov, Levant 2007, Automatica 43(8)). For an axis with velocity w,
wdot = a(x, u) + d (a the model acceleration), state (z0, z1, z2) estimating (w, d, ddot):

    z0' = nu0 + a,   nu0 = -lambda0 L^(1/3) |z0 - w|^(2/3) sign(z0 - w) + z1
    z1' = nu1,       nu1 = -lambda1 L^(1/2) |z1 - nu0|^(1/2) sign(z1 - nu0) + z2
    z2' = -lambda2 L sign(z2 - nu1),   d_hat = z1

exact after a finite time if |dddot| <= L; (lambda0, lambda1, lambda2) = (2, 1.5, 1.1).
Packed gains (size >= 9): ``[0:6]`` L per axis (D_* order), ``[6:9]`` lambda0..lambda2.
Observer state: ``ob[3*axis .. 3*axis + 2]`` = (z0, z1, z2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.control.supertwisting import sign
from quadsil.model.paper_model import AXIS_VEL_SLOT, N_AXES

F_L, F_LAMBDA = 0, N_AXES
N_FTDO_GAINS = N_AXES + 3


@dataclass(frozen=True)
class FtdoGains:
    """Lipschitz constant L (per axis or one for all) and the differentiator coefficients."""

    lipschitz: float | tuple[float, ...] = 2.0
    lambdas: tuple[float, float, float] = (2.0, 1.5, 1.1)  # Levant (2003), n = 2

    def to_array(self, size: int = N_FTDO_GAINS) -> np.ndarray:
        if size < N_FTDO_GAINS:
            raise ValueError(f"FTDO gains need {N_FTDO_GAINS} slots, got {size}")
        ls = (
            (float(self.lipschitz),) * N_AXES
            if isinstance(self.lipschitz, (int, float))
            else tuple(self.lipschitz)
        )
        if len(ls) != N_AXES or any(not (v > 0) for v in ls):
            raise ValueError(f"FTDO L needs {N_AXES} positive values, got {self.lipschitz!r}")
        if len(self.lambdas) != 3 or any(not (v > 0) for v in self.lambdas):
            raise ValueError(f"FTDO needs 3 positive lambdas, got {self.lambdas!r}")
        g = np.zeros(size)
        g[F_L : F_L + N_AXES] = ls
        g[F_LAMBDA : F_LAMBDA + 3] = self.lambdas
        return g


@numba.njit(cache=True, error_model="numpy")
def ftdo_estimate(x: np.ndarray, ob: np.ndarray, gains: np.ndarray, dhat: np.ndarray) -> None:
    """d_hat = z1 for every axis."""
    for axis in range(N_AXES):
        dhat[axis] = ob[3 * axis + 1]


@numba.njit(cache=True, error_model="numpy", inline="always")
def ftdo_axis_derivative(
    lam0: float, lam1: float, lam2: float, lip: float, z0: float, z1: float, z2: float,
    w: float, a: float,
) -> tuple[float, float, float]:
    """(z0, z1, z2)' for one axis from scalars: velocity w, model acceleration a."""
    e0 = z0 - w
    nu0 = -lam0 * lip ** (1.0 / 3.0) * abs(e0) ** (2.0 / 3.0) * sign(e0) + z1
    e1 = z1 - nu0
    nu1 = -lam1 * math.sqrt(lip) * math.sqrt(abs(e1)) * sign(e1) + z2
    return nu0 + a, nu1, -lam2 * lip * sign(z2 - nu1)


@numba.njit(cache=True, error_model="numpy")
def ftdo_derivative(
    x: np.ndarray, ob: np.ndarray, acc_model: np.ndarray, gains: np.ndarray, obdot: np.ndarray
) -> None:
    """(z0, z1, z2)' for every axis, given the model accelerations a(x, u) (D_* order)."""
    for axis in range(N_AXES):
        i = 3 * axis
        obdot[i], obdot[i + 1], obdot[i + 2] = ftdo_axis_derivative(
            gains[F_LAMBDA], gains[F_LAMBDA + 1], gains[F_LAMBDA + 2], gains[F_L + axis],
            ob[i], ob[i + 1], ob[i + 2], x[AXIS_VEL_SLOT[axis]], acc_model[axis],
        )
